"""Optional realism on top of ray-traced visibility: 2D marker merging.

* :func:`project_all`: every marker in every camera's image (pinhole);
* :func:`merge_2d`: two markers whose images lie closer than ``merge_px`` pixels in one camera form one blob
  there, so that camera sees neither of them (a real system cannot resolve them).
"""
from __future__ import annotations

import numpy as np

from occlu.cameras.rig import Rig


def project_all(rig: Rig, markers: np.ndarray) -> np.ndarray:
    """(T, M, 3) -> pixels (T, M, C, 2), pinhole (no distortion)."""
    return np.stack([c.project(markers, distort=False)[0] for c in rig.cameras], axis=2)


def merge_2d(rig: Rig, markers: np.ndarray, flags: np.ndarray, merge_px: float) -> np.ndarray:
    """Flags (T, M, C) with markers dropped from a camera when another marker it sees is within ``merge_px``."""
    flags = np.asarray(flags).astype(bool)
    uv = project_all(rig, np.asarray(markers, np.float64))  # (T, M, C, 2)
    out = flags.copy()
    for c in range(rig.num_cameras):
        p = uv[:, :, c]  # (T, M, 2)
        d2 = ((p[:, :, None] - p[:, None, :]) ** 2).sum(-1)  # (T, M, M)
        both = flags[:, :, None, c] & flags[:, None, :, c]
        close = both & (d2 < merge_px ** 2)
        m = close.shape[1]
        close[:, np.arange(m), np.arange(m)] = False
        out[:, :, c] &= ~close.any(axis=2)
    return out.astype(np.asarray(flags).dtype) if np.asarray(flags).dtype != bool else out
