"""Inference speed of the shipped solver through ``solver.infer.solve``, side by side in one run: fp32 with the
whole batch in one forward pass (how solve ran before 2026-12-17), fp32 in chunks of 32 / 64 / 128 / 256 frames one
after another with every torch thread on each pass (how solve ran until the afternoon of 2026-12-17), the same
chunks side by side, one per thread with one torch thread each (solve's CPU default: ``CPU_CHUNK`` = 128 frames,
``cpu_workers()`` threads), and the transformer blocks in bf16 (``solve(..., precision="bf16")``: ``torch.autocast``
around the attention/MLP stacks; the SVD/Procrustes alignment and the 6D rotation head stay fp32, where bf16 is not
implemented on the CPU).

    .venv/bin/python benchmarks/inference_dtype.py [--frames 4096] [--batch 2048] [--repeat 3] [--threads N]

Prints the CPU's vector units as the kernel reports them (/proc/cpuinfo flags) and torch's kernel level, then a
table: variant, frames/s (best of ``--repeat``, the rounds interleaved so every variant sees the same shared
machine), frames per CPU-second (process time, all threads: less disturbed by other jobs than wall time), ms per
frame, and the difference from the first row (joints, mm; rotations, degrees; and the max abs difference of any
output number). Input: the shipped model on a synthetic marker cloud (random visible subsets), so it needs no
data files. bf16 pays only where the CPU has native bf16 units (AVX512_BF16 or AMX); elsewhere it is emulated.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from solver.capture.solve import default_model_path  # noqa: E402
from solver.checkpoint import load_checkpoint  # noqa: E402
from solver.infer import cpu_flags as infer_cpu_flags  # noqa: E402
from solver.infer import solve  # noqa: E402


def cpu_flags() -> str:
    fl = infer_cpu_flags()
    if not fl:
        return "unknown"
    want = [x for x in ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile") if x in fl]
    return " ".join(want) or "none of avx2/avx512/amx"


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4096)
    ap.add_argument("--batch", type=int, default=2048, help="solve's batch_size (its default: 2048)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--no-bf16", action="store_true", help="leave out the bf16 row (slow where emulated)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    model, ck = load_checkpoint(default_model_path(), "cpu")
    rng = np.random.default_rng(0)
    m = model.n_markers
    obs = rng.normal(0, 0.3, (a.frames, m, 3)) + [0, 0, 1.0]
    vis = rng.random((a.frames, m)) > 0.1
    obs[~vis] = np.nan

    from solver.infer import cpu_chunk, cpu_workers

    default, workers = cpu_chunk(), cpu_workers()
    threads = torch.get_num_threads()
    variants = [(f"fp32, {a.batch} frames a pass (before 2026-12-17)", "fp32", a.batch, 1)]
    for c in (32, 64, 128, 256):
        variants.append((f"fp32, {c} frames a pass, {threads} torch threads each" +
                         (" (solve before, at 2 threads)" if c == 128 * threads else ""), "fp32", c, 1))
    if workers > 1:
        for c in (64, 128, 256):
            variants.append((f"fp32, {c} frames a pass, {workers} side by side" +
                             (" (solve's default)" if c == default else ""), "fp32", c, workers))
    if not a.no_bf16:
        variants.append((f"bf16 blocks (solve's precision='bf16'), {default} a pass, {workers} side by side", "bf16",
                         default, None))
    best = {name: (np.inf, np.inf) for name, *_ in variants}
    outs = {}
    for _ in range(a.repeat):  # interleaved rounds
        for name, precision, chunk, nw in variants:
            t0, c0 = time.perf_counter(), time.process_time()
            outs[name] = solve(model, obs, vis, batch_size=a.batch, chunk=chunk, workers=nw, precision=precision,
                                fps=60.0)
            w, c = time.perf_counter() - t0, time.process_time() - c0
            best[name] = (min(best[name][0], w), min(best[name][1], c))
    results = {name: (best[name][0], best[name][1], outs[name]) for name, *_ in variants}

    print(f"CPU: {cpu_model()}; flags: {cpu_flags()}; torch {torch.__version__}, kernels "
          f"{torch.backends.cpu.get_cpu_capability()}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs; "
          f"{a.frames} frames, batch {a.batch}, best of {a.repeat}\n")
    print("| variant | frames/s | frames per CPU-s | ms per frame | vs first | joints diff mm | rotations diff deg "
          "| max abs diff |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    t32, _, ref = results[variants[0][0]]
    for name, (t, c, out) in results.items():
        dj = np.linalg.norm(out[0] - ref[0], axis=-1).mean() * 1000
        rr = np.einsum("tjba,tjbc->tjac", out[1], ref[1])
        dr = np.degrees(np.arccos(np.clip((np.trace(rr, axis1=2, axis2=3) - 1) / 2, -1, 1))).mean()
        mx = max(float(np.nanmax(np.abs(o - r))) for o, r in zip(out, ref))
        print(f"| {name} | {a.frames / t:,.0f} | {a.frames / c:,.0f} | {1000 * t / a.frames:.2f} | {t32 / t:.2f}x "
              f"| {dj:.3f} | {dr:.3f} | {mx:.1e} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
