"""Classical gap fills compared on every real capture by hold-out: hide measured samples, fill, score on them.

    .venv/bin/python benchmarks/gapfill.py [--files F ...] [--methods linear rigid auto ...] [--protocols 10-60]
        [--seed 0] [--fraction 0.1] [--time-auto F ...]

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
:func:`main` (e.g. from another script: import this module, extend METHODS, call ``main()``). A method that does not
apply to a capture raises :class:`NotApplicable` (reported "n/a", left out of the pooled numbers).

The capture-level solver (:func:`solver.capture.take.solve_take`) is registered as two methods, on the holed take:

- ``auto``: ``fill_method="auto"``, with the packaged network prior when the take's labels match the network's marker
  set (:func:`solver.capture.matching.match_markers` on the holed take); else with a skeleton started from the labels
  the packaged marker layouts name (:mod:`solver.capture.initpose`; Plug-in Gait takes), else classical fills only
  (per-gap choice among them by its own cross-validation holes).
- ``kinematic``: ``fill_method="kinematic"`` (the fitted skeleton's markers, the default chain for what it leaves);
  n/a where no skeleton could be made.

The network is loaded once, before any timing (frames/s excludes loading). The section "auto vs the best classical
method" compares auto per file with the classical method capture software has (linear, spline, rigid, pattern) of
lowest mean error among those whose coverage is at least 95 % of auto's (spline never qualifies on these takes: it
stops at its max gap), also on the hidden samples both filled; "auto vs the best fill" does the same with every fill
here, the local-frame regression fill and the chain included. ``--time-auto F`` times the whole auto solve of F as
read (no crop, no hold-out), model loading excluded, ``--repeat`` times in one process.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import re
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occlu.core.errors import InputError  # noqa: E402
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
    "regression": lambda cap, pos, vis: fills.fill_regression(pos, vis, fps=cap.fps),
    "chain": lambda cap, pos, vis: fills.fill(pos, vis, fps=cap.fps).positions,
}
CHAIN_NOTE = "chain = " + " > ".join(fills.DEFAULT_CHAIN) + " (each fills what the ones before left)"
#: the classical fills capture software has (the issue's baseline): auto's first comparison
CLASSICAL = ("linear", "spline", "rigid", "pattern")
#: every fill above, this project's local-frame regression and the chain included: auto's second comparison
FILLS = tuple(METHODS)
#: a classical method must fill at least this share of what auto filled to count as "best classical"
BEST_MIN_COVERAGE = 0.95
#: auto meets the target on a file when its mean error is at most this times the best classical method's
WITHIN = 1.10
#: seed of solve_take's own cross-validation holes (set from --seed by main)
SEED = 0
#: solve_take's body-shape prior (set from --shape-prior by main)
SHAPE_PRIOR = "auto"


class NotApplicable(Exception):
    """A method that does not apply to a capture (reported "n/a")."""


#: what the last method call left for run_method (solve_take: the method per sample, whether the network was used)
LAST_INFO: dict = {}
_NET: dict = {}


def network():
    """(model, checkpoint) of the packaged default model (or ``--model``'s) on the CPU, loaded once."""
    if "model" not in _NET:
        from solver.capture.solve import default_model_path
        from solver.checkpoint import load_checkpoint

        _NET["model"], _NET["checkpoint"] = load_checkpoint(_NET.get("path") or default_model_path(), "cpu")
    return _NET["model"], _NET["checkpoint"]


def network_match(cap):
    """The network's :class:`~solver.capture.matching.MarkerMatch` for ``cap``, None for other marker sets."""
    from solver.capture.matching import match_markers

    try:
        return match_markers(cap, network()[1]["marker_names"])
    except InputError:
        return None


def _take_method(fill_method: str, needs_skeleton: bool) -> Method:
    def fn(cap, pos, vis):
        from solver.capture.take import solve_take

        model, ck = network()
        holed = replace(cap, positions=pos, visible=vis)
        match = network_match(holed)
        sol = solve_take(holed, model=model if match is not None else None,
                         checkpoint=ck if match is not None else None, match=match, fill_method=fill_method,
                         seed=SEED, shape_prior=SHAPE_PRIOR)
        if needs_skeleton and sol.skeleton_source != "kinematic":
            raise NotApplicable("no skeleton: the capture's labels neither match the network's marker set nor "
                                "name enough marker-layout landmarks")
        n = sol.n_file_columns
        LAST_INFO.update(method=np.asarray(sol.method[:, :n]), network=bool(sol.info.get("network")),
                         skeleton=sol.skeleton_source,
                         timings=dict(sol.info.get("timings", {})), warnings=list(sol.warnings))
        return sol.positions[:, :n]
    return fn


METHODS["auto"] = _take_method("auto", needs_skeleton=False)
METHODS["kinematic"] = _take_method("kinematic", needs_skeleton=True)
NETWORK_METHODS = ("auto", "kinematic")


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
    """Score one method on one holed take; ``{"na": why}`` when it raises :class:`NotApplicable`."""
    cap_h = replace(take.cap, positions=pos_h.copy(), visible=vis_h.copy())
    LAST_INFO.clear()
    t0 = time.perf_counter()
    try:
        out = np.asarray(fn(cap_h, pos_h.copy(), vis_h.copy()), dtype=np.float64)
    except NotApplicable as why:
        return {"na": str(why)}
    dt = time.perf_counter() - t0
    s = score_holdout(out, take.cap.positions, hidden)
    err_h = _errors(out, take.cap.positions, hidden)
    r = {"score": s, "seconds": dt, "fps": take.cap.n_frames / dt if dt > 0 else float("inf"),
         "visible_mm": visible_residual(out, take.cap.positions, vis_h),
         "err": err_h[np.isfinite(err_h)], "err_h": err_h}
    if "method" in LAST_INFO:  # solve_take: which fill the hidden samples got
        used = LAST_INFO["method"][hidden]
        r["filled_by"] = {str(k): int((used == k).sum()) for k in set(used.tolist()) if k}
        r["network"] = LAST_INFO["network"]
        r["skeleton"] = LAST_INFO["skeleton"]
        r["timings"] = LAST_INFO["timings"]
    return r


def _errors(out: np.ndarray, truth: np.ndarray, hidden: np.ndarray) -> np.ndarray:
    """Error (mm) per hidden sample, in ``hidden``'s order; NaN where the method left it unfilled."""
    f = out[hidden]
    ok = np.isfinite(f).all(axis=-1)
    e = np.full(ok.shape, np.nan)
    e[ok] = np.linalg.norm(f[ok] - truth[hidden][ok], axis=-1) * 1000.0
    return e


def best_classical(row: dict, coverage: float = 1.0, among: tuple[str, ...] = CLASSICAL) -> str | None:
    """The method of ``among`` of lowest mean error among those whose coverage is >= BEST_MIN_COVERAGE *
    ``coverage`` (auto's)."""
    ok = [n for n in among if n in row and "na" not in row[n] and np.isfinite(row[n]["score"].mean_mm)
          and row[n]["score"].coverage >= BEST_MIN_COVERAGE * coverage]
    return min(ok, key=lambda n: row[n]["score"].mean_mm) if ok else None


def _common_ratio(a: dict, b: dict) -> float:
    """mean error of ``a`` / mean error of ``b`` over the hidden samples both filled."""
    both = np.isfinite(a["err_h"]) & np.isfinite(b["err_h"])
    return float(a["err_h"][both].mean() / b["err_h"][both].mean()) if both.any() else float("nan")


def time_auto(path: Path, seed: int = 0) -> dict:
    """The whole auto solve of ``path`` as read (no crop, no hold-out): frames/s, model loading excluded."""
    from solver.capture.take import solve_take

    model, ck = network()
    cap = load_capture(path)
    t0 = time.perf_counter()
    match = network_match(cap)
    sol = solve_take(cap, model=model if match is not None else None, checkpoint=ck if match is not None else None,
                     match=match, fill_method="auto", seed=seed, shape_prior=SHAPE_PRIOR)
    dt = time.perf_counter() - t0
    return {"frames": cap.n_frames, "markers": cap.n_markers, "seconds": dt, "fps": cap.n_frames / dt,
            "network": match is not None, "timings": dict(sol.info.get("timings", {}))}


def _f(x: float, nd: int = 1) -> str:
    return "-" if not np.isfinite(x) else f"{x:.{nd}f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", nargs="*", type=Path, default=None, help="captures (default: every real capture)")
    ap.add_argument("--methods", nargs="*", default=None, help=f"subset of: {', '.join(METHODS)}")
    ap.add_argument("--protocols", nargs="*", default=None, help=f"subset of: {', '.join(PROTOCOLS)}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", type=Path, default=None, help="the network's checkpoint (default: the shipped model)")
    ap.add_argument("--fraction", type=float, default=0.1, help="fraction of visible samples hidden")
    ap.add_argument("--min-markers", type=int, default=20)
    ap.add_argument("--time-auto", nargs="*", type=Path, default=None, metavar="F",
                    help="only time the whole auto solve of these captures as read (frames/s, loading excluded)")
    ap.add_argument("--repeat", type=int, default=1, help="--time-auto: solves per capture in one process")
    ap.add_argument("--shape-prior", nargs="?", const="on", default="auto", choices=("off", "on", "auto"),
                    help="auto and kinematic calibrate with the body-bank shape prior (mocap-solve --shape-prior, "
                         "default auto; bare: on)")
    a = ap.parse_args(argv)
    global SEED, SHAPE_PRIOR
    SEED, SHAPE_PRIOR = a.seed, a.shape_prior
    if a.model is not None:
        _NET["path"] = a.model
    if a.time_auto:
        return _print_time_auto(a.time_auto, a.seed, max(1, a.repeat))
    names = a.methods or list(METHODS)
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        ap.error(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(METHODS)}")
    protocols = a.protocols or list(PROTOCOLS)
    bad = [p for p in protocols if p not in PROTOCOLS]
    if bad:
        ap.error(f"unknown protocol(s) {', '.join(bad)}; known: {', '.join(PROTOCOLS)}")
    files = a.files if a.files else default_files()
    if any(n in NETWORK_METHODS for n in names):
        network()  # loaded once, outside every timing
    prov = provenance()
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
    results: dict[str, dict[str, dict[str, dict]]] = {p: {} for p in protocols}
    hidden_n: dict[str, dict[str, int]] = {p: {} for p in PROTOCOLS}
    for take in takes:
        cap = take.cap
        for p, (lo, hi) in PROTOCOLS.items():
            rng = np.random.default_rng(a.seed)
            pos_h, vis_h, hidden = make_holdout(cap.positions, cap.visible, a.fraction, rng, lo, hi)
            hidden_n[p][_rel(take.path)] = int(hidden.sum())
            if p not in protocols:
                continue
            results[p][_rel(take.path)] = row = {}
            for n in names:
                row[n] = run_method(METHODS[n], take, pos_h, vis_h, hidden)
                if "na" not in row[n]:
                    print(f"[{time.perf_counter() - t_start:6.0f} s] {p} {_rel(take.path)} {n}: "
                          f"{row[n]['score'].mean_mm:.1f} mm, {row[n]['seconds']:.1f} s", file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - t_start

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# Gap fills by hold-out on real captures ({len(takes)} used, {len(skipped)} skipped)\n")
    print(f"command: {' '.join(['benchmarks/gapfill.py', *(argv if argv is not None else sys.argv[1:])])}\n")
    print(f"{_provenance_note(prov)}\n")
    print(f"seed {a.seed}; {100 * a.fraction:.0f} % of the used markers' visible samples hidden per protocol; "
          f"{CHAIN_NOTE}; spline max gap {fills.DEFAULT_SPLINE_SECONDS} s; "
          f"{elapsed:.0f} s total on {os.cpu_count()} CPUs (load average {load:.1f} at the end; frames/s is wall "
          f"time, so it is only as steady as the machine)\n")
    print("## Captures\n")
    print("| file | fps | frames used (of file) | markers used (of file) | dropped: unseen / derived "
          "| missing in used % | hidden 10-60 | hidden 60-240 | network labels matched |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for take in takes:
        c = take.cap
        nm = _rel(take.path)
        print(f"| {_rel(take.path)} | {c.fps:g} | {c.n_frames} ({take.frames_file}) | {c.n_markers} ({take.n_file}) "
              f"| {take.dropped_unseen} / {take.dropped_derived} | {100 * (1 - c.visible.mean()):.1f} "
              f"| {hidden_n['10-60'][nm]} | {hidden_n['60-240'][nm]} | {_matched(c, names)} |")
    for path, why in skipped:
        print(f"| {_rel(path)} | skipped: {why} | | | | | | | |")

    for p in protocols:
        print(f"\n## Runs of {p} frames: pooled over all captures\n")
        print("Errors over every hidden sample a method filled, all captures pooled; coverage = filled / hidden; "
              "frames/s = all frames / all fill time.\n")
        print("A method that does not apply to a capture (n/a) is left out: the files column says how many it ran "
              "on, so methods with different counts are not pooled over the same captures.\n")
        print("| method | files | coverage % | mean mm | median mm | p95 mm | mean of per-file means mm "
              "| worst file mean mm | frames/s |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
        by_path = {_rel(t.path): t for t in takes}
        for n in names:
            fs = [f for f in results[p] if "na" not in results[p][f][n]]
            rs = [results[p][f][n] for f in fs]
            e = np.concatenate([r["err"] for r in rs]) if rs else np.zeros(0)
            nh = sum(r["score"].n_hidden for r in rs)
            means = np.array([r["score"].mean_mm for r in rs])
            finite = means[np.isfinite(means)]
            frames = sum(by_path[f].cap.n_frames for f in fs)
            secs = sum(r["seconds"] for r in rs)
            worst = ""
            if finite.size:
                k = int(np.nanargmax(np.where(np.isfinite(means), means, -np.inf)))
                worst = f"{means[k]:.1f} ({fs[k]})"
            print(f"| {n} | {len(fs)} | {100 * e.size / max(nh, 1):.1f} | {_f(e.mean() if e.size else np.nan)} "
                  f"| {_f(np.median(e) if e.size else np.nan)} | {_f(np.percentile(e, 95) if e.size else np.nan)} "
                  f"| {_f(finite.mean() if finite.size else np.nan)} | {worst} "
                  f"| {frames / secs if secs > 0 else float('nan'):.0f} |")
        print(f"\n## Runs of {p} frames: mean mm (coverage %) per capture\n")
        print("| file | " + " | ".join(names) + " |")
        print("|---|" + "---:|" * len(names))
        for f, row in results[p].items():
            cells = ["n/a" if "na" in row[n] else
                     f"{_f(row[n]['score'].mean_mm)} ({100 * row[n]['score'].coverage:.0f})" for n in names]
            print(f"| {f} | " + " | ".join(cells) + " |")
        print(f"\n## Runs of {p} frames: every capture and method\n")
        print("| file | method | coverage % | mean mm | median mm | p95 mm | visible residual mm | frames/s |")
        print("|---|---|---:|---:|---:|---:|---:|---:|")
        for f, row in results[p].items():
            for n in names:
                r = row[n]
                if "na" in r:
                    print(f"| {f} | {n} | n/a: {r['na']} | | | | | |")
                    continue
                s = r["score"]
                print(f"| {f} | {n} | {100 * s.coverage:.1f} | {_f(s.mean_mm)} | {_f(s.median_mm)} "
                      f"| {_f(s.p95_mm)} | {_f(r['visible_mm'], 2)} | {r['fps']:.0f} |")
    if "auto" in names:
        _print_auto_vs_best(results, names, CLASSICAL, "the best classical method")
        if any(n in names for n in FILLS if n not in CLASSICAL):
            _print_auto_vs_best(results, names, FILLS, "the best fill (the regression fill and the chain included)")
    return 0


def _matched(cap, names) -> str:
    if not any(n in NETWORK_METHODS for n in names):
        return "-"
    m = network_match(cap)
    return "no" if m is None else f"{m.n_matched} of {len(m.model_names)}"


def _print_auto_vs_best(results: dict, names: list[str], among: tuple[str, ...], what: str) -> None:
    """Per file and protocol: auto against the best of ``among``; the pooled ratio and the 10 % check."""
    have_kin = "kinematic" in names
    ratios: dict[str, list[float]] = {}
    misses: list[str] = []
    print(f"\n## auto vs {what}\n")
    print(f"best = the method ({', '.join(m for m in among if m in names)}) of lowest mean error among those whose "
          f"coverage is >= {100 * BEST_MIN_COVERAGE:.0f} % of auto's; ratio = auto mean / best mean (each on "
          f"the samples it filled); common = the same ratio on the hidden samples both filled; ok = ratio <= "
          f"{WITHIN:.2f}. filled by: the method auto's per-gap choice used on the hidden samples (% of them). auto s: "
          f"wall time of the whole solve (network / kinematic fit / classical fills inside it). prior: what started "
          f"the skeleton (network: the packaged network; layouts: the labels the marker layouts name, no network; "
          f"none: no skeleton, classical fills only).\n")
    print("| protocol | file | prior | auto coverage % | auto mean / median / p95 mm | best "
          "| its coverage % | its mean / median / p95 mm | ratio | common | ok |"
          + (" kinematic mean / median / p95 mm (coverage %) |" if have_kin else "") + " auto filled by | auto s |")
    print("|---|---|---|---:|---:|---|---:|---:|---:|---:|---|" + ("---:|" if have_kin else "") + "---|---:|")
    for p, rows in results.items():
        for f, row in rows.items():
            r = row["auto"]
            s = r["score"]
            b = best_classical(row, s.coverage, among)
            net = "network" if r.get("network") else ("layouts" if r.get("skeleton") == "kinematic" else "none")
            if b is None:
                bcells = "- | - | - | - | - | -"
            else:
                bs = row[b]["score"]
                ratio = s.mean_mm / bs.mean_mm
                ratios.setdefault(p, []).append(ratio)
                ok = ratio <= WITHIN
                if not ok:
                    misses.append(f"{p} {f} ({ratio:.2f})")
                bcells = (f"{b} | {100 * bs.coverage:.1f} | {_f(bs.mean_mm)} / {_f(bs.median_mm)} / {_f(bs.p95_mm)} "
                          f"| {ratio:.2f} | {_common_ratio(r, row[b]):.2f} | {'yes' if ok else 'NO'}")
            kin = ""
            if have_kin:
                k = row["kinematic"]
                kin = " n/a |" if "na" in k else (f" {_f(k['score'].mean_mm)} / {_f(k['score'].median_mm)} / "
                                                  f"{_f(k['score'].p95_mm)} ({100 * k['score'].coverage:.1f}) |")
            nh = max(s.n_hidden, 1)
            by = ", ".join(f"{m} {100 * c / nh:.0f}" for m, c in
                           sorted(r.get("filled_by", {}).items(), key=lambda kv: -kv[1]))
            print(f"| {p} | {f} | {net} | {100 * s.coverage:.1f} | {_f(s.mean_mm)} / {_f(s.median_mm)} / "
                  f"{_f(s.p95_mm)} | {bcells} |{kin} {by} | {r['seconds']:.1f} ({_parts(r.get('timings', {}))}) |")
    print("\n### Pooled\n")
    print("| protocol | files | mean over files of auto / best | median | max | files with auto best (ratio <= 1) "
          f"| files within {100 * (WITHIN - 1):.0f} % (ratio <= {WITHIN:.2f}) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    every = [x for p in ratios for x in ratios[p]]
    for p, xs in [*ratios.items(), ("all run", every)]:
        if not xs:
            continue
        v = np.array(xs)
        print(f"| {p} | {v.size} | {v.mean():.3f} | {np.median(v):.3f} | {v.max():.3f} | {int((v <= 1).sum())} "
              f"| {int((v <= WITHIN).sum())} |")
    print(f"\nauto best or within {100 * (WITHIN - 1):.0f} % of {what} on every file and protocol "
          f"run: {'yes' if not misses else 'no (' + '; '.join(misses) + ')'}")


def _parts(tm: dict) -> str:
    return " / ".join(_f(tm.get(k, np.nan)) for k in ("network_s", "kinematic_s", "classical_s"))


def provenance() -> str:
    """git HEAD and the sha256 (12 hex) of the solver modules the run used (some may be uncommitted)."""
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=False).stdout.strip() or "?"
    except OSError:
        head = "?"
    mods = ["solver/capture/take.py", "solver/capture/auto.py", "solver/capture/kinematic.py",
            "solver/capture/fills.py", "solver/capture/regression.py", "solver/capture/solve.py"]
    sums = []
    for m in mods:
        f = REPO / m
        sums.append(f"{Path(m).name} {hashlib.sha256(f.read_bytes()).hexdigest()[:12]}" if f.exists()
                    else f"{Path(m).name} missing")
    net = Path(_NET.get("path") or REPO / "solver" / "default_model.pt")
    model = (f"model {net.name} {hashlib.sha256(net.read_bytes()).hexdigest()[:12]}" if net.exists()
             else f"model {net} missing")
    return f"git HEAD {head}; " + ", ".join(sums + [model])


def _provenance_note(at_start: str) -> str:
    """``at_start``, and the modules' sums at the end where they differ (git HEAD moving is other work's commits)."""
    now = provenance()
    same = now.split("; ", 1)[1] == at_start.split("; ", 1)[1]
    return f"at the start: {at_start}" + ("" if same else f"\n\nMODULES CHANGED DURING THE RUN, at the end: {now}")


def _print_time_auto(paths: list[Path], seed: int, repeat: int = 1) -> int:
    network()
    prov = provenance()
    rows = []
    for path in paths:
        for k in range(repeat):
            r = time_auto(Path(path), seed)
            tm = r["timings"]
            rows.append(f"| {_rel(path)} | {k + 1} | {r['frames']} | {r['markers']} "
                        f"| {'yes' if r['network'] else 'no'} | {r['seconds']:.1f} | {r['fps']:.0f} "
                        f"| {_f(tm.get('network_s', np.nan))} | {_f(tm.get('kinematic_s', np.nan))} "
                        f"| {_f(tm.get('classical_s', np.nan))} |")
    print(f"command: {' '.join(['benchmarks/gapfill.py', *sys.argv[1:]])}\n\n{_provenance_note(prov)}\n")
    print("| file | run | frames | markers | network | auto solve s | frames/s | network s | kinematic s "
          "| classical s |")
    print("|---|---:|---:|---:|---|---:|---:|---:|---:|---:|")
    print("\n".join(rows))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\n{os.cpu_count()} CPUs, load average {load:.1f} at the end; model loading excluded")
    return 0


def _rel(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(DATA.resolve()))
    except ValueError:
        return str(path)


if __name__ == "__main__":
    sys.exit(main())
