"""Inference speed of the shipped solver by number format, side by side in one run: fp32 as shipped, and the
transformer blocks in bf16 (``torch.autocast`` around the attention/MLP stacks; the SVD/Procrustes alignment and
the 6D rotation head stay fp32, where bf16 is not implemented on the CPU).

    .venv/bin/python benchmarks/inference_dtype.py [--frames 2048] [--batch 256] [--repeat 3]

Prints the CPU's vector units as the kernel reports them (/proc/cpuinfo flags) and torch's kernel level, then a
table: format, frames/s (best of ``--repeat``), ms per frame, and the bf16 result's difference from fp32 (joints, mm;
rotations, degrees). Input: the shipped model on a synthetic marker cloud (random visible subsets), so it needs no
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

from solver import model as solver_model  # noqa: E402
from solver.capture.solve import default_model_path  # noqa: E402
from solver.checkpoint import load_checkpoint  # noqa: E402
from solver.infer import solve  # noqa: E402


def cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    fl = set(line.split(":", 1)[1].split())
                    want = [x for x in ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile") if x in fl]
                    return " ".join(want) or "none of avx2/avx512/amx"
    except OSError:
        pass
    return "unknown"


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
    ap.add_argument("--frames", type=int, default=2048)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    model, ck = load_checkpoint(default_model_path(), "cpu")
    rng = np.random.default_rng(0)
    m = model.n_markers
    obs = rng.normal(0, 0.3, (a.frames, m, 3)) + [0, 0, 1.0]
    vis = rng.random((a.frames, m)) > 0.1
    obs[~vis] = np.nan

    plain = solver_model.Stack.forward

    def bf16_forward(self, x, mask=None):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = plain(self, x, mask)
        return y.float()

    results = {}
    for name, fwd in (("fp32", plain), ("bf16 blocks (autocast)", bf16_forward)):
        solver_model.Stack.forward = fwd
        best = np.inf
        out = None
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            out = solve(model, obs, vis, batch_size=a.batch)
            best = min(best, time.perf_counter() - t0)
        results[name] = (best, out)
    solver_model.Stack.forward = plain

    print(f"CPU: {cpu_model()}; flags: {cpu_flags()}; torch {torch.__version__}, kernels "
          f"{torch.backends.cpu.get_cpu_capability()}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs; "
          f"{a.frames} frames, batch {a.batch}, best of {a.repeat}\n")
    print("| format | frames/s | ms per frame | vs fp32 | joints diff mm | rotations diff deg |")
    print("|---|---:|---:|---:|---:|---:|")
    t32, ref = results["fp32"]
    for name, (t, out) in results.items():
        dj = np.linalg.norm(out[0] - ref[0], axis=-1).mean() * 1000
        rr = np.einsum("tjba,tjbc->tjac", out[1], ref[1])
        dr = np.degrees(np.arccos(np.clip((np.trace(rr, axis1=2, axis2=3) - 1) / 2, -1, 1))).mean()
        print(f"| {name} | {a.frames / t:,.0f} | {1000 * t / a.frames:.2f} | {t32 / t:.2f}x | {dj:.2f} | {dr:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
