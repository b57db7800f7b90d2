"""Solver speed: inference frames/s (batch), single-frame latency, our model vs a random-weight model of the
official OpenMoCap size (measured in the same run), and training throughput (time per 100k-frame epoch).

    python benchmarks/solver.py [--threads 2] [--markers 56] [--joints 31] [--device cpu] [--json out.json]

Random weights and random inputs (speed does not depend on the values). Batch throughput is the best of several
repetitions, single-frame latency the median. The row "shipped model through solve" is what users get: the packaged
model (solver/default_model.pt) through ``solver.infer.solve`` with its CPU defaults (chunks of ``CPU_CHUNK`` frames
side by side, one per torch thread) on ``--batch`` frames; the other rows call the network once on the whole
batch. Prints a Markdown table.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

# this file is named solver.py: keep its own folder off the path so `import solver` finds the package
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from solver.model import OpenMoCapSolver, SolverConfig, official_size_model, solver_loss  # noqa: E402


def _inputs(b, m, rng, device):
    obs = torch.from_numpy(rng.normal(0, 0.4, (b, m, 3)).astype(np.float32)).to(device)
    vis = torch.from_numpy(rng.random((b, m)) > 0.15).to(device)
    return obs, vis


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


@torch.inference_mode()
def batch_fps(model, m, batch, reps, device, rng) -> float:
    obs, vis = _inputs(batch, m, rng, device)
    model(obs, vis)
    model(obs, vis)
    best = float("inf")
    for _ in range(reps):  # best of reps: the least disturbed by other jobs on a shared machine
        _sync(device)
        t = time.perf_counter()
        model(obs, vis)
        _sync(device)
        best = min(best, time.perf_counter() - t)
    return batch / best


@torch.inference_mode()
def single_ms(model, m, reps, device, rng) -> float:
    obs, vis = _inputs(1, m, rng, device)
    for _ in range(3):
        model(obs, vis)
    times = []
    for _ in range(reps):
        _sync(device)
        t = time.perf_counter()
        model(obs, vis)
        _sync(device)
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def train_fps(model, m, j, batch, steps, device, rng) -> float:
    obs, vis = _inputs(batch, m, rng, device)
    clean = torch.nan_to_num(obs)
    b = {"observed": obs, "visible": vis, "markers": clean, "shifted": torch.zeros_like(vis),
         "joints": torch.randn(batch, j, 3, device=device), "joint_rotations": torch.eye(3, device=device).expand(
             batch, j, 3, 3).contiguous()}
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    model.train()

    def step():
        out = model(obs, vis)
        loss = solver_loss(out, b, model.scale)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()
    _sync(device)
    t = time.perf_counter()
    for _ in range(steps):
        step()
    _sync(device)
    model.eval()
    return batch * steps / (time.perf_counter() - t)


def _ms(x: float) -> str:
    return f"{x:.2f}" if np.isfinite(x) else "-"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--markers", type=int, default=56)
    ap.add_argument("--joints", type=int, default=31)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", default=None)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    dev = torch.device(a.device)
    m, j = a.markers, a.joints
    reps = 3 if a.quick else 8
    configs = [("ours (default)", SolverConfig()), ("ours, no chain", SolverConfig(chain=False)),
               ("ours, no decoupling", SolverConfig(decouple=False))]
    models = [OpenMoCapSolver(c, m, j, list(range(8)), torch.randn(8, 3) * 0.1, 0.4).to(dev).eval()
              for _, c in configs]
    # interleaved rounds, best of each: the variants see the same (shared, noisy) machine
    fps = [0.0] * len(models)
    lat = [float("inf")] * len(models)
    for _ in range(reps):
        for i, model in enumerate(models):
            fps[i] = max(fps[i], batch_fps(model, m, a.batch, 1, dev, rng))
            lat[i] = min(lat[i], single_ms(model, m, 10 if a.quick else 30, dev, rng))
    rows = []
    for i, ((label, _), model) in enumerate(zip(configs, models)):
        n_par = sum(p.numel() for p in model.parameters())
        tfps = train_fps(model, m, j, 256, 3 if a.quick else 10, dev, rng) if i == 0 else None
        rows.append({"model": label, "params": n_par, "batch_fps": fps[i], "single_ms": lat[i], "train_fps": tfps})
    if dev.type == "cpu":
        from solver.capture.solve import DEFAULT_MODEL
        from solver.checkpoint import load_checkpoint
        from solver.infer import solve

        if DEFAULT_MODEL.exists():
            shipped, _ = load_checkpoint(DEFAULT_MODEL, "cpu")
            obs, vis = _inputs(a.batch, shipped.n_markers, rng, dev)
            obs, vis = obs.numpy(), vis.numpy()
            solve(shipped, obs, vis, fps=60.0)
            best = float("inf")
            for _ in range(reps):
                t = time.perf_counter()
                solve(shipped, obs, vis, fps=60.0)
                best = min(best, time.perf_counter() - t)
            rows.append({"model": "shipped model through solve", "params": sum(p.numel() for p in
                                                                             shipped.parameters()),
                         "batch_fps": a.batch / best, "single_ms": float("nan"), "train_fps": None})
    ours = rows[0]
    off = official_size_model(m, j).to(dev).eval()
    n_par = sum(p.numel() for p in off.parameters())
    off_fps = batch_fps(off, m, 16, 1 if a.quick else 2, dev, rng)
    off_lat = single_ms(off, m, 3 if a.quick else 5, dev, rng)
    rows.append({"model": "official size (random)", "params": n_par, "batch_fps": off_fps, "single_ms": off_lat,
                 "train_fps": None})
    speedup = ours["batch_fps"] / off_fps
    print(f"device {dev}, torch threads {a.threads}, markers {m}, joints {j}, batch {a.batch}")
    print("| model | parameters | batch frames/s | single frame ms | train frames/s | s per 100k-frame epoch |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        tf = f"{r['train_fps']:.0f}" if r["train_fps"] else "-"
        ep = f"{1e5 / r['train_fps']:.0f}" if r["train_fps"] else "-"
        print(f"| {r['model']} | {r['params'] / 1e6:.2f} M | {r['batch_fps']:.0f} | {_ms(r['single_ms'])} | {tf} | {ep} |")
    print(f"\nthroughput ours / official size: {speedup:.0f}x")
    through = [r for r in rows if r["model"] == "shipped model through solve"]
    if through:
        print(f"throughput of the shipped model through solve / official size: "
              f"{through[0]['batch_fps'] / off_fps:.0f}x")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"device": str(dev), "threads": a.threads, "rows": rows, "speedup": speedup}, fh, indent=2)


if __name__ == "__main__":
    main()
