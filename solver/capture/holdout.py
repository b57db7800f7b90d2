"""The hold-out protocol: hide measured marker samples, fill or solve, and score the result on exactly those samples.

A real capture has no ground truth inside its gaps, but its visible samples are measured. :func:`hide_runs` picks
runs of visible samples to hide (runs of ``min_len``-``max_len`` frames on random columns until a fraction of the
columns' visible samples is hidden), :func:`apply_holdout` removes them from the arrays, and :func:`score_holdout`
compares a method's output with the true positions on the hidden samples (mean / median / 95th percentile error, in
mm, on the samples the method filled, and the fraction it filled). :func:`visible_residual` measures how far a
method moved the samples it was given. Every random choice comes from the ``np.random.Generator`` passed in.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["hide_runs", "apply_holdout", "make_holdout", "HoldoutScore", "score_holdout", "visible_residual",
           "usable_columns"]


def hide_runs(visible: np.ndarray, columns: np.ndarray, fraction: float, rng: np.random.Generator,
              min_len: int = 10, max_len: int = 60) -> np.ndarray:
    """(T, N) mask of visible samples to hide.

    Repeatedly: a random column from ``columns``, a run length uniform in ``min_len``..``max_len`` frames and a
    random start; the run's visible samples on that column are hidden. Stops once ``fraction`` of the visible
    samples of ``columns`` is hidden. Runs may overlap each other and the capture's own gaps (so a hidden run can be
    shorter, or merge with a real gap into a longer one). Same draws, in the same order, as the original
    ``benchmarks/holdout.py``, so a seed gives the same mask.
    """
    visible = np.asarray(visible, dtype=bool)
    columns = np.asarray(columns, dtype=np.int64)
    t = visible.shape[0]
    hidden = np.zeros_like(visible)
    target = fraction * visible[:, columns].sum()
    while hidden[:, columns].sum() < target:
        c = int(rng.choice(columns))
        n = int(rng.integers(min_len, max_len + 1))
        s = int(rng.integers(0, max(1, t - n)))
        hidden[s:s + n, c] |= visible[s:s + n, c]
    return hidden


def apply_holdout(pos: np.ndarray, visible: np.ndarray, hidden: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Copies of ``pos`` and ``visible`` with the ``hidden`` samples removed (NaN / False)."""
    pos = np.array(pos, dtype=np.float64, copy=True)
    hidden = np.asarray(hidden, dtype=bool)
    pos[hidden] = np.nan
    return pos, np.asarray(visible, dtype=bool) & ~hidden


def make_holdout(pos: np.ndarray, visible: np.ndarray, fraction: float, rng: np.random.Generator,
                 min_len: int = 10, max_len: int = 60, columns: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`hide_runs` on ``columns`` (default: every marker) then :func:`apply_holdout`.

    Returns ``(pos_with_holes, visible_with_holes, hidden)``.
    """
    visible = np.asarray(visible, dtype=bool)
    cols = np.arange(visible.shape[1]) if columns is None else np.asarray(columns, dtype=np.int64)
    hidden = hide_runs(visible, cols, fraction, rng, min_len, max_len)
    pos_h, vis_h = apply_holdout(pos, visible, hidden)
    return pos_h, vis_h, hidden


@dataclass(frozen=True)
class HoldoutScore:
    """Errors (mm) on the hidden samples a method filled; coverage = filled / hidden.

    The error statistics are NaN when the method filled none of the hidden samples.
    """

    n_hidden: int
    n_filled: int
    mean_mm: float
    median_mm: float
    p95_mm: float
    max_mm: float

    @property
    def coverage(self) -> float:
        return self.n_filled / self.n_hidden if self.n_hidden else float("nan")


def score_holdout(filled: np.ndarray, truth: np.ndarray, hidden: np.ndarray) -> HoldoutScore:
    """Compare ``filled`` (T, M, 3; NaN = not filled) with ``truth`` on the ``hidden`` (T, M) samples."""
    hidden = np.asarray(hidden, dtype=bool)
    f = np.asarray(filled, dtype=np.float64)[hidden]
    g = np.asarray(truth, dtype=np.float64)[hidden]
    ok = np.isfinite(f).all(axis=-1)
    e = np.linalg.norm(f[ok] - g[ok], axis=-1) * 1000.0
    if e.size == 0:
        nan = float("nan")
        return HoldoutScore(int(hidden.sum()), 0, nan, nan, nan, nan)
    return HoldoutScore(int(hidden.sum()), int(ok.sum()), float(e.mean()), float(np.median(e)),
                        float(np.percentile(e, 95)), float(e.max()))


def visible_residual(output: np.ndarray, truth: np.ndarray, visible: np.ndarray) -> float:
    """Mean distance (mm) between a method's output and the measured positions on the ``visible`` samples it was
    given (0 for a fill, which keeps measured samples; nonzero for a solver that re-fits them). NaN if none."""
    visible = np.asarray(visible, dtype=bool)
    o = np.asarray(output, dtype=np.float64)[visible]
    g = np.asarray(truth, dtype=np.float64)[visible]
    ok = np.isfinite(o).all(axis=-1)
    if not ok.any():
        return float("nan")
    return float(np.linalg.norm(o[ok] - g[ok], axis=-1).mean() * 1000.0)


def usable_columns(visible: np.ndarray, min_fraction: float = 0.1) -> np.ndarray:
    """Indices of the markers visible in at least ``min_fraction`` of the frames (the rest are never or almost
    never measured: virtual points a file declares but leaves empty, unused labels)."""
    visible = np.asarray(visible, dtype=bool)
    return np.flatnonzero(visible.mean(axis=0) >= min_fraction) if visible.size else np.zeros(0, dtype=np.int64)
