"""Write marker trajectories as C3D (ezc3d). The reader lives in :mod:`occlu.formats.c3d`.

Input is the library's convention (metres, Z-up, NaN = missing); the file gets millimetres (``POINT:UNITS = "mm"``),
missing samples as NaN coordinates with residual -1 (what C3D readers treat as "no data"), labels = marker names,
``POINT:RATE`` = the frame rate, and the up axis recorded as ``POINT:X_SCREEN = "+X"``, ``POINT:Y_SCREEN = "+Z"``.
The file is written to a temporary name beside the target and renamed when complete.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from occlu.core.errors import InputError
from occlu.formats.text import atomic_path


def write_c3d(path: str | os.PathLike, points: np.ndarray, labels: Sequence[str], rate: float, *,
              visible: np.ndarray | None = None, units: str = "mm") -> Path:
    """Write ``points`` (T, M, 3) metres (NaN or ``~visible`` = missing) to ``path``. Returns the path."""
    import ezc3d

    path = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise ValueError(f"points must be (T, M, 3), got {pts.shape}")
    t, m, _ = pts.shape
    labels = [str(s) for s in labels]
    if len(labels) != m:
        raise ValueError(f"{len(labels)} labels for {m} markers")
    if len(set(labels)) != m:
        raise InputError(path, "POINT:LABELS", "marker labels must be unique")
    if not (np.isfinite(rate) and rate > 0):
        raise InputError(path, "POINT:RATE", f"frame rate must be positive, got {rate}")
    scale = {"mm": 1000.0, "m": 1.0, "cm": 100.0}.get(units)
    if scale is None:
        raise InputError(path, "POINT:UNITS", f"unsupported units {units!r} (mm, cm or m)")
    missing = np.isnan(pts).any(axis=2)
    if visible is not None:
        missing |= ~np.asarray(visible, dtype=bool)
    data = np.ones((4, m, t))
    data[:3] = np.transpose(pts * scale, (2, 1, 0))
    data[:3, missing.T] = np.nan
    residuals = np.where(missing.T, -1.0, 0.0)[None]

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c["parameters"]["POINT"]["LABELS"]["value"] = labels
    c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = [""] * m
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c.add_parameter("POINT", "X_SCREEN", "+X")
    c.add_parameter("POINT", "Y_SCREEN", "+Z")
    c["data"]["points"] = data
    c["data"]["meta_points"] = {"residuals": residuals}

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".tmp.c3d") as tmp:
        c.write(tmp)
    return path
