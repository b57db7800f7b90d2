"""Temporal smoothing of solved takes: Gaussian filters over frames for rotations (sign-continuous quaternions)
and positions, each segment of a take that jumps (:mod:`solver.capture.segments`) on its own."""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from solver.capture.segments import segment_bounds

#: default temporal smoothing: Gaussian sigma in seconds
SMOOTH_SIGMA_S = 1.0 / 60.0


def smooth_rotations(rotations: np.ndarray, sigma_frames: float, cuts: np.ndarray | None = None) -> np.ndarray:
    """Gaussian smoothing over time (axis 0) of (T, J, 3, 3) rotations: quaternions made sign-continuous
    (hemisphere alignment frame to frame), filtered, renormalised; each segment between ``cuts`` (frames where a
    new segment begins) alone."""
    r = np.asarray(rotations, dtype=np.float64)
    if cuts is not None and len(cuts):
        return np.concatenate([smooth_rotations(r[s:e], sigma_frames) for s, e in segment_bounds(len(r), cuts)])
    if sigma_frames <= 0 or len(r) < 2:
        return r.copy()
    t, j = r.shape[:2]
    q = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat().reshape(t, j, 4)
    flip = np.sign(np.einsum("tjk,tjk->tj", q[1:], q[:-1]))
    flip[flip == 0] = 1.0
    sign = np.concatenate([np.ones((1, j)), np.cumprod(flip, axis=0)])
    q = q * sign[..., None]
    q = gaussian_filter1d(q, sigma_frames, axis=0, mode="nearest")
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(t, j, 3, 3)


def smooth_positions(positions: np.ndarray, sigma_frames: float, cuts: np.ndarray | None = None) -> np.ndarray:
    """Gaussian smoothing over time (axis 0) of finite (T, ...) positions, each segment between ``cuts`` alone."""
    p = np.asarray(positions, dtype=np.float64)
    if cuts is not None and len(cuts):
        return np.concatenate([smooth_positions(p[s:e], sigma_frames) for s, e in segment_bounds(len(p), cuts)])
    if sigma_frames <= 0 or len(p) < 2:
        return p.copy()
    return gaussian_filter1d(p, sigma_frames, axis=0, mode="nearest")
