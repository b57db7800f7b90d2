"""Occlusion statistics of marker captures (real files or our generated HDF5 sequences).

All statistics come from the missing-sample mask of each take (``~Capture.visible``):

* per-marker occlusion probability = missing samples / samples, markers matched across inputs by normalised name;
* gaps = maximal runs of consecutive missing frames of one marker. A gap touching the first or last frame of a take
  is an *edge* gap (the subject entering/leaving the volume, or a truncated sequence); all others are *interior*
  gaps (true occlusions). Gap-duration histograms are in SECONDS (n frames / fps) with log-spaced bins, so takes
  at different frame rates compare;
* per-frame occluded ratio = missing markers / markers in that frame;
* per body region (head, torso, arms, hands, waist, legs, feet; see :mod:`occlu.core.marker_names`).

:func:`compute_stats` returns a JSON-able dict (``version`` :data:`STATS_VERSION`); docs/stats.md describes it.
It consumes the takes one at a time (an iterator works: :func:`stats_from_files` reads each HDF5 sequence only when it
is reached) and keeps per-take summaries only (gap lengths as counts per frame rate), so memory follows the longest
take, not the input.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from occlu.core.errors import InputError
from occlu.core.marker_names import OTHER_REGION, REGIONS, body_region

STATS_VERSION = 1
STATS_KIND = "cmu-occlu occlusion statistics"


def default_gap_edges() -> np.ndarray:
    """Log-spaced gap-duration bin edges in seconds: 4 ms .. 32.8 s, two bins per octave (27 edges)."""
    return 0.004 * 2.0 ** (np.arange(27) / 2.0)


def default_ratio_edges() -> np.ndarray:
    """Per-frame occluded-ratio bin edges: 0, 0.05, ..., 1 (the last bin includes 1)."""
    return np.linspace(0.0, 1.0, 21)


# ---------------------------------------------------------------------------------------------------------------
# gaps


def gap_runs(missing: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of consecutive missing frames in a (T, M) mask.

    Returns (marker, start, length) integer arrays, sorted by marker then start; ``start + length`` is the frame
    after the gap.
    """
    missing = np.asarray(missing, dtype=bool)
    T, M = missing.shape
    padded = np.zeros((M, T + 2), dtype=np.int8)
    padded[:, 1:-1] = missing.T
    d = np.diff(padded, axis=1)
    m_s, t_s = np.nonzero(d == 1)
    m_e, t_e = np.nonzero(d == -1)
    return m_s.astype(np.int64), t_s.astype(np.int64), (t_e - t_s).astype(np.int64)


def capture_gaps(missing: np.ndarray):
    """Gaps of a take with an ``interior`` flag: (marker, start, length, interior)."""
    T = missing.shape[0]
    m, s, n = gap_runs(missing)
    interior = (s > 0) & (s + n < T)
    return m, s, n, interior


def _pctl(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else 0.0


def marker_table(missing: np.ndarray, names: Sequence[str]) -> list[dict]:
    """Per-marker gap facts of one take, in frames (same definitions as the shared data's per_marker_gaps.csv)."""
    T, M = missing.shape
    m, s, n, interior = capture_gaps(missing)
    rows = []
    for j in range(M):
        sel = m == j
        lengths = n[sel]
        inner = lengths[interior[sel]]
        rows.append({
            "marker": names[j],
            "missing_frac": float(missing[:, j].mean()) if T else 0.0,
            "n_gaps": int(len(lengths)),
            "n_interior_gaps": int(len(inner)),
            "max_gap_frames": int(lengths.max()) if len(lengths) else 0,
            "median_interior_gap_frames": float(np.median(inner)) if len(inner) else 0.0,
        })
    return rows


def capture_summary(missing: np.ndarray) -> dict:
    """File-level gap facts of one take, in frames (definitions of the shared data's c3d_stats.json)."""
    T, M = missing.shape
    m, s, n, interior = capture_gaps(missing)
    inner = n[interior]
    return {
        "missing_frac": float(missing.mean()) if missing.size else 0.0,
        "markers_with_any_gap": int(missing.any(axis=0).sum()),
        "markers_never_seen": int(missing.all(axis=0).sum()) if T else 0,
        "n_gaps": int(len(n)),
        "n_interior_gaps": int(len(inner)),
        "n_edge_gaps": int(len(n) - len(inner)),
        "median_interior_gap_frames": float(np.median(inner)) if len(inner) else 0.0,
        "p90_interior_gap_frames": _pctl(inner, 90),
        "max_interior_gap_frames": int(inner.max()) if len(inner) else 0,
        "max_gap_frames": int(n.max()) if len(n) else 0,
    }


class GapLengths:
    """A multiset of gap durations (seconds) kept as counts of gap lengths in frames, one count array per frame
    rate: memory follows the longest gap, not the number of gaps. :meth:`median`, :meth:`percentile` and
    :meth:`max` give what ``np.median`` / ``np.percentile`` (linear) / ``max`` give on the concatenated
    durations ``frames / fps``, bit for bit."""

    def __init__(self) -> None:
        self._counts: dict[float, np.ndarray] = {}

    def add(self, frames: np.ndarray, fps: float) -> None:
        frames = np.asarray(frames, dtype=np.int64)
        if not len(frames):
            return
        c = np.bincount(frames)
        old = self._counts.get(fps)
        if old is not None:
            if len(old) < len(c):
                old, c = c, old
            old[:len(c)] += c
            c = old
        self._counts[fps] = c

    def _sorted(self) -> tuple[np.ndarray, np.ndarray]:
        """(distinct durations ascending, their counts)."""
        vals, cnts = [], []
        for fps, c in self._counts.items():
            n = np.nonzero(c)[0]
            vals.append(n / fps)  # the same division as the per-take ``length / fps``
            cnts.append(c[n])
        if not vals:
            return np.zeros(0), np.zeros(0, np.int64)
        v, c = np.concatenate(vals), np.concatenate(cnts)
        order = np.argsort(v, kind="stable")
        return v[order], c[order]

    def __len__(self) -> int:
        return int(sum(int(c.sum()) for c in self._counts.values()))

    def _at(self, k: np.ndarray, v: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The values at positions ``k`` of the sorted multiset."""
        return v[np.searchsorted(np.cumsum(c), k, side="right")]

    def max(self) -> float:
        v, _ = self._sorted()
        return float(v[-1]) if len(v) else 0.0

    def median(self) -> float:
        v, c = self._sorted()
        n = int(c.sum())
        if n == 0:
            return 0.0
        a, b = self._at(np.array([(n - 1) // 2, n // 2]), v, c)
        return float(a) if n % 2 else float(np.mean(np.array([a, b])))

    def percentile(self, q: float) -> float:
        """numpy's default (linear) percentile, step by step as ``np.percentile`` takes it: virtual index
        ``(n - 1) * q / 100``, its floor and the next one (both the last value past the end), weight = the
        fraction, and numpy's two-sided lerp (tests/test_streaming.py holds it to ``np.percentile``)."""
        v, c = self._sorted()
        n = int(c.sum())
        if n == 0:
            return 0.0
        virtual = np.asanyarray((n - 1) * np.true_divide(q, 100))
        prev = np.floor(virtual)
        if virtual >= n - 1:
            lo = hi = n - 1
            prev = np.float64(-1.0)
        else:
            lo, hi = int(prev), int(prev) + 1
        gamma = np.asanyarray(virtual - prev, dtype=virtual.dtype)
        a, b = self._at(np.array([lo, hi]), v, c)
        diff = b - a
        out = a + diff * gamma
        if gamma >= 0.5:
            out = b - diff * (1 - gamma)
        return float(out)


def _hist(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Histogram with values outside the edges clipped into the first/last bin."""
    if len(values) == 0:
        return np.zeros(len(edges) - 1, dtype=np.int64)
    clipped = np.clip(values, edges[0], edges[-1])
    counts, _ = np.histogram(clipped, bins=edges)
    return counts.astype(np.int64)


def _probs(counts: np.ndarray) -> list[float]:
    total = counts.sum()
    return (counts / total).tolist() if total else [0.0] * len(counts)


def _file_md5(path: str, cache: dict) -> str | None:
    if path in cache:
        return cache[path]
    digest = None
    if path and os.path.isfile(path):
        h = hashlib.md5()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        digest = h.hexdigest()
    cache[path] = digest
    return digest


# ---------------------------------------------------------------------------------------------------------------
# the statistics


def compute_stats(captures, gap_edges_s: Sequence[float] | None = None,
                  ratio_edges: Sequence[float] | None = None, progress: bool = False,
                  region_map: dict[str, str] | None = None) -> dict:
    """Occlusion statistics of one or several takes (:class:`~occlu.formats.capture.Capture`), as a JSON-able dict.

    ``region_map``: body region of marker names the built-in table does not know (another lab's labels); names not
    in it get :func:`~occlu.core.marker_names.body_region`. Values must be one of ``REGIONS`` or ``'other'``.
    """
    from occlu.core.capture import Capture

    if isinstance(captures, Capture):
        captures = [captures]
    gap_edges = np.asarray(default_gap_edges() if gap_edges_s is None else gap_edges_s, dtype=np.float64)
    r_edges = np.asarray(default_ratio_edges() if ratio_edges is None else ratio_edges, dtype=np.float64)
    if gap_edges.ndim != 1 or len(gap_edges) < 2 or np.any(np.diff(gap_edges) <= 0) or gap_edges[0] <= 0:
        raise InputError(None, "gap_edges_s", "need >= 2 increasing positive bin edges (seconds)")
    if r_edges.ndim != 1 or len(r_edges) < 2 or np.any(np.diff(r_edges) <= 0):
        raise InputError(None, "ratio_edges", "need >= 2 increasing bin edges")

    nb = len(gap_edges) - 1
    names: list[str] = []
    index: dict[str, int] = {}
    acc = {k: [] for k in ("samples", "missing", "interior", "edge", "max_gap_s")}
    m_hist_in: list[np.ndarray] = []
    hist_in = np.zeros(nb, np.int64)
    hist_edge = np.zeros(nb, np.int64)
    ratio_counts = np.zeros(len(r_edges) - 1, np.int64)
    no_occl_frames = 0
    total_frames = 0
    duration = 0.0
    interior_all = GapLengths()
    inputs = []
    md5_cache: dict = {}

    it = captures
    if progress:
        from tqdm import tqdm
        it = tqdm(captures, desc="stats", unit="take", file=__import__("sys").stderr)
    takes = 0
    for cap in it:
        takes += 1
        miss = ~cap.visible
        T, M = miss.shape
        if T == 0 or M == 0:
            raise InputError(cap.source, "frames", "take has no frames or no markers")
        fps = float(cap.fps)
        m, s, n, interior = capture_gaps(miss)
        dur = n / fps
        cols = []
        for nm in cap.marker_names:
            if nm not in index:
                index[nm] = len(names)
                names.append(nm)
                for k in acc:
                    acc[k].append(0 if k != "max_gap_s" else 0.0)
                m_hist_in.append(np.zeros(nb, np.int64))
            cols.append(index[nm])
        cols = np.asarray(cols)
        for j in range(M):
            g = cols[j]
            sel = m == j
            acc["samples"][g] += T
            acc["missing"][g] += int(miss[:, j].sum())
            acc["interior"][g] += int((sel & interior).sum())
            acc["edge"][g] += int((sel & ~interior).sum())
            if sel.any():
                acc["max_gap_s"][g] = max(acc["max_gap_s"][g], float(dur[sel].max()))
            m_hist_in[g] += _hist(dur[sel & interior], gap_edges)
        hist_in += _hist(dur[interior], gap_edges)
        hist_edge += _hist(dur[~interior], gap_edges)
        interior_all.add(n[interior], fps)
        ratio = miss.sum(axis=1) / M
        ratio_counts += _hist(ratio, r_edges)
        no_occl_frames += int((ratio == 0).sum())
        total_frames += T
        duration += T / fps
        entry = {
            "file": Path(cap.source).name if cap.source else "",
            "sequence": cap.name,
            "md5": _file_md5(cap.source, md5_cache),
            "frames": T,
            "fps": fps,
            "markers": M,
            "units": cap.units,
            "up_axis": cap.up_axis,
        }
        entry.update(capture_summary(miss))
        inputs.append(entry)

    if not takes:
        raise InputError(None, "inputs", "no captures to compute statistics on")
    samples = np.asarray(acc["samples"], np.int64)
    missing = np.asarray(acc["missing"], np.int64)
    occl_p = np.where(samples > 0, missing / np.maximum(samples, 1), 0.0)
    region_map = dict(region_map or {})
    for nm, reg in region_map.items():
        if reg not in REGIONS + (OTHER_REGION,):
            raise InputError(None, f"region_map.{nm}", f"unknown region {reg!r}; one of {', '.join(REGIONS)}, other")
    regions_of = [region_map.get(nm) or body_region(nm) for nm in names]

    regions = {}
    for reg in REGIONS + (OTHER_REGION,):
        idx = [i for i, r in enumerate(regions_of) if r == reg]
        if not idx and reg == OTHER_REGION:
            continue
        smp = int(samples[idx].sum()) if idx else 0
        mis = int(missing[idx].sum()) if idx else 0
        h = np.sum([m_hist_in[i] for i in idx], axis=0) if idx else np.zeros(nb, np.int64)
        regions[reg] = {
            "markers": [names[i] for i in idx],
            "samples": smp,
            "missing": mis,
            "occlusion_probability": mis / smp if smp else 0.0,
            "n_interior_gaps": int(sum(acc["interior"][i] for i in idx)),
            "n_edge_gaps": int(sum(acc["edge"][i] for i in idx)),
            "interior_gap_counts": np.asarray(h, np.int64).tolist(),
        }

    total_samples = int(samples.sum())
    return {
        "version": STATS_VERSION,
        "kind": STATS_KIND,
        "inputs": inputs,
        "totals": {
            "takes": takes,
            "frames": int(total_frames),
            "duration_s": float(duration),
            "marker_samples": total_samples,
            "missing_frac": float(missing.sum() / total_samples) if total_samples else 0.0,
            "n_interior_gaps": int(hist_in.sum()),
            "n_edge_gaps": int(hist_edge.sum()),
            "interior_gap_s": {
                "median": interior_all.median(),
                "p90": interior_all.percentile(90),
                "max": interior_all.max(),
            },
        },
        "markers": {
            "names": names,
            "regions": regions_of,
            "samples": samples.tolist(),
            "missing": missing.tolist(),
            "occlusion_probability": occl_p.tolist(),
            "n_interior_gaps": [int(v) for v in acc["interior"]],
            "n_edge_gaps": [int(v) for v in acc["edge"]],
            "max_gap_s": [float(v) for v in acc["max_gap_s"]],
        },
        "gap_duration": {
            "unit": "s",
            "bin_edges": gap_edges.tolist(),
            "note": "gaps outside the edges are counted in the first/last bin",
            "interior": {"counts": hist_in.tolist(), "probabilities": _probs(hist_in)},
            "edge": {"counts": hist_edge.tolist(), "probabilities": _probs(hist_edge)},
            "all": {"counts": (hist_in + hist_edge).tolist(), "probabilities": _probs(hist_in + hist_edge)},
        },
        "occluded_ratio": {
            "bin_edges": r_edges.tolist(),
            "counts": ratio_counts.tolist(),
            "probabilities": _probs(ratio_counts),
            "frames_without_occlusion": int(no_occl_frames),
            "fraction_without_occlusion": no_occl_frames / total_frames if total_frames else 0.0,
        },
        "regions": regions,
    }


def stats_from_files(paths: Iterable[str | os.PathLike], fps: float | None = None, progress: bool = False,
                     **kwargs) -> dict:
    """Read every file (any format :func:`~occlu.formats.iter_captures` reads) and compute the statistics. The
    takes are read one at a time as the statistics reach them (an HDF5 file a sequence at a time)."""
    paths = list(paths)
    if not paths:
        raise InputError(None, "FILES", "no input files")
    return compute_stats(_captures_of(paths, fps, progress), progress=False, **kwargs)


def _captures_of(paths: list, fps: float | None, progress: bool) -> Iterator:
    from occlu.formats import iter_captures

    it = paths
    if progress:
        from tqdm import tqdm
        it = tqdm(paths, desc="read", unit="file", file=__import__("sys").stderr)
    for p in it:
        if Path(p).suffix.lower() in (".h5", ".hdf5"):
            yield from iter_captures(p)
        else:
            yield from iter_captures(p, fps=fps)


def validate_stats(stats: dict, source="stats") -> dict:
    """Check that a dict looks like :func:`compute_stats` output (InputError naming the missing field otherwise)."""
    if not isinstance(stats, dict):
        raise InputError(source, None, "not a JSON object")
    if stats.get("version") != STATS_VERSION:
        raise InputError(source, "version", f"expected {STATS_VERSION}, got {stats.get('version')!r}")
    for key in ("markers", "gap_duration", "occluded_ratio", "regions", "totals"):
        if key not in stats:
            raise InputError(source, key, "missing")
    for key in ("names", "occlusion_probability"):
        if key not in stats["markers"]:
            raise InputError(source, f"markers.{key}", "missing")
    if "bin_edges" not in stats["gap_duration"] or "interior" not in stats["gap_duration"]:
        raise InputError(source, "gap_duration", "needs bin_edges and interior")
    return stats
