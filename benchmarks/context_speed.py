"""What temporal context costs at inference: `solver.infer.solve` with the shipped per-frame model and with the same
weights plus a temporal-context layer (docs/solver.md, "Temporal context"), interleaved rounds in one run.

    python benchmarks/context_speed.py [--frames 4096] [--repeat 4] [--context 0.05,0.2] [--model PATH]

The per-frame row is the shipped model's weights without its context layer (or, for a per-frame shipped model,
the model itself); the context row is the shipped model, ``--model`` or, when neither reads context, the shipped
weights with a context layer of ``--context`` at random values: the speed does not depend on the values.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from solver.capture.solve import default_model_path  # noqa: E402
from solver.checkpoint import load_checkpoint  # noqa: E402
from solver.context import parse_seconds  # noqa: E402
from solver.infer import solve  # noqa: E402
from solver.model import with_offsets  # noqa: E402
from solver.train import with_context  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4096)
    ap.add_argument("--repeat", type=int, default=4)
    ap.add_argument("--context", default="0.05,0.2", help="offsets in seconds, before and after (default 0.05,0.2)")
    ap.add_argument("--model", default=None, help="a checkpoint with context (default: shipped + a random layer)")
    ap.add_argument("--fps", type=float, default=60.0)
    a = ap.parse_args(argv)
    shipped, _ = load_checkpoint(default_model_path(), "cpu")
    base = with_offsets(shipped, ()).eval()
    if a.model:
        ctx, _ = load_checkpoint(a.model, "cpu")
    elif shipped.config.context:
        ctx = shipped
    else:
        ctx = with_context(base, parse_seconds(a.context), "shipped")
        with torch.no_grad():
            ctx.context_in.weight.normal_(0, 0.1)
    rng = np.random.default_rng(0)
    m = base.n_markers
    obs = rng.normal(0, 0.3, (a.frames, m, 3)) + [0, 0, 1.0]
    vis = rng.random((a.frames, m)) > 0.1
    obs[~vis] = np.nan
    rows = [("per frame", base), (f"context {list(ctx.config.context)} s", ctx)]
    best = {name: np.inf for name, _ in rows}
    for _ in range(a.repeat):  # interleaved rounds
        for name, model in rows:
            t0 = time.perf_counter()
            solve(model, obs, vis, fps=a.fps)
            best[name] = min(best[name], time.perf_counter() - t0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; {a.frames} frames at {a.fps:g} Hz, "
          f"best of {a.repeat} interleaved rounds\n")
    print("| model | frames/s | vs per frame |")
    print("|---|---:|---:|")
    t0 = best[rows[0][0]]
    for name, _ in rows:
        print(f"| {name} | {a.frames / best[name]:,.0f} | {t0 / best[name]:.2f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
