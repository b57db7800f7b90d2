"""What the donor-based gap fills share: checked marker arrays, the runs of missing samples, pairwise distance
statistics and rigid-donor ranking (the batched Kabsch kernels are :mod:`solver.capture.kabsch`).

The rigid fill (:mod:`solver.capture.fills`) and the local-frame regression fill (:mod:`solver.capture.regression`)
both carry a missing marker with donor markers whose distance to it stays nearly constant over the take; this module
holds what both need, so neither imports the other's internals.
"""
from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict

import numba as nb
import numpy as np


__all__ = ["check_take", "missing_runs", "output_like", "distance_stats", "rank_rigid_donors"]

#: distance_stats results kept for takes already seen (the rigid and the regression fill both rank donors on the same
#: take, and solve_take fills the take and the take with cross-validation holes): keyed by the take's content
_STATS_KEEP = 4
_stats_cache: OrderedDict = OrderedDict()
_stats_lock = threading.Lock()


def check_take(pos: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``pos`` as C-contiguous float64 (a reader's transposed view is copied once here, not in every kernel
    call) and ``visible`` as bool, their shapes checked."""
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    visible = np.asarray(visible, dtype=bool)
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise ValueError(f"pos must be (T, M, 3), got {pos.shape}")
    if visible.shape != pos.shape[:2]:
        raise ValueError(f"visible must be {pos.shape[:2]}, got {visible.shape}")
    return pos, visible


def missing_runs(visible: np.ndarray, max_gap: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(marker, start, stop) arrays of every run of missing samples (only those up to ``max_gap`` frames, when
    given), ordered by marker then start."""
    t, m = visible.shape
    miss = np.zeros((t + 2, m), dtype=np.int8)
    miss[1:-1] = ~visible
    d = np.diff(miss, axis=0)                      # +1 where a gap starts, -1 where it stops
    sm, sc = np.nonzero(d.T == 1)                  # transposed: sorted by marker, then frame
    em, ec = np.nonzero(d.T == -1)
    if max_gap is not None:
        keep = (ec - sc) <= max_gap
        return sm[keep], sc[keep], ec[keep]
    return sm, sc, ec


def output_like(pos: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """A copy of ``pos`` with NaN at every missing sample (visible samples untouched)."""
    out = pos.copy()
    out[~visible] = np.nan
    return out


def distance_stats(pos: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, M) pairwise distance std and mean over the frames where both markers are visible, and the number of
    those frames (std inf and mean NaN where never co-visible; the diagonal's std is inf). The arrays are read-only:
    the last few takes' results are kept and shared (keyed by the visible samples' content)."""
    t, m, _ = pos.shape
    p = np.where(visible[..., None], pos, 0.0)
    key = (p.shape, hashlib.sha1(np.ascontiguousarray(p).view(np.uint8)).hexdigest(),
           hashlib.sha1(np.ascontiguousarray(visible, dtype=bool).view(np.uint8)).hexdigest())
    with _stats_lock:
        hit = _stats_cache.get(key)
        if hit is not None:
            _stats_cache.move_to_end(key)
            return hit
    out = _distance_stats(p, visible)
    for a in out:
        a.setflags(write=False)
    with _stats_lock:
        _stats_cache[key] = out
        while len(_stats_cache) > _STATS_KEEP:
            _stats_cache.popitem(last=False)
    return out


@nb.njit(cache=True, nogil=True)
def _pair_sums(p, visible):
    """Over the frames where both are visible: sums of the distance between markers i < j, of its square, and the
    number of those frames (upper triangles of (M, M))."""
    t, m = visible.shape
    s1, s2 = np.zeros((m, m)), np.zeros((m, m))
    count = np.zeros((m, m), dtype=np.int64)
    idx = np.empty(m, dtype=np.int64)
    for f in range(t):
        k = 0
        for i in range(m):
            if visible[f, i]:
                idx[k] = i
                k += 1
        for a in range(k):
            i = idx[a]
            for b in range(a + 1, k):
                j = idx[b]
                d = np.sqrt((p[f, i, 0] - p[f, j, 0]) ** 2 + (p[f, i, 1] - p[f, j, 1]) ** 2
                            + (p[f, i, 2] - p[f, j, 2]) ** 2)
                s1[i, j] += d
                s2[i, j] += d * d
                count[i, j] += 1
    for i in range(m):
        count[i, i] = visible[:, i].sum()
    return s1, s2, count


def _distance_stats(p: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s1, s2, count = _pair_sums(np.ascontiguousarray(p), np.ascontiguousarray(visible))
    s1, s2 = s1 + s1.T, s2 + s2.T
    count = count + np.triu(count, 1).T
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / count
        std = np.sqrt(np.maximum(s2 / count - mean ** 2, 0.0))
    std[count == 0] = np.inf
    mean[count == 0] = np.nan
    np.fill_diagonal(std, np.inf)
    return std, mean, count


def rank_rigid_donors(pos: np.ndarray, visible: np.ndarray, max_std: float = 0.03, max_rel_std: float = 0.15,
                      min_covisible: int = 20, max_candidates: int = 8,
                      stats: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> list[np.ndarray]:
    """Per marker, up to ``max_candidates`` rigid donor candidates, best first.

    A candidate's distance to the target must stay nearly constant over the frames where both are visible (at
    least ``min_covisible`` of them): std at most ``max_std`` metres and at most ``max_rel_std`` of the mean
    distance (a target visible in fewer than ``min_covisible`` frames: co-visible in all of them, at least 3).
    Candidates are ranked by that std. ``stats``: :func:`distance_stats` output, if already computed.
    """
    pos, visible = check_take(pos, visible)
    std, mean, count = stats if stats is not None else distance_stats(pos, visible)
    ranked = []
    for j in range(pos.shape[1]):
        need = min(min_covisible, max(3, int(count[j, j])))           # a marker seen in fewer frames: all of them
        with np.errstate(invalid="ignore"):
            ok = (count[j] >= need) & (std[j] <= max_std) & (std[j] <= max_rel_std * mean[j])
        c = np.flatnonzero(ok)
        ranked.append(c[np.argsort(std[j, c], kind="stable")][:max_candidates])
    return ranked
