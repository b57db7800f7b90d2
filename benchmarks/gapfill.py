"""Classical gap fills compared on every real capture by hold-out: hide measured samples, fill, score on them.

    .venv/bin/python benchmarks/gapfill.py [--files F ...] [--methods linear rigid ...] [--seed 0] [--fraction 0.1]

Captures: every ../shared/data/c3d/**/*.c3d (any case) and ../shared/data/sfu/*.txt with at least ``--min-markers``
(20) usable markers. Used markers: visible in at least 10 % of the take's frames (files declare labels they never
fill, e.g. FunctionalWalk's upper body, sub_labels' 26 model points) and not a derived point the reader keeps
(names with Center/Centre, e.g. FunctionalWalk's hip centres: computed from the pelvis markers, they would flatter
the rigid fill). The take is cropped to the frames where some used marker is visible. A take whose markers move
implausibly fast as read (median speed over 10 m/s) is skipped and reported: its data is misread, not occluded.

Protocols (seeded, :func:`solver.capture.holdout.hide_runs`): 10 % of the used markers' visible samples hidden in
runs of 10-60 frames, and in runs of 60-240 frames. Errors are on the hidden samples a method filled (mm); coverage
is the share of hidden samples it filled (a method may leave a sample NaN: linear/spline at a take's edges or
beyond their max gap, rigid/pattern without donors). frames/s = take frames / wall time of the fill.

Methods are a registry, :data:`METHODS`: name -> callable ``(capture, pos_with_holes, visible_with_holes) ->
filled (T, M, 3)`` (NaN = not filled). ``capture`` is the cropped take with only the used markers and with the
hold-out applied (its positions / visible are the two arrays passed; fps, marker_names and labels are the file's),
so a solver that takes a Capture can be plugged in as it is. Add one with ``METHODS["name"] = fn`` before
:func:`main` (e.g. from another script: import this module, extend METHODS, call ``main()``).
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occlu.formats import load_capture  # noqa: E402
from solver.capture import fills  # noqa: E402
from solver.capture.holdout import make_holdout, score_holdout, usable_columns, visible_residual  # noqa: E402

DATA = REPO.parent / "shared" / "data"
PROTOCOLS = {"10-60": (10, 60), "60-240": (60, 240)}
DERIVED = re.compile(r"cent(er|re)", re.IGNORECASE)
MIN_VISIBLE = 0.1
MAX_MEDIAN_SPEED = 10.0    # m/s; a take whose markers move faster than this (median) is misread, not filled

Method = Callable[[object, np.ndarray, np.ndarray], np.ndarray]

METHODS: dict[str, Method] = {
    "linear": lambda cap, pos, vis: fills.fill_linear(pos, vis),
    "spline": lambda cap, pos, vis: fills.fill_spline(pos, vis, fps=cap.fps),
    "rigid": lambda cap, pos, vis: fills.fill_rigid(pos, vis),
    "pattern": lambda cap, pos, vis: fills.fill_pattern(pos, vis),
    "chain": lambda cap, pos, vis: fills.fill(pos, vis, fps=cap.fps).positions,
}
CHAIN_NOTE = "chain = " + " > ".join(fills.DEFAULT_CHAIN) + " (each fills what the ones before left)"


def default_files() -> list[Path]:
    c3d = sorted(p for p in (DATA / "c3d").rglob("*") if p.is_file() and p.suffix.lower() == ".c3d")
    return c3d + sorted((DATA / "sfu").glob("*.txt"))


@dataclass
class Take:
    path: Path
    cap: object            # the cropped Capture with the used markers only
    n_file: int            # markers the reader returned
    dropped_unseen: int    # never / almost never visible
    dropped_derived: int   # derived points (hip centres)
    first: int             # crop: first frame kept in the file's frames
    frames_file: int


def prepare(path: Path) -> Take:
    cap = load_capture(path)
    derived = np.array([bool(DERIVED.search(n)) for n in cap.marker_names], dtype=bool)
    seen = np.zeros(cap.n_markers, dtype=bool)
    seen[usable_columns(cap.visible, MIN_VISIBLE)] = True
    used = np.flatnonzero(seen & ~derived)
    vis = cap.visible[:, used]
    rows = np.flatnonzero(vis.any(axis=1))
    a, b = (int(rows[0]), int(rows[-1]) + 1) if rows.size else (0, 0)
    sub = replace(cap, positions=cap.positions[a:b][:, used], visible=vis[a:b],
                  marker_names=[cap.marker_names[i] for i in used], labels=[cap.labels[i] for i in used])
    return Take(path, sub, cap.n_markers, int((~seen).sum()), int((seen & derived).sum()), a, cap.n_frames)


def median_speed(cap) -> float:
    """Median marker speed (m/s) over consecutive visible samples: a plausibility check of what the reader
    returned (walking markers move at ~1 m/s; a scrambled file at 100+ m/s)."""
    both = cap.visible[1:] & cap.visible[:-1]
    step = np.linalg.norm(np.diff(cap.positions, axis=0), axis=-1)[both]
    return float(np.median(step) * cap.fps) if step.size else float("nan")


def run_method(fn: Method, take: Take, pos_h: np.ndarray, vis_h: np.ndarray, hidden: np.ndarray) -> dict:
    cap_h = replace(take.cap, positions=pos_h.copy(), visible=vis_h.copy())
    t0 = time.perf_counter()
    out = np.asarray(fn(cap_h, pos_h.copy(), vis_h.copy()), dtype=np.float64)
    dt = time.perf_counter() - t0
    s = score_holdout(out, take.cap.positions, hidden)
    return {"score": s, "seconds": dt, "fps": take.cap.n_frames / dt if dt > 0 else float("inf"),
            "visible_mm": visible_residual(out, take.cap.positions, vis_h),
            "err": _errors(out, take.cap.positions, hidden)}


def _errors(out: np.ndarray, truth: np.ndarray, hidden: np.ndarray) -> np.ndarray:
    f = out[hidden]
    ok = np.isfinite(f).all(axis=-1)
    return np.linalg.norm(f[ok] - truth[hidden][ok], axis=-1) * 1000.0


def _f(x: float, nd: int = 1) -> str:
    return "-" if not np.isfinite(x) else f"{x:.{nd}f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", nargs="*", type=Path, default=None, help="captures (default: every real capture)")
    ap.add_argument("--methods", nargs="*", default=None, help=f"subset of: {', '.join(METHODS)}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fraction", type=float, default=0.1, help="fraction of visible samples hidden")
    ap.add_argument("--min-markers", type=int, default=20)
    a = ap.parse_args(argv)
    names = a.methods or list(METHODS)
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        ap.error(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(METHODS)}")
    files = a.files if a.files else default_files()
    t_start = time.perf_counter()
    takes, skipped = [], []
    for f in files:
        try:
            take = prepare(Path(f))
        except Exception as err:  # a file the reader rejects is reported, not fatal
            skipped.append((Path(f), f"not readable: {err}"))
            continue
        m_used = take.cap.n_markers
        if m_used < a.min_markers:
            skipped.append((Path(f), f"{m_used} usable markers (< {a.min_markers}) of {take.n_file}"))
            continue
        speed = median_speed(take.cap)
        if not speed <= MAX_MEDIAN_SPEED:
            skipped.append((Path(f), f"implausible trajectories as read (median marker speed {speed:.0f} m/s): "
                                     f"the file is misread, there is nothing to fill"))
            continue
        takes.append(take)

    # results[protocol][file][method]
    results: dict[str, dict[str, dict[str, dict]]] = {p: {} for p in PROTOCOLS}
    hidden_n: dict[str, dict[str, int]] = {p: {} for p in PROTOCOLS}
    for take in takes:
        cap = take.cap
        for p, (lo, hi) in PROTOCOLS.items():
            rng = np.random.default_rng(a.seed)
            pos_h, vis_h, hidden = make_holdout(cap.positions, cap.visible, a.fraction, rng, lo, hi)
            hidden_n[p][_rel(take.path)] = int(hidden.sum())
            results[p][_rel(take.path)] = {n: run_method(METHODS[n], take, pos_h, vis_h, hidden) for n in names}
    elapsed = time.perf_counter() - t_start

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# Gap fills by hold-out on real captures ({len(takes)} used, {len(skipped)} skipped)\n")
    print(f"seed {a.seed}; {100 * a.fraction:.0f} % of the used markers' visible samples hidden per protocol; "
          f"{CHAIN_NOTE}; spline max gap {fills.DEFAULT_SPLINE_SECONDS} s; "
          f"{elapsed:.0f} s total on {os.cpu_count()} CPUs (load average {load:.1f} at the end; frames/s is wall "
          f"time, so it is only as steady as the machine)\n")
    print("## Captures\n")
    print("| file | fps | frames used (of file) | markers used (of file) | dropped: unseen / derived "
          "| missing in used % | hidden 10-60 | hidden 60-240 |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for take in takes:
        c = take.cap
        nm = _rel(take.path)
        print(f"| {_rel(take.path)} | {c.fps:g} | {c.n_frames} ({take.frames_file}) | {c.n_markers} ({take.n_file}) "
              f"| {take.dropped_unseen} / {take.dropped_derived} | {100 * (1 - c.visible.mean()):.1f} "
              f"| {hidden_n['10-60'][nm]} | {hidden_n['60-240'][nm]} |")
    for path, why in skipped:
        print(f"| {_rel(path)} | skipped: {why} | | | | | | |")

    for p in PROTOCOLS:
        print(f"\n## Runs of {p} frames: pooled over all captures\n")
        print("Errors over every hidden sample a method filled, all captures pooled; coverage = filled / hidden; "
              "frames/s = all frames / all fill time.\n")
        print("| method | coverage % | mean mm | median mm | p95 mm | mean of per-file means mm | worst file mean mm "
              "| frames/s |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|")
        for n in names:
            rs = [results[p][f][n] for f in results[p]]
            e = np.concatenate([r["err"] for r in rs]) if rs else np.zeros(0)
            nh = sum(r["score"].n_hidden for r in rs)
            means = np.array([r["score"].mean_mm for r in rs])
            finite = means[np.isfinite(means)]
            frames = sum(t.cap.n_frames for t in takes)
            secs = sum(r["seconds"] for r in rs)
            worst = ""
            if finite.size:
                k = int(np.nanargmax(np.where(np.isfinite(means), means, -np.inf)))
                worst = f"{means[k]:.1f} ({list(results[p])[k]})"
            print(f"| {n} | {100 * e.size / max(nh, 1):.1f} | {_f(e.mean() if e.size else np.nan)} "
                  f"| {_f(np.median(e) if e.size else np.nan)} | {_f(np.percentile(e, 95) if e.size else np.nan)} "
                  f"| {_f(finite.mean() if finite.size else np.nan)} | {worst} | {frames / secs:.0f} |")
        print(f"\n## Runs of {p} frames: mean mm (coverage %) per capture\n")
        print("| file | " + " | ".join(names) + " |")
        print("|---|" + "---:|" * len(names))
        for f, row in results[p].items():
            cells = [f"{_f(row[n]['score'].mean_mm)} ({100 * row[n]['score'].coverage:.0f})" for n in names]
            print(f"| {f} | " + " | ".join(cells) + " |")
        print(f"\n## Runs of {p} frames: every capture and method\n")
        print("| file | method | coverage % | mean mm | median mm | p95 mm | visible residual mm | frames/s |")
        print("|---|---|---:|---:|---:|---:|---:|---:|")
        for f, row in results[p].items():
            for n in names:
                r = row[n]
                s = r["score"]
                print(f"| {f} | {n} | {100 * s.coverage:.1f} | {_f(s.mean_mm)} | {_f(s.median_mm)} "
                      f"| {_f(s.p95_mm)} | {_f(r['visible_mm'], 2)} | {r['fps']:.0f} |")
    return 0


def _rel(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(DATA.resolve()))
    except ValueError:
        return str(path)


if __name__ == "__main__":
    sys.exit(main())
