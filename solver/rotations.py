"""Rotation helpers for the solver (torch, batched over any leading dimensions).

* 6D representation (Zhou et al., CVPR 2019, "On the Continuity of Rotation Representations in Neural Networks"):
  the first two *columns* of the rotation matrix; back to a matrix by Gram-Schmidt.
* Geodesic angle between rotations.
* Rigid Procrustes (Kabsch / SVD, optional per-point weights): the rotation and translation that best map one
  point set onto another.
"""
from __future__ import annotations

import numpy as np
import torch


def sixd_to_matrix(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3). ``x[..., :3]`` and ``x[..., 3:]`` are the (unnormalised) first two columns."""
    a1, a2 = x[..., :3], x[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(eps)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


def matrix_to_sixd(r: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns, concatenated."""
    return torch.cat((r[..., :, 0], r[..., :, 1]), dim=-1)


def geodesic_angle(r1, r2):
    """Angle (radians) of r1^T r2, shape (...). Accepts torch tensors or numpy arrays (returns the same kind)."""
    if isinstance(r1, np.ndarray) or isinstance(r2, np.ndarray):
        r1 = np.asarray(r1, dtype=np.float64)
        r2 = np.asarray(r2, dtype=np.float64)
        tr = np.einsum("...ij,...ij->...", r1, r2)
        return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
    tr = (r1 * r2).sum(dim=(-1, -2))
    return torch.acos(((tr - 1.0) / 2.0).clamp(-1.0, 1.0))


def procrustes(src: torch.Tensor, dst: torch.Tensor, weights: torch.Tensor | None = None,
               min_points: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """Rigid transform (no scale) with ``dst ≈ R @ src + t``.

    src, dst: (..., N, 3); weights: (..., N) non-negative or None (all ones). Returns R (..., 3, 3) (a proper rotation,
    det +1) and t (..., 3). Where fewer than ``min_points`` points have positive weight the rotation is the identity
    and t maps the weighted centroid (or 0 with no points at all).
    """
    if weights is None:
        weights = torch.ones(src.shape[:-1], dtype=src.dtype, device=src.device)
    w = weights.to(src.dtype)
    src = torch.nan_to_num(src) * (w[..., None] > 0)
    dst = torch.nan_to_num(dst) * (w[..., None] > 0)
    wsum = w.sum(-1, keepdim=True)  # (..., 1)
    safe = wsum.clamp_min(1e-12)
    cs = (w[..., None] * src).sum(-2) / safe
    cd = (w[..., None] * dst).sum(-2) / safe
    xs = src - cs[..., None, :]
    xd = dst - cd[..., None, :]
    h = torch.einsum("...n,...ni,...nj->...ij", w, xs, xd)  # covariance src -> dst
    u, _, vh = torch.linalg.svd(h)
    v = vh.transpose(-1, -2)
    d = torch.sign(torch.det(v @ u.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    diag = torch.ones(h.shape[:-1], dtype=h.dtype, device=h.device)
    diag = torch.cat((diag[..., :2], d[..., None]), dim=-1)
    r = v @ torch.diag_embed(diag) @ u.transpose(-1, -2)
    enough = (w > 0).sum(-1) >= min_points
    eye = torch.eye(3, dtype=r.dtype, device=r.device).expand_as(r)
    r = torch.where(enough[..., None, None], r, eye)
    t = cd - (r @ cs[..., None])[..., 0]
    return r, t


def rotation_about_z(angles: np.ndarray) -> np.ndarray:
    """(...,) radians -> (..., 3, 3) rotations about the world up axis Z (numpy, float64)."""
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros(np.shape(angles) + (3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    return out
