"""Optional realism on top of ray-traced visibility: 2D marker merging and DLT triangulation noise.

* :func:`merge_2d`: two markers whose images lie closer than ``merge_px`` pixels in one camera form one blob
  there, so that camera sees neither of them (a real system cannot resolve them).
* :func:`triangulate_with_noise`: project each marker into the cameras that see it, add Gaussian pixel noise,
  triangulate by linear DLT (SVD). The error grows when few cameras or a narrow baseline see a marker, as in a
  real capture. Markers seen by fewer than ``rig.min_cameras`` cameras come back NaN.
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


def triangulate_with_noise(rig: Rig, markers: np.ndarray, flags: np.ndarray, rng: np.random.Generator,
                           sigma_px: float = 0.3) -> np.ndarray:
    """Noisy triangulated markers (T, M, 3); NaN where fewer than ``rig.min_cameras`` cameras see a marker."""
    markers = np.asarray(markers, np.float64)
    flags = np.asarray(flags).astype(bool)
    T, M, C = flags.shape
    uv = project_all(rig, markers)
    uv = uv + rng.normal(0.0, sigma_px, uv.shape)
    P = np.stack([c.K @ np.hstack([c.R, c.t[:, None]]) for c in rig.cameras])  # (C, 3, 4)
    # DLT rows per camera: u * P3 - P1, v * P3 - P2; unseen cameras get zero rows
    rows_u = uv[..., 0:1] * P[:, 2] - P[:, 0]  # (T, M, C, 4)
    rows_v = uv[..., 1:2] * P[:, 2] - P[:, 1]
    A = np.concatenate([rows_u, rows_v], axis=2)  # (T, M, 2C, 4)
    w = np.concatenate([flags, flags], axis=2)[..., None]
    A = np.where(w, A, 0.0)
    A = np.nan_to_num(A)
    # scale rows to unit norm for conditioning
    n = np.linalg.norm(A, axis=-1, keepdims=True)
    A = A / np.where(n > 0, n, 1.0)
    _, _, vt = np.linalg.svd(A)
    X = vt[..., -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = X[..., :3] / X[..., 3:4]
    out[flags.sum(-1) < rig.min_cameras] = np.nan
    return out
