"""Where a take jumps: frames at which the whole marker cloud moves further than a body can between two frames.

A take can hold discontinuities that are not motion: a reference pose (T-pose) in the first frame of takes converted
from BVH (the CMU takes retargeted to the iClone skeleton start with one, 2 m from where the motion begins), clips
joined into one file, a frame the capture software misread. Whatever smooths, interpolates or slerps over time
(the kinematic fit's smoothness term and gap fill of local rotations, the smoothing of the network's rotations, the
frames between the network's, ``--smooth``) must not do so across one: it drags the frames next to the jump toward
the pose on the other side (a 2 m jump at 60 Hz left frames 1-4 of a solve off by 186, 121, 71 and 30 cm, their
markers treated as outliers by the fit's robust loss).

:func:`find_cuts` finds them: a frame starts a new segment when the median, over the markers measured in it and in
the previous frame that had markers, of their speed between the two exceeds :data:`MAX_SPEED` and of their
displacement :data:`MIN_JUMP`. The median ignores a swapped or ghost marker; it needs most of the body to jump.
Measured on every real capture in ../shared/data (21 files, 50-240 Hz): the largest per-frame median speed of a
take is 0.02-3.4 m/s (the 85_02 run), so 15 m/s (faster than a sprinter's whole body) leaves them all uncut; the one
file the readers misread (btkdata/type1.C3D, median speed 128 m/s) is cut at every frame.
"""
from __future__ import annotations

import numpy as np

#: m/s: the median marker speed between two frames above which the take has jumped
MAX_SPEED = 15.0
#: m: ... and the median displacement (high frame rates: noise is not a jump)
MIN_JUMP = 0.05
#: markers measured in both frames for the test to decide (fewer: no cut)
MIN_MARKERS = 3


def find_cuts(positions: np.ndarray, visible: np.ndarray | None, fps: float, max_speed: float = MAX_SPEED,
              min_jump: float = MIN_JUMP, min_markers: int = MIN_MARKERS) -> np.ndarray:
    """Sorted frame indices (int64) at which a new segment begins (never 0); see the module docstring.
    ``positions`` (T, M, 3) in metres, NaN where missing; ``visible`` (T, M) or None (finite = visible)."""
    pos = np.asarray(positions, dtype=np.float64)
    vis = np.isfinite(pos).all(-1) if visible is None else (np.asarray(visible, dtype=bool) & np.isfinite(pos).all(-1))
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    frames = np.flatnonzero(vis.sum(1) >= min_markers)
    if frames.size < 2:
        return np.zeros(0, dtype=np.int64)
    a, b = frames[:-1], frames[1:]
    both = vis[a] & vis[b]
    d = np.where(both, np.linalg.norm(np.nan_to_num(pos[b] - pos[a]), axis=-1), np.nan)      # (P, M)
    enough = both.sum(1) >= min_markers
    med = np.full(len(a), 0.0)
    if enough.any():
        med[enough] = np.nanmedian(d[enough], axis=1)
    speed = med * float(fps) / (b - a)
    return b[enough & (speed > max_speed) & (med > min_jump)].astype(np.int64)


def segment_ids(t: int, cuts: np.ndarray | None) -> np.ndarray:
    """(T,) int64: the segment each frame belongs to (0 before the first cut)."""
    ids = np.zeros(int(t), dtype=np.int64)
    if cuts is not None and len(cuts):
        ids[np.asarray(cuts, dtype=np.int64)] = 1
        ids = np.cumsum(ids)
    return ids


def segment_bounds(t: int, cuts: np.ndarray | None) -> list[tuple[int, int]]:
    """[(start, stop), ...] of the segments of a take of ``t`` frames split at ``cuts``."""
    edges = [0] + [int(c) for c in (cuts if cuts is not None else []) if 0 < int(c) < t] + [int(t)]
    return [(s, e) for s, e in zip(edges[:-1], edges[1:]) if e > s]


def per_segment(fn, cuts: np.ndarray | None, *arrays: np.ndarray) -> np.ndarray:
    """``fn(*arrays)`` on each segment between ``cuts`` alone (every array sliced along its first axis, the take's
    frames), the results joined along that axis; the plain call without cuts."""
    if cuts is None or not len(cuts):
        return fn(*arrays)
    t = len(arrays[0])
    return np.concatenate([fn(*(a[s:e] for a in arrays)) for s, e in segment_bounds(t, cuts)])


def describe(cuts: np.ndarray, t: int, most: int = 5) -> str:
    """One line for the take summary: where the take jumps and what the solve did about it."""
    at = ", ".join(str(int(c)) for c in cuts[:most]) + (f" and {len(cuts) - most} more" if len(cuts) > most else "")
    return (f"the take jumps at frame{'s' if len(cuts) > 1 else ''} {at} (most markers move over {MAX_SPEED:g} m/s "
            f"between two frames: a reference pose, joined clips or misread frames): solved as "
            f"{len(segment_bounds(t, cuts))} segments, nothing smoothed or interpolated across a jump")
