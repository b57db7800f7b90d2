"""Hold-out test of `mocap-solve` on real captures: hide ~10 % of the visible samples in runs of 10-60 frames,
solve, and measure the error of the filled markers on the hidden samples (their true, measured positions are known).

    python benchmarks/holdout.py [--model PATH] [--fraction 0.1] [--seed 0] [FILES ...]

Default files: ../shared/data/c3d/nimblephysics/squat.c3d and ../shared/data/sfu/0005_Jogging001.txt. Prints one
table row per file: frames, matched markers, input gaps, the residual on the (still) visible samples and the
hold-out error (mean / median / 95th percentile, mm).

    python benchmarks/holdout.py --compare shipped=solver/default_model.pt new=build/candidate_model.pt \
        [--synthetic test.h5] [FILES ...]

compares models in one run: the network's residual on the visible samples of every file (default: every shared
real capture whose labels are production-set names, :data:`PRODUCTION_FILES`) and, with ``--synthetic``, held-out
synthetic JPE / JOE / constrained JOE (``mocap-solve eval``'s frame mode); ``--worst N`` lists each file's N markers
with the largest mean residual. No hold-out in this mode.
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
#: the shared real captures labelled with production-set names: production 53 (squat, SFU) and the CMU 41-marker
#: captures (28 of the model's 56 names); the other shared C3D files use other marker sets (< 28 names match)
PRODUCTION_FILES = DEFAULT_FILES + [DATA / "c3d" / "nimblephysics" / "cmu_02_05.c3d",
                                    DATA / "c3d" / "nimblephysics" / "cmu_dribble_shoot_basketball.c3d",
                                    DATA / "c3d" / "mocaprecovery" / "85_02.c3d",
                                    DATA / "c3d" / "mocaprecovery" / "HDM_mm_01-02_03_120.c3d"]


def visible_residual(path: Path, model, ck) -> dict:
    """The network alone over every frame: |measured - predicted| on the visible matched samples (mm), and the
    mean per marker (``per_marker``: {name: mm})."""
    cap = load_capture(path)
    match = match_markers(cap, ck["marker_names"])
    sol = solve_capture(model, ck, cap, match)
    s = summarise(sol)
    res = np.linalg.norm(sol.markers - sol.observed, axis=-1) * 1000.0
    per = {n: float(res[sol.visible[:, i], i].mean())
           for i, n in enumerate(sol.marker_names) if sol.visible[:, i].any()}
    return {"file": path.name, "frames": cap.n_frames, "matched": match.n_matched, "mean": s["residual_mm_mean"],
            "median": s["residual_mm_median"], "p95": s["residual_mm_p95"], "per_marker": per}


def compare(models: list[tuple[str, str]], files: list[Path], synthetic: str | None, device: str,
            worst: int = 0) -> None:
    from solver.evaluate import evaluate

    loaded = [(label, path, *load_checkpoint(path, device)) for label, path in models]
    print("models: " + "; ".join(f"{label} = {path}" for label, path, *_ in loaded) + "\n")
    if synthetic:
        print(f"held-out synthetic ({synthetic}), the network alone, per frame:\n")
        print("| model | frames | JPE cm | JOE deg | constrained JOE deg | occluded-marker cm | visible-marker cm |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for label, _, model, ck in loaded:
            r = evaluate(model, synthetic, device=device, progress=False)
            print(f"| {label} | {r['frames']} | {r['jpe_cm']:.3f} | {r['joe_deg']:.2f} | "
                  f"{r['joe_constrained_deg']:.2f} | {r['occluded_marker_error_cm']:.3f} | "
                  f"{r['visible_marker_error_cm']:.3f} |", flush=True)
        print()
    print("real captures: the network's residual on visible samples, mm (mean / median / p95)\n")
    print("| file | frames | matched | " + " | ".join(label for label, *_ in loaded) + " |")
    print("|---|---:|---:|" + "---:|" * len(loaded))
    means = {label: [] for label, *_ in loaded}
    worst_rows = []
    for f in files:
        cells, head = [], None
        for label, _, model, ck in loaded:
            r = visible_residual(f, model, ck)
            head = head or r
            means[label].append(r["mean"])
            cells.append(f"{r['mean']:.1f} / {r['median']:.1f} / {r['p95']:.1f}")
            top = sorted(r["per_marker"].items(), key=lambda kv: -kv[1])[:worst]
            worst_rows.append(f"| {f.name} | {label} | " + ", ".join(f"{n} {v:.0f}" for n, v in top) + " |")
        print(f"| {f.name} | {head['frames']} | {head['matched']} | " + " | ".join(cells) + " |", flush=True)
    print("| mean over files | | | " + " | ".join(f"{np.mean(v):.1f}" for v in means.values()) + " |")
    if worst:
        print(f"\nthe {worst} markers with the largest mean visible residual (mm):\n")
        print("| file | model | markers |\n|---|---|---|")
        print("\n".join(worst_rows))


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
    ap.add_argument("--compare", nargs="+", metavar="LABEL=MODEL", default=None,
                    help="compare models: visible residual on every production-set capture (and --synthetic)")
    ap.add_argument("--synthetic", default=None, help="with --compare: a held-out HDF5 for JPE / JOE")
    ap.add_argument("--worst", type=int, default=0, help="with --compare: list each file's N worst markers")
    a = ap.parse_args(argv)
    if a.compare:
        pairs = [tuple(x.split("=", 1)) if "=" in x else (Path(x).stem, x) for x in a.compare]
        compare(pairs, a.files or PRODUCTION_FILES, a.synthetic, a.device, a.worst)
        return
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
