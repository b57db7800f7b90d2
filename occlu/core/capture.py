"""The capture type every marker reader returns, and the helpers readers share to build one.

:class:`Capture`: labelled marker trajectories of one take in metres, world Z-up, NaN where a marker is missing,
plus a ``visible`` mask. Readers (``occlu.formats``) fill it; the solver and the statistics read it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from occlu.core.units import to_z_up


@dataclass
class Capture:
    """Labelled marker trajectories of one take.

    positions: (T, M, 3) float64 metres, world Z-up, NaN where missing. visible: (T, M) bool (False where missing).
    marker_names: normalised names (see :mod:`occlu.core.marker_names`); labels: the file's original labels.
    units / up_axis: what the file used (the arrays are always converted to metres, Z-up).
    """

    marker_names: list[str]
    positions: np.ndarray
    visible: np.ndarray
    fps: float
    source: str
    labels: list[str] = field(default_factory=list)
    units: str = "m"
    up_axis: str = "Z"
    name: str = ""

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.visible = np.asarray(self.visible, dtype=bool)
        if self.positions.ndim != 3 or self.positions.shape[2] != 3:
            raise ValueError(f"positions must be (T, M, 3), got {self.positions.shape}")
        if self.visible.shape != self.positions.shape[:2]:
            raise ValueError(f"visible must be {self.positions.shape[:2]}, got {self.visible.shape}")
        if len(self.marker_names) != self.positions.shape[1]:
            raise ValueError("one marker name per marker column")
        if not self.labels:
            self.labels = list(self.marker_names)
        if not self.name:
            self.name = Path(self.source).stem if self.source else ""

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_markers(self) -> int:
        return int(self.positions.shape[1])

    @property
    def duration(self) -> float:
        return self.n_frames / float(self.fps)

    @property
    def missing(self) -> np.ndarray:
        return ~self.visible


def missing_mask(xyz: np.ndarray, zero_is_missing: bool = True) -> np.ndarray:
    """(T, M) True where a sample is missing: any NaN coordinate or (optionally) exactly (0, 0, 0)."""
    miss = np.isnan(xyz).any(axis=-1)
    if zero_is_missing:
        miss |= np.all(xyz == 0.0, axis=-1)
    return miss


def detect_up_axis(xyz: np.ndarray, default: str = "Z", ratio: float = 1.5) -> str:
    """Guess the gravity axis ('Y' or 'Z') of marker data in any unit from the spread of marker heights.

    For an upright subject the per-frame extent of the markers (max - min over markers) is largest along the
    vertical. Returns 'Y' or 'Z' only when that axis' median extent is >= ``ratio`` times the other two; otherwise
    ``default``.
    """
    if xyz.size == 0 or xyz.shape[1] < 3:
        return default
    with np.errstate(all="ignore"):
        finite = np.isfinite(xyz).all(axis=-1)
        lo = np.where(finite[..., None], xyz, np.inf).min(axis=1)
        hi = np.where(finite[..., None], xyz, -np.inf).max(axis=1)
        ext = hi - lo                                    # (T, 3)
        ok = np.isfinite(ext).all(axis=1) & (finite.sum(axis=1) >= 3)
    if not ok.any():
        return default
    spread = np.median(ext[ok], axis=0)
    axis = int(np.argmax(spread))
    others = np.delete(spread, axis)
    if axis in (1, 2) and spread[axis] >= ratio * others.max():
        return "YZ"[axis - 1]
    return default


def finish(xyz_file_units: np.ndarray, missing: np.ndarray, scale: float, up_axis: str) -> tuple[np.ndarray, np.ndarray]:
    """Scale to metres, rotate to Z-up, NaN where missing. Returns (positions, visible)."""
    pos = to_z_up(np.asarray(xyz_file_units, dtype=np.float64) * scale, up_axis)
    pos[missing] = np.nan
    return pos, ~missing
