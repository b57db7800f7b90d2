"""Training ablations side by side: held-out metrics per variant, mean and spread over seeds, and the curves.

    .venv/bin/python benchmarks/ablation.py --run both-s0=both-s0.pt --run both-s1=both-s1.pt \\
        --run random-s0=random-s0.pt --run random-s1=random-s1.pt \\
        --test ray=test_ray.h5 --test both=test_both.h5 [--png curves.png]

Each ``--run NAME=CHECKPOINT`` is one trained model; runs whose names differ only in a ``-sN`` suffix are seeds of
one variant. Every run is evaluated (:func:`solver.evaluate.evaluate`, the network alone, frame by frame, as
``mocap-solve eval`` does) on every ``--test NAME=FILE`` (generated HDF5 of takes none of the runs trained on).
Printed: per run, its training budget (optimiser steps, epochs and training frames, from the checkpoint) and
JPE / JOE / constrained JOE / occluded-marker error per test set; per variant, the mean over its seeds and the
spread (half the range, so two seeds read as mean ± half their difference). ``--png``: the validation JPE and
constrained JOE of every run after each epoch (from ``CHECKPOINT.metrics.csv``, which ``mocap-solve train`` writes
beside the checkpoint), to judge whether the budget reached convergence.
"""
from __future__ import annotations

import argparse
import csv
import re
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from solver.checkpoint import load_checkpoint  # noqa: E402
from solver.evaluate import evaluate  # noqa: E402

METRICS = (("jpe_cm", "JPE cm", 2), ("joe_deg", "JOE °", 1), ("joe_constrained_deg", "constrained JOE °", 1),
           ("occluded_marker_error_cm", "occluded cm", 2))


def _pairs(items: list[str], what: str) -> list[tuple[str, Path]]:
    out = []
    for it in items:
        name, sep, path = it.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"--{what} {it!r}: expected NAME=PATH")
        if not Path(path).is_file():
            raise SystemExit(f"--{what} {it!r}: no such file {path}")
        out.append((name, Path(path)))
    return out


def variant(name: str) -> str:
    """The variant a run belongs to: its name without a trailing ``-sN`` seed suffix."""
    return re.sub(r"-s\d+$", "", name)


def epoch_curves(checkpoint: Path) -> dict[str, np.ndarray]:
    """Per-epoch rows of the run's metrics CSV: step, val_jpe_cm, val_joe_constrained_deg (empty if absent)."""
    path = checkpoint.with_suffix(".metrics.csv")
    rows = []
    if path.is_file():
        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("kind") == "epoch" and r.get("val_jpe_cm")]
    return {k: np.array([float(r[k]) for r in rows]) for k in ("step", "val_jpe_cm", "val_joe_constrained_deg")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", action="append", required=True, metavar="NAME=CHECKPOINT")
    ap.add_argument("--test", action="append", required=True, metavar="NAME=FILE")
    ap.add_argument("--png", type=Path, default=None, help="write the validation curves here")
    ap.add_argument("--batch-size", type=int, default=2048)
    a = ap.parse_args(argv)
    runs, tests = _pairs(a.run, "run"), _pairs(a.test, "test")
    res: dict[str, dict[str, dict]] = {}
    budget: dict[str, str] = {}
    for name, ck_path in runs:
        model, ck = load_checkpoint(ck_path, "cpu")
        tr = ck.get("training", {}) if isinstance(ck.get("training"), dict) else {}
        data = tr.get("data", {}) if isinstance(tr.get("data"), dict) else {}
        budget[name] = (f"{tr.get('steps', '?')} steps, {tr.get('epochs', '?')} epochs of "
                        f"{data.get('train_frames', '?')} frames")
        res[name] = {t: evaluate(model, path, batch_size=a.batch_size, progress=False) for t, path in tests}
        print(f"evaluated {name}", file=sys.stderr, flush=True)
    print("# Training ablation: held-out metrics (the network alone, frame by frame)\n")
    print("runs: " + ", ".join(f"{n} = {p}" for n, p in runs) + "\n")
    print("tests: " + ", ".join(f"{n} = {p}" for n, p in tests) + "\n")
    head = " | ".join(f"{t}: {label}" for t, _ in tests for _, label, _ in METRICS)
    print(f"| run | budget | {head} |")
    print("|---|---|" + "---:|" * (len(tests) * len(METRICS)))
    for name, _ in runs:
        cells = " | ".join(f"{res[name][t][k]:.{nd}f}" for t, _ in tests for k, _, nd in METRICS)
        print(f"| {name} | {budget[name]} | {cells} |")
    print("\nPer variant: mean over seeds ± half the range\n")
    print(f"| variant | seeds | {head} |")
    print("|---|---:|" + "---:|" * (len(tests) * len(METRICS)))
    groups: dict[str, list[str]] = {}
    for name, _ in runs:
        groups.setdefault(variant(name), []).append(name)
    for g, members in groups.items():
        cells = []
        for t, _ in tests:
            for k, _, nd in METRICS:
                v = np.array([res[m][t][k] for m in members])
                cells.append(f"{v.mean():.{nd}f} ± {(v.max() - v.min()) / 2:.{nd}f}")
        print(f"| {g} | {len(members)} | {' | '.join(cells)} |")
    if a.png is not None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(10, 4))
        ax1, ax2 = fig.subplots(1, 2)
        colours = {g: f"C{i}" for i, g in enumerate(groups)}
        for name, ck_path in runs:
            c = epoch_curves(ck_path)
            if c["step"].size:
                ax1.plot(c["step"], c["val_jpe_cm"], "o-", color=colours[variant(name)], label=name)
                ax2.plot(c["step"], c["val_joe_constrained_deg"], "o-", color=colours[variant(name)], label=name)
        ax1.set(xlabel="optimiser step", ylabel="validation JPE (cm)", yscale="log")
        ax2.set(xlabel="optimiser step", ylabel="validation constrained JOE (°)")
        if ax1.lines:
            ax1.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(a.png, dpi=100)
        print(f"\ncurves: {a.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
