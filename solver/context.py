"""Temporal context: the observed markers of a few neighbouring frames, given to the position solver with each frame
(issue 12, item 8; docs/solver.md, "Temporal context").

A model trained with ``SolverConfig.context`` (offsets in seconds, e.g. ``(-0.2, -0.05, 0.05, 0.2)``) reads, beside
frame t's observed markers, the observed markers of frames ``t + round(o * fps)`` for each offset ``o``. A context
sample is *missing* where the marker is not visible in that frame or the frame lies outside the sequence; a
missing sample carries no value into the network (it is zero with a zero flag). Offsets are in seconds so that one
model serves takes of any frame rate.

This module turns offsets into frame steps (:func:`frame_offsets`) and gathers the context of frames from a
sequence (:func:`gather`); the model embeds it (:class:`solver.model.OpenMoCapSolver`), the training stream
(:class:`solver.data.FrameStream`) and inference (:func:`solver.infer.solve`) gather it.
"""
from __future__ import annotations

import math

import numpy as np

#: the keys of a batch that carry the context: observed (B, K, M, 3) with NaN where missing, visible (B, K, M)
CONTEXT_OBSERVED = "context_observed"
CONTEXT_VISIBLE = "context_visible"


def parse_seconds(text: str) -> tuple[float, ...]:
    """``"0.05,0.2"`` -> ``(-0.2, -0.05, 0.05, 0.2)``: positive seconds, each used before and after the frame.
    Raises ValueError on anything else."""
    try:
        vals = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{text!r} is not a comma-separated list of seconds") from None
    if not vals:
        raise ValueError("no offsets given")
    if any(not v > 0 for v in vals):
        raise ValueError(f"offsets must be positive seconds, got {text!r}")
    return check_offsets([-v for v in vals] + vals)


def check_offsets(context) -> tuple[float, ...]:
    """``context`` (seconds) as a sorted tuple of distinct non-zero floats; ValueError otherwise."""
    vals = tuple(sorted(float(v) for v in context))
    if any(not (math.isfinite(v) and v != 0) for v in vals):
        raise ValueError(f"context offsets must be non-zero seconds, got {list(context)}")
    if len(set(vals)) != len(vals):
        raise ValueError(f"repeated context offset in {list(context)}")
    return vals


def frame_offsets(context, fps: float) -> tuple[int, ...]:
    """Frame steps of the offsets ``context`` (seconds) at ``fps``: ``round(o * fps)``. ValueError when two offsets
    fall on the same frame or one on the frame itself (a frame rate too low for these offsets)."""
    if not (fps and math.isfinite(fps) and fps > 0):
        raise ValueError(f"temporal context needs the frame rate, got {fps!r}")
    steps = tuple(int(round(o * fps)) for o in check_offsets(context))
    if 0 in steps or len(set(steps)) != len(steps):
        raise ValueError(f"at {fps:g} frames/s the context offsets {list(context)} s fall on the frames {list(steps)}: "
                         f"they must be distinct and not the frame itself")
    return steps


def neighbours(rows: np.ndarray, steps, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (R, K) of the frames ``steps`` away from each of ``rows`` and whether each lies inside the sequence
    ``[lo, hi)``; an index outside is replaced by the row itself (a valid index whose data is to be ignored)."""
    rows = np.asarray(rows, dtype=np.int64)
    idx = rows[:, None] + np.asarray(steps, dtype=np.int64)[None]
    inside = (idx >= lo) & (idx < hi)
    return np.where(inside, idx, rows[:, None]), inside


def gather(observed: np.ndarray, visible: np.ndarray, rows: np.ndarray, steps, lo: int = 0,
           hi: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The context of frames ``rows`` of one sequence held in ``observed`` (T, M, 3) / ``visible`` (T, M).

    Frames outside ``[lo, hi)`` (default: the whole array) are missing. Returns observed (R, K, M, 3) float32 with
    NaN where missing and visible (R, K, M) bool."""
    safe, inside = neighbours(rows, steps, lo, len(observed) if hi is None else hi)
    vis = np.asarray(visible, dtype=bool)[safe] & inside[..., None]
    obs = np.asarray(observed, dtype=np.float32)[safe]
    vis &= np.isfinite(obs).all(-1)
    return np.where(vis[..., None], obs, np.float32(np.nan)).astype(np.float32), vis
