"""Linear blend skinning (numba, float32, parallel over frames and vertex blocks).

A body's vertex ``v`` with bone influences ``(j_k, w_k)`` is posed at frame ``t`` as::

    v(t) = sum_k w_k * S_{j_k}(t) @ [v_rest, 1],     S_j(t) = G_j(t) @ inv(G_j(rest))

where ``G_j(t)`` are the bones' world transforms (``Motion.global_transforms()``) and ``G_j(rest)`` the
skeleton's rest transforms (``Skeleton.rest_global()``). The skinning matrices are composed in float64 and
handed to the kernel as float32 ``(T, J, 3, 4)``; vertices come back as float32 ``(T, V, 3)``.

Functions:

* :func:`lbs` – the array kernel (no Body, no Skeleton).
* :func:`skinning_matrices` – ``S_j(t)`` from world transforms and rest transforms.
* :func:`skin` – a Body and world transforms ``(T, J, 4, 4)`` → vertices.

Posing a Body by a Motion (with SMPL pose blend shapes when the body has them) is :mod:`occlu.body.posing`;
normals are :mod:`occlu.body.normals`.
"""
from __future__ import annotations

import numba
import numpy as np

from occlu.body.model import Body

_BLOCK = 2048  # vertices per parallel work item


@numba.njit(parallel=True, fastmath=True, cache=True)
def _lbs_kernel(rest, idx, wts, mats, out):  # pragma: no cover - compiled
    t_count = mats.shape[0]
    v_count = rest.shape[0]
    k_count = idx.shape[1]
    n_blocks = (v_count + _BLOCK - 1) // _BLOCK
    for item in numba.prange(t_count * n_blocks):
        t = item // n_blocks
        v0 = (item % n_blocks) * _BLOCK
        v1 = min(v0 + _BLOCK, v_count)
        m = mats[t]
        for v in range(v0, v1):
            a00 = a01 = a02 = a03 = numba.float32(0.0)
            a10 = a11 = a12 = a13 = numba.float32(0.0)
            a20 = a21 = a22 = a23 = numba.float32(0.0)
            for k in range(k_count):
                w = wts[v, k]
                if w != 0.0:
                    j = idx[v, k]
                    a00 += w * m[j, 0, 0]
                    a01 += w * m[j, 0, 1]
                    a02 += w * m[j, 0, 2]
                    a03 += w * m[j, 0, 3]
                    a10 += w * m[j, 1, 0]
                    a11 += w * m[j, 1, 1]
                    a12 += w * m[j, 1, 2]
                    a13 += w * m[j, 1, 3]
                    a20 += w * m[j, 2, 0]
                    a21 += w * m[j, 2, 1]
                    a22 += w * m[j, 2, 2]
                    a23 += w * m[j, 2, 3]
            x = rest[v, 0]
            y = rest[v, 1]
            z = rest[v, 2]
            out[t, v, 0] = a00 * x + a01 * y + a02 * z + a03
            out[t, v, 1] = a10 * x + a11 * y + a12 * z + a13
            out[t, v, 2] = a20 * x + a21 * y + a22 * z + a23


def lbs(rest_vertices: np.ndarray, skin_indices: np.ndarray, skin_weights: np.ndarray,
        matrices: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Linear blend skinning of ``rest_vertices`` (V,3) by skinning matrices (T,J,3,4) or (T,J,4,4).

    ``skin_indices`` (V,K) bone indices, ``skin_weights`` (V,K) weights (rows summing to 1; zero weights are
    skipped). Returns (T,V,3) float32 (written into ``out`` when given).
    """
    rest = np.ascontiguousarray(rest_vertices, dtype=np.float32)
    idx = np.ascontiguousarray(skin_indices, dtype=np.int32)
    wts = np.ascontiguousarray(skin_weights, dtype=np.float32)
    mats = np.asarray(matrices)
    if mats.ndim != 4 or mats.shape[-2] not in (3, 4) or mats.shape[-1] != 4:
        raise ValueError(f"matrices must be (T, J, 3|4, 4), got {mats.shape}")
    mats = np.ascontiguousarray(mats[..., :3, :], dtype=np.float32)
    if rest.ndim != 2 or rest.shape[1] != 3 or idx.shape != wts.shape or idx.shape[0] != rest.shape[0]:
        raise ValueError("rest_vertices (V,3), skin_indices and skin_weights (V,K) disagree")
    if idx.size and (idx.min() < 0 or idx.max() >= mats.shape[1]):
        raise ValueError("skin_indices refer to a bone outside the skinning matrices")
    t = mats.shape[0]
    if out is None:
        out = np.empty((t, rest.shape[0], 3), dtype=np.float32)
    elif out.shape != (t, rest.shape[0], 3) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError("out must be a C-contiguous float32 (T, V, 3) array")
    _lbs_kernel(rest, idx, wts, mats, out)
    return out


def skinning_matrices(global_transforms: np.ndarray, rest_global: np.ndarray) -> np.ndarray:
    """``S_j(t) = G_j(t) @ inv(G_j(rest))`` in float64, (T,J,4,4); rest transforms are rigid."""
    g = np.asarray(global_transforms, dtype=np.float64)
    r = np.asarray(rest_global, dtype=np.float64)
    inv = np.zeros_like(r)
    rt = np.swapaxes(r[..., :3, :3], -1, -2)
    inv[..., :3, :3] = rt
    inv[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, r[..., :3, 3])
    inv[..., 3, 3] = 1.0
    return g @ inv


def skin(body: Body, global_transforms: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Pose ``body`` by world bone transforms (T,J,4,4) (or (J,4,4) for one frame) → (T,V,3) float32."""
    g = np.asarray(global_transforms, dtype=np.float64)
    if g.ndim == 3:
        g = g[None]
    j = body.skeleton.num_joints
    if g.shape[1:] != (j, 4, 4):
        raise ValueError(f"global_transforms must be (T, {j}, 4, 4) for body {body.name!r}, got {g.shape}")
    mats = skinning_matrices(g, body.skeleton.rest_global())
    return lbs(body.rest_vertices, body.skin_indices, body.skin_weights, mats, out=out)
