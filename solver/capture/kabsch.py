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

__all__ = ["best_rotations", "local_frames", "procrustes_frames", "rigid_moves"]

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


@nb.njit(cache=True, nogil=True)
def _centre(ref, wk):
    """``ref -= wk @ ref`` in place (the weighted centroid of a (K, 3) shape moved to the origin)."""
    for d in range(3):
        m = 0.0
        for q in range(ref.shape[0]):
            m += wk[q] * ref[q, d]
        for q in range(ref.shape[0]):
            ref[q, d] -= m


@nb.njit(cache=True, nogil=True)
def procrustes_frames(p, wk, shape_rows, target):
    """The local-frame regression fill's training arrays in one call: the mean shape ``ref`` (K, 3) of the point
    sets ``p`` (N, K, 3), weights ``wk`` (K,, summing to 1), by two rounds of generalised Procrustes over the rows
    ``shape_rows`` (each round: align every set to ``ref``, add the mean deviation, re-centre); then every set's
    deviation from ``ref`` in its local frame, (N, 3K), and the ``target`` points (N, 3) in that frame."""
    n, k = p.shape[0], p.shape[1]
    s = shape_rows.size
    sp = np.empty((s, k, 3))
    for i in range(s):
        sp[i] = p[shape_rows[i]]
    ref = sp[0].copy()
    _centre(ref, wk)
    c, r, dev = np.empty((s, 3)), np.empty((s, 3, 3)), np.empty((s, k, 3))
    for _ in range(2):                                                        # generalised Procrustes
        _local_frames(sp, wk, ref, c, r, dev)
        for q in range(k):
            for d in range(3):
                acc = 0.0
                for i in range(s):
                    acc += dev[i, q, d]
                ref[q, d] += acc / s                                          # the mean of the aligned sets
        _centre(ref, wk)
    c, r, dev = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, k, 3))
    _local_frames(p, wk, ref, c, r, dev)
    y = np.empty((n, 3))
    for t in range(n):                                                        # target in the local frame
        for i in range(3):
            acc = 0.0
            for j in range(3):
                acc += r[t, i, j] * (target[t, j] - c[t, j])
            y[t, i] = acc
    return ref, dev.reshape(n, 3 * k), y


@nb.njit(cache=True, nogil=True)
def _second_spread1(c00, c01, c02, c11, c12, c22):
    """Square root of the middle eigenvalue of a symmetric 3x3 covariance, in closed form."""
    q = (c00 + c11 + c22) / 3.0
    p1 = c01 * c01 + c02 * c02 + c12 * c12
    d0, d1, d2 = c00 - q, c11 - q, c22 - q
    p = np.sqrt((d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * p1) / 6.0)
    if not p > 0:
        return np.sqrt(max(q, 0.0))
    det = d0 * (d1 * d2 - c12 * c12) - c01 * (c01 * d2 - c12 * c02) + c02 * (c01 * c12 - d1 * c02)
    r = det / (2.0 * p ** 3)
    if not np.isfinite(r):
        r = 0.0 if np.isnan(r) else (1.0 if r > 0 else -1.0)
    r = min(max(r, -1.0), 1.0)
    phi = np.arccos(r) / 3.0
    e1 = q + 2.0 * p * np.cos(phi)
    e3 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return np.sqrt(max(3.0 * q - e1 - e3, 0.0))


@nb.njit(cache=True, nogil=True)
def _rigid_moves(pos, frm, to, members, weight, target, moved, spread):
    n, k = members.shape
    src = np.empty((k, 3))
    dst = np.empty((k, 3))
    h = np.empty(9)
    r = np.empty(9)
    s1 = np.empty(9)
    s2 = np.empty(9)
    na = np.empty(3)
    nb_ = np.empty(3)
    for e in range(n):
        wsum = 0.0
        used = 0
        for q in range(k):
            wsum += weight[e, q]
            if weight[e, q] > 0:
                used += 1
        cs = np.zeros(3)
        cd = np.zeros(3)
        for q in range(k):
            w = weight[e, q] / wsum
            for i in range(3):
                src[q, i] = pos[frm[e], members[e, q], i]
                dst[q, i] = pos[to[e], members[e, q], i]
                cs[i] += w * src[q, i]
                cd[i] += w * dst[q, i]
        h[:] = 0.0
        c00 = c01 = c02 = c11 = c12 = c22 = 0.0
        for q in range(k):
            w = weight[e, q] / wsum
            a0, a1, a2 = src[q, 0] - cs[0], src[q, 1] - cs[1], src[q, 2] - cs[2]
            b0, b1, b2 = dst[q, 0] - cd[0], dst[q, 1] - cd[1], dst[q, 2] - cd[2]
            h[0] += w * a0 * b0
            h[1] += w * a0 * b1
            h[2] += w * a0 * b2
            h[3] += w * a1 * b0
            h[4] += w * a1 * b1
            h[5] += w * a1 * b2
            h[6] += w * a2 * b0
            h[7] += w * a2 * b1
            h[8] += w * a2 * b2
            c00 += w * a0 * a0
            c01 += w * a0 * a1
            c02 += w * a0 * a2
            c11 += w * a1 * a1
            c12 += w * a1 * a2
            c22 += w * a2 * a2
        if used == 3:
            # 3 donors span a plane only: h has rank 2; the triangle's unit normal joins as a virtual point
            ok = True
            for side in range(2):
                p = src if side == 0 else dst
                u0, u1, u2 = p[1, 0] - p[0, 0], p[1, 1] - p[0, 1], p[1, 2] - p[0, 2]
                v0, v1, v2 = p[2, 0] - p[0, 0], p[2, 1] - p[0, 1], p[2, 2] - p[0, 2]
                nn = na if side == 0 else nb_
                nn[0], nn[1], nn[2] = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
                ln = np.sqrt(nn[0] ** 2 + nn[1] ** 2 + nn[2] ** 2)
                if ln > 0 and np.isfinite(ln):
                    for i in range(3):
                        nn[i] /= ln
                else:
                    ok = False
            if ok:
                scale = (c00 + c11 + c22) / 3.0
                for i in range(3):
                    for j in range(3):
                        h[3 * i + j] += scale * na[i] * nb_[j]
        _polar_one(h, r, s1, s2)
        for i in range(3):
            s = 0.0
            for j in range(3):
                s += r[3 * i + j] * (pos[frm[e], target, j] - cs[j])
            moved[e, i] = s + cd[i]
        spread[e] = _second_spread1(c00, c01, c02, c11, c12, c22)


def rigid_moves(pos: np.ndarray, frm: np.ndarray, to: np.ndarray, members: np.ndarray, weight: np.ndarray,
                target: int) -> tuple[np.ndarray, np.ndarray]:
    """Move marker ``target`` of ``pos`` (T, M, 3) from frames ``frm`` (N,) by the rigid motion (weighted least
    squares, Kabsch) of donor sets ``members`` (N, k) with weights ``weight`` (N, k) (padding: weight 0) from
    ``frm`` to ``to``; a set of 3 donors adds its triangle's unit normal as a virtual point (3 points span a plane
    only). Returns the moved positions (N, 3) and the donors' spread off their principal axis at ``frm`` (N,):
    the square root of the middle eigenvalue of their weighted covariance (small = near collinear)."""
    n = len(frm)
    moved, spread = np.empty((n, 3)), np.empty(n)
    _rigid_moves(np.ascontiguousarray(pos, dtype=np.float64), np.ascontiguousarray(frm, dtype=np.int64),
                 np.ascontiguousarray(to, dtype=np.int64), np.ascontiguousarray(members, dtype=np.int64),
                 np.ascontiguousarray(weight, dtype=np.float64), int(target), moved, spread)
    return moved, spread
