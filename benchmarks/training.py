"""Training throughput on this machine's cores, side by side in one run: one `mocap-solve train` process with
every torch thread against `torchrun` with one rank per core, each rank one torch thread (gloo), at the same global
batch.

    .venv/bin/python benchmarks/training.py DATA.h5 [--steps 40] [--batch 256] [--cores 2] [--rounds 2]

Each variant trains ``--steps`` optimiser steps of the default model from scratch on DATA.h5 (``--max-steps``,
``--log-every 10``, seed 0, no validation pass beyond the one at the end of the run) in a fresh temporary folder;
the number reported is the training frames per second over all ranks from the metrics CSV's step rows after the
first (the first 10 steps hold start-up: reading statistics, building the model, warming the allocator), the best
of ``--rounds`` interleaved rounds. Variants:

* ``1 process x N threads, micro-batches side by side``: ``OMP_NUM_THREADS=N mocap-solve train ... --batch-size
  B`` (how training runs by default: the batch as N micro-batches, one thread each with one torch thread);
* ``1 process x N threads, one pass``: the same with ``--micro-batches 1`` (how training ran before);
* ``... bf16``: the default with ``--precision bf16`` (the transformer blocks autocast to bfloat16; pays only
  where the CPU has native bf16 units);
* ``1 process x 1 thread``: the same with one thread;
* ``torchrun N ranks x 1 thread``: ``torchrun --standalone --nproc_per_node N --no-python mocap-solve train ...
  --batch-size B/N`` with ``OMP_NUM_THREADS=1`` (the same global batch; gradients averaged by DDP, the loss
  normalised by the global batch's counts, docs/solver.md).

A second table times the optimiser step alone in this process (forward, backward and AdamW on a random batch of
``--batch`` frames, the default model, no data loading), one pass with ``--cores`` torch threads against the batch as
``--cores`` micro-batches side by side (``solver.train.side_by_side_backward``), and those in bf16, best of 3
interleaved rounds of 5 steps: what the micro-batches gain where data loading is not on the same cores.

Prints Markdown tables; run it by hand, on an otherwise idle machine, and quote it in docs/solver.md.
"""
from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

BIN = Path(sys.executable).parent


def _run(variant: str, data: Path, steps: int, batch: int, cores: int, workdir: Path, rnd: int) -> float:
    out = workdir / f"{variant}-{rnd}.pt"
    common = [str(data), "--out", str(out), "--max-steps", str(steps), "--log-every", "10", "--seed", "0",
              "--workers", "1"]
    env = dict(os.environ)
    if variant in ("side-by-side", "many-threads", "side-by-side-bf16"):
        env["OMP_NUM_THREADS"] = str(cores)
        cmd = [str(BIN / "mocap-solve"), "train", *common, "--batch-size", str(batch)]
        if variant == "many-threads":
            cmd += ["--micro-batches", "1"]
        if variant == "side-by-side-bf16":
            cmd += ["--precision", "bf16"]
    elif variant == "one-thread":
        env["OMP_NUM_THREADS"] = "1"
        cmd = [str(BIN / "mocap-solve"), "train", *common, "--batch-size", str(batch)]
    else:
        env["OMP_NUM_THREADS"] = "1"
        cmd = [str(BIN / "torchrun"), "--standalone", "--nproc_per_node", str(cores), "--no-python",
               str(BIN / "mocap-solve"), "train", *common, "--batch-size", str(batch // cores)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{variant} failed (exit {res.returncode}):\n{res.stderr[-2000:]}")
    with open(out.with_suffix(".metrics.csv"), newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["kind"] == "step"]
    later = rows[1:] or rows
    return sum(float(r["frames_per_s"]) for r in later) / len(later)


def step_only(batch: int, cores: int, rounds: int = 3, steps: int = 5) -> dict[str, float]:
    """Frames/s of the optimiser step alone: one pass with ``cores`` threads and ``cores`` micro-batches."""
    import time
    from concurrent.futures import ThreadPoolExecutor

    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from solver.infer import set_block_precision
    from solver.model import OpenMoCapSolver, SolverConfig, solver_loss
    from solver.train import TrainConfig, side_by_side_backward

    torch.set_num_threads(cores)
    m, j = 56, 31
    torch.manual_seed(0)
    model = OpenMoCapSolver(SolverConfig(), m, j, list(range(8)), torch.randn(8, 3) * 0.1, 0.4).train()
    opt = torch.optim.AdamW(model.parameters(), 1e-3)
    g = torch.Generator().manual_seed(0)
    vis = torch.rand(batch, m, generator=g) > 0.15
    data = {"observed": torch.randn(batch, m, 3, generator=g) * 0.4, "visible": vis,
            "shifted": torch.zeros(batch, m, dtype=torch.bool), "markers": torch.randn(batch, m, 3, generator=g) * 0.4,
            "joints": torch.randn(batch, j, 3, generator=g) * 0.4,
            "joint_rotations": torch.eye(3).expand(batch, j, 3, 3).contiguous()}
    cfg = TrainConfig(data="-", out="-")
    pool = ThreadPoolExecutor(cores)

    def one_pass():
        opt.zero_grad(set_to_none=True)
        solver_loss(model(data["observed"], data["visible"]), data, model.scale)["total"].backward()
        opt.step()

    def side_by_side():
        opt.zero_grad(set_to_none=True)
        side_by_side_backward(model, data, pool, cores, model.scale, cfg)
        opt.step()

    def side_by_side_bf16():
        set_block_precision(model, "bf16")
        try:
            side_by_side()
        finally:
            set_block_precision(model, "fp32")

    best = {}
    for _ in range(rounds):
        for name, f in (("one pass", one_pass), ("side by side", side_by_side),
                        ("side by side, bf16", side_by_side_bf16)):
            f()
            t0 = time.perf_counter()
            for _ in range(steps):
                f()
            best[name] = min(best.get(name, float("inf")), (time.perf_counter() - t0) / steps)
    pool.shutdown()
    return {k: batch / v for k, v in best.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--cores", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args(argv)
    if not a.data.is_file():
        ap.error(f"{a.data}: no such file")
    if a.batch % a.cores:
        ap.error(f"--batch {a.batch} does not split over {a.cores} ranks")
    names = {"many-threads": f"1 process x {a.cores} threads, batch {a.batch} in one pass (before)",
             "side-by-side": f"1 process x {a.cores} threads, batch {a.batch} as {a.cores} micro-batches side by side",
             "side-by-side-bf16": f"1 process x {a.cores} threads, {a.cores} micro-batches side by side, "
                                  "transformer blocks in bf16 (--precision bf16)",
             "one-thread": f"1 process x 1 thread, batch {a.batch}",
             "ranks": f"torchrun {a.cores} ranks x 1 thread, batch {a.batch // a.cores} each"}
    best = {k: 0.0 for k in names}
    work = Path(tempfile.mkdtemp(prefix="train-bench-"))
    try:
        for r in range(a.rounds):
            for k in names:
                fps = _run(k, a.data, a.steps, a.batch, a.cores, work, r)
                best[k] = max(best[k], fps)
                print(f"round {r + 1}: {names[k]}: {fps:.0f} frames/s", file=sys.stderr, flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{a.data.name}; {a.steps} steps; {os.cpu_count()} CPUs; best of {a.rounds} rounds; load average "
          f"{load:.1f} at the end\n")
    print("| variant | training frames/s | vs one pass |")
    print("|---|---:|---:|")
    ref = best["many-threads"]
    for k, name in names.items():
        print(f"| {name} | {best[k]:,.0f} | {best[k] / ref:.2f}x |")
    alone = step_only(a.batch, a.cores)
    print(f"\nthe optimiser step alone (random batch of {a.batch}, no data loading, {a.cores} torch threads):\n")
    print("| variant | frames/s | vs one pass |")
    print("|---|---:|---:|")
    for name, fps in alone.items():
        label = {"one pass": "one pass", "side by side": f"{a.cores} micro-batches side by side"}.get(
            name, f"{a.cores} micro-batches side by side, bf16 blocks")
        print(f"| {label} | {fps:,.0f} | {fps / alone['one pass']:.2f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
