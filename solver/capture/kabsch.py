"""Batched Kabsch rotations as numba kernels: the rigid and the regression fills align thousands of small point sets
per take, and as whole-array numpy they spent most of their time allocating temporaries.

Every rotation R maximises trace(R h) for a cross-covariance h = sum_k w_k a_k b_k^T (a: the moving set, b: the
reference), so R carries a onto b; R is the orthogonal polar factor of h^T, found per matrix by scaled Newton
iteration X <- (g X + X^-T / g) / 2 (quadratic convergence, a handful of steps); where h is near singular, has a
non-positive determinant (a reflection would fit better) or Newton does not converge to an orthogonal matrix, the
SVD solution with the reflection removed is used instead. Kernels release the GIL (the capture solve runs the
fills in a thread beside the kinematic fit) and are compiled once, cached on disk.
"""
from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["best_rotations", "align_rotations", "local_frames"]

_NEWTON_STEPS = 12


@nb.njit(cache=True, nogil=True, inline="always")
def _cof_det(x, c):
    """Cofactor matrix of the row-major 3x3 ``x`` (9,) into ``c`` (9,); returns the determinant."""
    c[0] = x[4] * x[8] - x[5] * x[7]
    c[1] = x[5] * x[6] - x[3] * x[8]
    c[2] = x[3] * x[7] - x[4] * x[6]
    c[3] = x[2] * x[7] - x[1] * x[8]
    c[4] = x[0] * x[8] - x[2] * x[6]
    c[5] = x[1] * x[6] - x[0] * x[7]
    c[6] = x[1] * x[5] - x[2] * x[4]
    c[7] = x[2] * x[3] - x[0] * x[5]
    c[8] = x[0] * x[4] - x[1] * x[3]
    return x[0] * c[0] + x[1] * c[1] + x[2] * c[2]


@nb.njit(cache=True, nogil=True)
def _polar_one(h, r, x, c):
    """R (9,) row-major maximising trace(R h) for the row-major ``h`` (9,); ``x``, ``c``: scratch (9,)."""
    nrm = 0.0
    for i in range(3):
        for j in range(3):
            x[3 * i + j] = h[3 * j + i]                      # h^T
            nrm += h[3 * j + i] ** 2
    nrm = np.sqrt(nrm)
    good = nrm > 0.0 and np.isfinite(nrm)
    if good:
        for i in range(9):
            x[i] /= nrm
        det = _cof_det(x, c)
        good = np.isfinite(det) and det > 1e-9
    if good:
        for step in range(_NEWTON_STEPS):
            det = _cof_det(x, c)
            s_inv = 0.0
            s_x = 0.0
            for i in range(9):
                c[i] /= det                                  # X^-T
                s_inv += c[i] * c[i]
                s_x += x[i] * x[i]
            g = np.sqrt(np.sqrt(s_inv / s_x))
            change = 0.0
            for i in range(9):
                v = 0.5 * (g * x[i] + c[i] / g)
                change = max(change, abs(v - x[i]))
                x[i] = v
            if step >= 4 and change < 1e-13:                 # quadratic convergence: one more step is moot
                break
        for i in range(3):                                   # R^T R - I
            for j in range(3):
                s = x[i] * x[j] + x[3 + i] * x[3 + j] + x[6 + i] * x[6 + j] - (1.0 if i == j else 0.0)
                if not abs(s) < 1e-10:
                    good = False
    if good:
        for i in range(9):
            r[i] = x[i]
        return
    if not np.isfinite(h).all():
        r[:] = np.nan
        return
    hm = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            hm[i, j] = h[3 * i + j]
    u, _, vt = np.linalg.svd(hm)
    # V U^T, the last column of V flipped where that is a reflection
    dv = np.linalg.det(vt) * np.linalg.det(u)
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                f = -1.0 if (k == 2 and dv < 0) else 1.0
                s += f * vt[k, i] * u[j, k]
            r[3 * i + j] = s


@nb.njit(cache=True, nogil=True)
def _best_rotations(h, out):
    n = h.shape[1]
    col = np.empty(9)
    r = np.empty(9)
    x = np.empty(9)
    c = np.empty(9)
    for k in range(n):
        for i in range(9):
            col[i] = h[i, k]
        _polar_one(col, r, x, c)
        for i in range(9):
            out[i, k] = r[i]


def best_rotations(h: np.ndarray) -> np.ndarray:
    """Rotations R maximising trace(R h) for cross-covariances h given as (9, N) row-major components; returns R as
    (9, N) row-major components (NaN where h is not finite)."""
    h = np.ascontiguousarray(h, dtype=np.float64)
    out = np.empty_like(h)
    _best_rotations(h, out)
    return out


@nb.njit(cache=True, nogil=True)
def _align(x, ref, w, out):
    n, k = x.shape[0], x.shape[1]
    h = np.empty(9)
    r = np.empty(9)
    s1 = np.empty(9)
    s2 = np.empty(9)
    for t in range(n):
        h[:] = 0.0
        for q in range(k):
            for i in range(3):
                a = x[t, q, i] * w[q]
                for j in range(3):
                    h[3 * i + j] += a * ref[q, j]
        _polar_one(h, r, s1, s2)
        for i in range(3):
            for j in range(3):
                out[t, i, j] = r[3 * i + j]


def align_rotations(x: np.ndarray, ref: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) that best carry the centred point sets ``x`` (N, K, 3) onto the centred ``ref`` (K, 3),
    weighted least squares with weights ``w`` (K,), no reflection."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    out = np.empty((x.shape[0], 3, 3))
    _align(x, np.ascontiguousarray(ref, dtype=np.float64), np.ascontiguousarray(w, dtype=np.float64), out)
    return out


@nb.njit(cache=True, nogil=True)
def _local_frames(p, w, ref, c, r, dev):
    n, k = p.shape[0], p.shape[1]
    x = np.empty((k, 3))
    h = np.empty(9)
    rr = np.empty(9)
    s1 = np.empty(9)
    s2 = np.empty(9)
    for t in range(n):
        for i in range(3):
            s = 0.0
            for q in range(k):
                s += p[t, q, i] * w[q]
            c[t, i] = s
        h[:] = 0.0
        for q in range(k):
            for i in range(3):
                x[q, i] = p[t, q, i] - c[t, i]
                a = x[q, i] * w[q]
                for j in range(3):
                    h[3 * i + j] += a * ref[q, j]
        _polar_one(h, rr, s1, s2)
        for i in range(3):
            for j in range(3):
                r[t, i, j] = rr[3 * i + j]
        for q in range(k):
            for i in range(3):
                dev[t, q, i] = rr[3 * i] * x[q, 0] + rr[3 * i + 1] * x[q, 1] + rr[3 * i + 2] * x[q, 2] - ref[q, i]


def local_frames(p: np.ndarray, w: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point set's local frame against the reference shape: for ``p`` (N, K, 3), weights ``w`` (K,, summing to
    1) and the centred ``ref`` (K, 3), the weighted centroids c (N, 3), the rotations r (N, 3, 3) that best carry
    the centred sets onto ``ref`` and the deviations r (p - c) - ref (N, K, 3)."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    n, k = p.shape[:2]
    c, r, dev = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, k, 3))
    _local_frames(p, np.ascontiguousarray(w, dtype=np.float64), np.ascontiguousarray(ref, dtype=np.float64), c, r,
                  dev)
    return c, r, dev
