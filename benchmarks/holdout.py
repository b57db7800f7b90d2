"""Hold-out test of `mocap-solve` on real captures: hide ~10 % of the visible samples in runs of 10-60 frames,
solve, and measure the error of the filled markers on the hidden samples (their true, measured positions are known).

    python benchmarks/holdout.py [--model PATH] [--fraction 0.1] [--seed 0] [FILES ...]

Default files: ../shared/data/c3d/nimblephysics/squat.c3d and ../shared/data/sfu/0005_Jogging001.txt. Prints one
table row per file: frames, matched markers, input gaps, the residual on the (still) visible samples and the
hold-out error (mean / median / 95th percentile, mm).
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occlu.formats import load_capture  # noqa: E402
from solver.capture.matching import match_markers  # noqa: E402
from solver.capture.holdout import hide_runs  # noqa: E402
from solver.capture.solve import DEFAULT_MODEL, default_model_path, solve_capture, summarise  # noqa: E402
from solver.checkpoint import load_checkpoint  # noqa: E402

DATA = REPO.parent / "shared" / "data"
DEFAULT_FILES = [DATA / "c3d" / "nimblephysics" / "squat.c3d", DATA / "sfu" / "0005_Jogging001.txt"]


def run_file(path: Path, model, ck, fraction: float, seed: int) -> dict:
    cap = load_capture(path)
    match = match_markers(cap, ck["marker_names"])
    cols = match.column[match.column >= 0]
    full = solve_capture(model, ck, cap, match)
    s_full = summarise(full)
    rng = np.random.default_rng(seed)
    hidden = hide_runs(cap.visible, cols, fraction, rng)
    pos = cap.positions.copy()
    pos[hidden] = np.nan
    cap_h = replace(cap, positions=pos, visible=cap.visible & ~hidden)
    solved = solve_capture(model, ck, cap_h, match)
    model_of_col = {int(c): i for i, c in enumerate(match.column) if c >= 0}
    errs = []
    for c in cols:
        rows = hidden[:, c]
        if rows.any():
            errs.append(np.linalg.norm(solved.markers[rows, model_of_col[int(c)]] - cap.positions[rows, c], axis=-1))
    e = np.concatenate(errs) * 1000.0
    return {"file": path.name, "frames": cap.n_frames, "matched": match.n_matched,
            "gaps_pct": 100 * s_full["gap_fraction_matched"], "hidden": int(hidden.sum()),
            "hidden_pct": 100 * hidden.sum() / cap.visible[:, cols].sum(),
            "visible_mm": s_full["residual_mm_mean"], "hold_mean": float(e.mean()),
            "hold_median": float(np.median(e)), "hold_p95": float(np.percentile(e, 95))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--model", default=None)
    ap.add_argument("--fraction", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args(argv)
    model, ck = load_checkpoint(a.model or default_model_path(), a.device)
    files = a.files or DEFAULT_FILES
    t0 = time.perf_counter()
    rows = [run_file(f, model, ck, a.fraction, a.seed) for f in files]
    print(f"model: {a.model or DEFAULT_MODEL}; hidden: {100 * a.fraction:.0f} % of visible samples in runs of "
          f"10-60 frames (seed {a.seed}); {time.perf_counter() - t0:.0f} s\n")
    print("| file | frames | matched | input gaps % | hidden samples | visible residual mm | hold-out mean mm "
          "| median mm | p95 mm |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['file']} | {r['frames']} | {r['matched']} | {r['gaps_pct']:.2f} | {r['hidden']} "
              f"({r['hidden_pct']:.1f} %) | {r['visible_mm']:.1f} | {r['hold_mean']:.1f} | {r['hold_median']:.1f} "
              f"| {r['hold_p95']:.1f} |")


if __name__ == "__main__":
    main()
