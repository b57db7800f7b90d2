"""One damped Gauss-Newton step of the whole-take pose fit, every frame on its own, as a numba kernel.

Within one iteration of :func:`solver.capture.kinematic._pose_fit` the frames are independent: the smoothness
targets (each point's neighbours' midpoint) and the local-rotation targets are fixed for the iteration, so each
frame's normal equations, their solution and the step's acceptance need only that frame. This module does all of
that for one frame in scalar code (6x6 node blocks eliminated from the leaves of the kinematic tree to the root with
closed-form 3x3 inverses, see the kinematic module's docstring), frames spread over numba's threads. As batched
torch operations the same step spent most of its time allocating and dispatching small tensors.

Layout, every array frame-first and float64: rotations (T, Ja, 3, 3) global, of the active joints in topological
order (parents before children, ``npar`` the parent of each, -1 for the root); joints (T, Ja, 3); markers of the fit
(T, Mk, 3) riding node ``mk_node`` with offset ``mo`` (Mk, 3); ``off`` (Ja, 3) the bone vector of each node in its
parent's frame (row 0 unused).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["geometry", "frame_costs", "gn_step", "gap_targets"]


@nb.njit(cache=True, nogil=True)
def _mv(a, v, out):
    for i in range(3):
        out[i] = a[i, 0] * v[0] + a[i, 1] * v[1] + a[i, 2] * v[2]


@nb.njit(cache=True, nogil=True)
def _mtv(a, v, out):
    """a^T v"""
    for i in range(3):
        out[i] = a[0, i] * v[0] + a[1, i] * v[1] + a[2, i] * v[2]


@nb.njit(cache=True, nogil=True)
def _mm(a, b, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@nb.njit(cache=True, nogil=True)
def _mtm(a, b, out):
    """a^T b"""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[0, i] * b[0, j] + a[1, i] * b[1, j] + a[2, i] * b[2, j]


@nb.njit(cache=True, nogil=True)
def _mmt(a, b, out):
    """a b^T"""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[j, 0] + a[i, 1] * b[j, 1] + a[i, 2] * b[j, 2]


@nb.njit(cache=True, nogil=True)
def _inv3(a, out):
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]
    c02 = a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]
    c10 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c11 = a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]
    c12 = a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]
    c20 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    c21 = a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]
    c22 = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    inv = 1.0 / (a[0, 0] * c00 + a[0, 1] * c10 + a[0, 2] * c20)
    out[0, 0], out[0, 1], out[0, 2] = c00 * inv, c01 * inv, c02 * inv
    out[1, 0], out[1, 1], out[1, 2] = c10 * inv, c11 * inv, c12 * inv
    out[2, 0], out[2, 1], out[2, 2] = c20 * inv, c21 * inv, c22 * inv


@nb.njit(cache=True, nogil=True)
def _skew(v, out):
    out[0, 0], out[0, 1], out[0, 2] = 0.0, -v[2], v[1]
    out[1, 0], out[1, 1], out[1, 2] = v[2], 0.0, -v[0]
    out[2, 0], out[2, 1], out[2, 2] = -v[1], v[0], 0.0


@nb.njit(cache=True, nogil=True)
def _logmap(r, out):
    """Rotation (3, 3) -> axis-angle (3,) (accurate below ~179 degrees)."""
    s0 = 0.5 * (r[2, 1] - r[1, 2])
    s1 = 0.5 * (r[0, 2] - r[2, 0])
    s2 = 0.5 * (r[1, 0] - r[0, 1])
    c = min(max(0.5 * ((r[0, 0] + r[1, 1] + r[2, 2]) - 1.0), -1.0), 1.0)
    sn = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    th = math.atan2(sn, c)
    f = th / max(sn, 1e-30) if sn > 1e-7 else 1.0 + sn * sn / 6.0
    out[0], out[1], out[2] = s0 * f, s1 * f, s2 * f


@nb.njit(cache=True, nogil=True)
def _expmap(w, out):
    """Rodrigues: axis-angle (3,) -> rotation (3, 3)."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = math.sqrt(th2)
    if th < 1e-4:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    x, y, z = w[0], w[1], w[2]
    # I + a K + b K^2 with K = skew(w), K^2 = w w^T - th2 I
    out[0, 0] = 1.0 + b * (x * x - th2)
    out[1, 1] = 1.0 + b * (y * y - th2)
    out[2, 2] = 1.0 + b * (z * z - th2)
    out[0, 1] = -a * z + b * x * y
    out[1, 0] = a * z + b * x * y
    out[0, 2] = a * y + b * x * z
    out[2, 0] = -a * y + b * x * z
    out[1, 2] = -a * x + b * y * z
    out[2, 1] = a * x + b * y * z


@nb.njit(cache=True, nogil=True)
def gap_targets(rot, npar, nodes, dense, max_len, seg):
    """Local-rotation targets over the frames where a node's rotation is under-determined.

    ``rot`` (T, Ja, 3, 3) global rotations; for each node ``nodes[k]`` its local rotation (in its parent's frame;
    the root's is global) is interpolated (slerp) over runs of non-``dense[k]`` (K, T) frames from the dense frames
    either side, held at the take's ends; ``seg`` (T,) the segment of each frame (solver.capture.segments): no
    run reaches across two segments, each segment's ends are held like the take's. Returns (targets (T, K, 3, 3), usable (T, K) bool: a frame in a run of at
    most ``max_len`` frames with a dense frame on at least one side). At other frames the target is the local
    rotation of the nearest dense frame (or frame 0's), and ``usable`` is False."""
    t_len = rot.shape[0]
    nk = nodes.shape[0]
    out = np.empty((t_len, nk, 3, 3))
    use = np.zeros((t_len, nk), dtype=np.bool_)
    prev = np.empty(t_len, dtype=np.int64)
    nxt = np.empty(t_len, dtype=np.int64)
    la = np.empty((3, 3))
    lb = np.empty((3, 3))
    rel = np.empty((3, 3))
    ex = np.empty((3, 3))
    w = np.empty(3)
    eye = np.eye(3)
    for k in range(nk):
        nd = nodes[k]
        q = npar[nd]
        p = -1
        for t in range(t_len):
            if t > 0 and seg[t] != seg[t - 1]:
                p = -1
            if dense[k, t]:
                p = t
            prev[t] = p
        p = t_len
        for t in range(t_len - 1, -1, -1):
            if t < t_len - 1 and seg[t] != seg[t + 1]:
                p = t_len
            if dense[k, t]:
                p = t
            nxt[t] = p
        for t in range(t_len):
            has_p, has_n = prev[t] >= 0, nxt[t] < t_len
            if has_p and has_n:
                span = nxt[t] - prev[t]
            elif has_p:
                span = t - prev[t]
            else:
                span = nxt[t] - t
            use[t, k] = (not dense[k, t]) and (has_p or has_n) and span <= max_len
            pi = prev[t] if has_p else (nxt[t] if has_n else 0)
            ni = nxt[t] if has_n else pi
            # local rotations at pi and ni: R_parent^T R (the root's parent frame is the identity)
            _mtm(rot[pi, q] if q >= 0 else eye, rot[pi, nd], la)
            if has_p and has_n and not dense[k, t]:
                _mtm(rot[ni, q] if q >= 0 else eye, rot[ni, nd], lb)
                sfrac = (t - pi) / max(ni - pi, 1)
                _mtm(la, lb, rel)
                _logmap(rel, w)
                w[0] *= sfrac
                w[1] *= sfrac
                w[2] *= sfrac
                _expmap(w, ex)
                _mm(la, ex, out[t, k])
            else:
                out[t, k, :, :] = la
    return out, use


@nb.njit(cache=True, nogil=True)
def _geometry1(tr, rot, off, mo, mk_node, npar, pj, x, tmp):
    """Joints ``pj`` (Ja, 3) and markers ``x`` (Mk, 3) of one frame's pose (tr (3,), rot (Ja, 3, 3))."""
    pj[0, :] = tr
    for n in range(1, rot.shape[0]):
        q = npar[n]
        _mv(rot[q], off[n], tmp)
        for i in range(3):
            pj[n, i] = pj[q, i] + tmp[i]
    for m in range(mk_node.shape[0]):
        b = mk_node[m]
        _mv(rot[b], mo[m], tmp)
        for i in range(3):
            x[m, i] = pj[b, i] + tmp[i]


@nb.njit(cache=True, nogil=True)
def _cost1(rot, pj, x, xo, vo, pnet, loc, wrot, wjp, wsm, mid_m, mid_j, c, wd0, npar, rr, m1, m2):
    """One frame's cost; fills ``rr`` (Ja, 3) with the local-rotation residuals log(R_a (R_parent L)^T)."""
    cost = 0.0
    cc = c * c
    for m in range(x.shape[0]):
        if vo[m]:
            r2 = 0.0
            for i in range(3):
                d = x[m, i] - xo[m, i]
                r2 += d * d
            cost += 0.5 * cc * r2 / (cc + r2) * wd0
    if wsm > 0.0:
        s = 0.0
        for m in range(x.shape[0]):
            for i in range(3):
                d = x[m, i] - mid_m[m, i]
                s += d * d
        for n in range(pj.shape[0]):
            for i in range(3):
                d = pj[n, i] - mid_j[n, i]
                s += d * d
        cost += 0.5 * wsm * s
    for n in range(pj.shape[0]):
        s = 0.0
        for i in range(3):
            d = pj[n, i] - pnet[n, i]
            s += d * d
        cost += 0.5 * wjp[n] * s
    for n in range(rot.shape[0]):
        if n == 0:
            _mmt(rot[0], loc[0], m2)                         # R (I L)^T
        else:
            _mm(rot[npar[n]], loc[n], m1)
            _mmt(rot[n], m1, m2)
        _logmap(m2, rr[n])
        cost += 0.5 * wrot[n] * (rr[n, 0] ** 2 + rr[n, 1] ** 2 + rr[n, 2] ** 2)
    return cost


@nb.njit(cache=True, nogil=True)
def geometry(tr, rot, off, mo, mk_node, npar):
    """Joints (T, Ja, 3) and markers (T, Mk, 3) of the poses (tr (T, 3), rot (T, Ja, 3, 3))."""
    t_len, na = rot.shape[0], rot.shape[1]
    pj = np.empty((t_len, na, 3))
    x = np.empty((t_len, mk_node.shape[0], 3))
    for t in range(t_len):
        tmp = np.empty(3)
        _geometry1(tr[t], rot[t], off, mo, mk_node, npar, pj[t], x[t], tmp)
    return pj, x


@nb.njit(cache=True, nogil=True)
def frame_costs(rot, pj, x, x_obs, v_obs, p_net, loc, w_rot, w_jp, w_sm, mid_m, mid_j, c, wd0, npar):
    """Per-frame cost (T,) of the poses with joints ``pj`` and markers ``x``; ``w_sm`` (T,) 0 where the
    smoothness term is off (``mid_m`` / ``mid_j`` then unused)."""
    t_len, na = rot.shape[0], rot.shape[1]
    out = np.empty(t_len)
    for t in range(t_len):
        rr = np.empty((na, 3))
        m1 = np.empty((3, 3))
        m2 = np.empty((3, 3))
        out[t] = _cost1(rot[t], pj[t], x[t], x_obs[t], v_obs[t], p_net[t], loc[t], w_rot[t], w_jp[t], w_sm[t],
                        mid_m[t], mid_j[t], c, wd0, npar, rr, m1, m2)
    return out


_CHUNK = 64   # frames per task of gn_step (scratch arrays are allocated once per task)


@nb.njit(cache=True, nogil=True)
def gn_step(tr, rot, pj, x, lam, x_obs, v_obs, p_net, loc, w_rot, w_jp, w_sm, mid_m, mid_j, c, wd0, off, mo,
            mk_node, npar):
    """One Levenberg-Marquardt step of every frame, in place on the pose (tr, rot), its joints ``pj``, markers
    ``x`` and damping ``lam`` (T,): the step is kept where it does not raise the frame's cost (damping / 3, at
    least 1e-7), else dropped (damping x 6, at most 1e6). Returns each frame's cost before the step (T,)."""
    t_len = rot.shape[0]
    costs = np.empty(t_len)
    n_chunks = (t_len + _CHUNK - 1) // _CHUNK
    for k in range(n_chunks):
        _step_frames(k * _CHUNK, min(t_len, (k + 1) * _CHUNK), tr, rot, pj, x, lam, x_obs, v_obs, p_net, loc, w_rot,
                     w_jp, w_sm, mid_m, mid_j, c, wd0, off, mo, mk_node, npar, costs)
    return costs


@nb.njit(cache=True, nogil=True)
def _step_frames(lo, hi, tr, rot, pj, x, lam, x_obs, v_obs, p_net, loc, w_rot, w_jp, w_sm, mid_m, mid_j, c, wd0,
                 off, mo, mk_node, npar, costs):
    """:func:`gn_step` for frames ``lo`` to ``hi`` (exclusive)."""
    na = rot.shape[1]
    nm = mk_node.shape[0]
    rr = np.empty((na, 3))
    m1 = np.empty((3, 3))
    m2 = np.empty((3, 3))
    m3 = np.empty((3, 3))
    m4 = np.empty((3, 3))
    sv = np.empty((3, 3))
    hcc = np.empty((3, 3))
    kinv = np.empty((3, 3))
    hpp = np.empty((na, 3, 3))
    hpt = np.empty((na, 3, 3))
    htt = np.empty((na, 3, 3))
    gp = np.empty((na, 3))
    gt = np.empty((na, 3))
    khp = np.empty((na, 3, 3))
    kht = np.empty((na, 3, 3))
    kg = np.empty((na, 3))
    lev = np.empty((na, 3))
    zp = np.empty((na, 3))
    zt = np.empty((na, 3))
    rot_c = np.empty((na, 3, 3))
    pj_c = np.empty((na, 3))
    x_c = np.empty((nm, 3))
    u = np.empty(3)
    f = np.empty(3)
    v3 = np.empty(3)
    w3 = np.empty(3)
    for t in range(lo, hi):
        hpp[:] = 0.0
        hpt[:] = 0.0
        htt[:] = 0.0
        gp[:] = 0.0
        gt[:] = 0.0
        rt, pt, xt = rot[t], pj[t], x[t]
        wsm = w_sm[t]
        cost = _cost1(rt, pt, xt, x_obs[t], v_obs[t], p_net[t], loc[t], w_rot[t], w_jp[t], wsm, mid_m[t],
                      mid_j[t], c, wd0, npar, rr, m1, m2)
        costs[t] = cost
        # ---- per-node quadratic in (dp, dtheta): markers, then the joints' own terms
        cc = c * c
        for m in range(nm):
            b = mk_node[m]
            wm = 0.0
            for i in range(3):
                f[i] = x[t, m, i] - x_obs[t, m, i]
            if v_obs[t, m]:
                r2 = f[0] * f[0] + f[1] * f[1] + f[2] * f[2]
                q = 1.0 + r2 / cc
                wm = wd0 / (q * q)
            for i in range(3):
                f[i] *= wm
            wt = wm
            if wsm > 0.0:
                wt = wm + wsm
                for i in range(3):
                    f[i] += wsm * (x[t, m, i] - mid_m[t, m, i])
            for i in range(3):
                u[i] = x[t, m, i] - pt[b, i]
            # hpp += wt I; hpt -= skew(wt u); htt += wt (|u|^2 I - u u^T); gp += f; gt += u x f
            uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
            for i in range(3):
                hpp[b, i, i] += wt
                for j in range(3):
                    htt[b, i, j] += wt * ((uu if i == j else 0.0) - u[i] * u[j])
                gp[b, i] += f[i]
            hpt[b, 0, 1] += wt * u[2]
            hpt[b, 0, 2] -= wt * u[1]
            hpt[b, 1, 0] -= wt * u[2]
            hpt[b, 1, 2] += wt * u[0]
            hpt[b, 2, 0] += wt * u[1]
            hpt[b, 2, 1] -= wt * u[0]
            gt[b, 0] += u[1] * f[2] - u[2] * f[1]
            gt[b, 1] += u[2] * f[0] - u[0] * f[2]
            gt[b, 2] += u[0] * f[1] - u[1] * f[0]
        for n in range(na):
            wj = w_jp[t, n] + wsm
            for i in range(3):
                hpp[n, i, i] += wj
                g = w_jp[t, n] * (pt[n, i] - p_net[t, n, i])
                if wsm > 0.0:
                    g += wsm * (pt[n, i] - mid_j[t, n, i])
                gp[n, i] += g
        w0 = w_rot[t, 0]
        for i in range(3):
            htt[0, i, i] += w0
            gt[0, i] += w0 * rr[0, i]
        # ---- eliminate the tree from the leaves (children follow their parents in the node order)
        lt = lam[t]
        for n in range(na - 1, 0, -1):
            q = npar[n]
            for i in range(3):
                lev[n, i] = pt[n, i] - pt[q, i]
            _skew(lev[n], sv)
            wr = w_rot[t, n]
            for i in range(3):
                for j in range(3):
                    hcc[i, j] = htt[n, i, j]
                hcc[i, i] += wr
            dsum = hcc[0, 0] + hcc[1, 1] + hcc[2, 2]
            for i in range(3):
                hcc[i, i] += lt * (hcc[i, i] + 1e-9 * dsum + 1e-12)
            # cj_p = h_tp = hpt^T; cj_t = -h_tp sv - wr I
            _mtm(hpt[n], sv, m1)                              # h_tp sv
            for i in range(3):
                for j in range(3):
                    m1[i, j] = -m1[i, j]
                m1[i, i] -= wr                                # m1 = cj_t
            _inv3(hcc, kinv)
            for i in range(3):
                for j in range(3):
                    khp[n, i, j] = (kinv[i, 0] * hpt[n, j, 0] + kinv[i, 1] * hpt[n, j, 1]
                                    + kinv[i, 2] * hpt[n, j, 2])     # k cj_p = k hpt^T
            _mm(kinv, m1, kht[n])
            for i in range(3):
                w3[i] = gt[n, i] + wr * rr[n, i]                 # gcy
            _mv(kinv, w3, kg[n])
            # parent += child's Schur complement
            _mm(hpp[n], sv, m2)                               # hps = h_pp sv
            # hpp[q] += h_pp - cj_p^T kh_p   (cj_p^T = hpt)
            _mm(hpt[n], khp[n], m3)
            for i in range(3):
                for j in range(3):
                    hpp[q, i, j] += hpp[n, i, j] - m3[i, j]
            # hpt[q] += -hps - cj_p^T kh_t
            _mm(hpt[n], kht[n], m3)
            for i in range(3):
                for j in range(3):
                    hpt[q, i, j] += -m2[i, j] - m3[i, j]
            # htt[q] += wr I - sv hps - cj_t^T kh_t
            _mm(sv, m2, m3)
            _mtm(m1, kht[n], m4)
            for i in range(3):
                for j in range(3):
                    htt[q, i, j] += -m3[i, j] - m4[i, j]
                htt[q, i, i] += wr
            # gp[q] += gp_n - cj_p^T kg ; gt[q] += lev x gp_n - wr rr_n - cj_t^T kg
            _mv(hpt[n], kg[n], v3)
            _mtv(m1, kg[n], u)
            gpn = gp[n]
            gt[q, 0] += lev[n, 1] * gpn[2] - lev[n, 2] * gpn[1] - wr * rr[n, 0] - u[0]
            gt[q, 1] += lev[n, 2] * gpn[0] - lev[n, 0] * gpn[2] - wr * rr[n, 1] - u[1]
            gt[q, 2] += lev[n, 0] * gpn[1] - lev[n, 1] * gpn[0] - wr * rr[n, 2] - u[2]
            for i in range(3):
                gp[q, i] += gpn[i] - v3[i]
        # ---- root: 6x6 by 3x3 Schur blocks, damped (Marquardt: scaled by the diagonal)
        a11, a12, a22 = hpp[0], hpt[0], htt[0]
        tot = a11[0, 0] + a11[1, 1] + a11[2, 2] + a22[0, 0] + a22[1, 1] + a22[2, 2]
        for i in range(3):
            a11[i, i] += lt * (a11[i, i] + 1e-9 * tot + 1e-12)
            a22[i, i] += lt * (a22[i, i] + 1e-9 * tot + 1e-12)
        _inv3(a22, kinv)                                      # i22
        _mmt(kinv, a12, m1)                                   # i22 a21 (a21 = a12^T)
        _mm(a12, m1, m2)
        for i in range(3):
            for j in range(3):
                m3[i, j] = a11[i, j] - m2[i, j]               # s11
        _mv(kinv, gt[0], v3)                                  # i22 (-r2g) = i22 gt0
        _mv(a12, v3, u)                                       # a12 i22 gt0
        for i in range(3):
            w3[i] = -gp[0, i] + u[i]                          # r1 - a12 i22 r2g
        _inv3(m3, m4)
        _mv(m4, w3, zp[0])
        _mtv(a12, zp[0], v3)                                  # a21 z1
        for i in range(3):
            w3[i] = -gt[0, i] - v3[i]
        _mv(kinv, w3, zt[0])
        for n in range(1, na):
            q = npar[n]
            _mv(khp[n], zp[q], v3)
            _mv(kht[n], zt[q], w3)
            for i in range(3):
                zt[n, i] = -(kg[n, i] + v3[i] + w3[i])
            zq, ln = zt[q], lev[n]
            zp[n, 0] = zp[q, 0] + zq[1] * ln[2] - zq[2] * ln[1]
            zp[n, 1] = zp[q, 1] + zq[2] * ln[0] - zq[0] * ln[2]
            zp[n, 2] = zp[q, 2] + zq[0] * ln[1] - zq[1] * ln[0]
        # ---- candidate, kept where it lowers the cost
        for i in range(3):
            v3[i] = tr[t, i] + zp[0, i]
        for n in range(na):
            _expmap(zt[n], m1)
            _mm(m1, rt[n], rot_c[n])
        _geometry1(v3, rot_c, off, mo, mk_node, npar, pj_c, x_c, u)
        new = _cost1(rot_c, pj_c, x_c, x_obs[t], v_obs[t], p_net[t], loc[t], w_rot[t], w_jp[t], wsm, mid_m[t],
                     mid_j[t], c, wd0, npar, rr, m1, m2)
        if math.isfinite(new) and new <= cost:
            for i in range(3):
                tr[t, i] = v3[i]
            rot[t] = rot_c
            pj[t] = pj_c
            x[t] = x_c
            lam[t] = max(lt / 3.0, 1e-7)
        else:
            lam[t] = min(lt * 6.0, 1e6)


@nb.njit(cache=True, nogil=True)
def bundle_normal_equations(wpt, ept, allp, rot, w_rot, rr, npar, ptr, blk, lev_to, lev_from, inc, gcol, mk_node):
    """The Gauss-Newton normal equations of the calibration's bundle adjustment (poses of a few frames and the
    subject's offsets together), from the Jacobians' block structure instead of dense products.

    Points: the fit's markers (Mk) then the active joints (Ja), with isotropic weights ``wpt`` (T, P) and residuals
    ``ept`` (T, P, 3). Frame parameters (3 * nb, nb = Ja + 1): the root translation, then a world-frame rotation
    increment per node; point p depends on node a's increment through -skew(lever) with the lever from
    ``allp[lev_from]`` to ``allp[lev_to]`` (``allp`` (T, Ja + Mk, 3): joints then markers) for its pairs
    ``ptr[p]:ptr[p + 1]`` of (block ``blk``, lever). Globals: each non-root node's bone offset (through its parent's
    rotation, for the points whose path ``inc`` (P, Ja - 1) holds it), then the offsets of the markers with a column
    ``gcol`` (Mk,) >= 0 (through their node's rotation). The rotation priors (weights ``w_rot`` (T, Ja), residuals
    ``rr`` (T, Ja, 3): +I on a node's block, -I on its parent's) join the frame blocks.

    Returns hff (T, 3nb, 3nb), gf (T, 3nb), hfg (T, 3nb, n_g), hgg (n_g, n_g) and gg (n_g,), the globals' prior
    terms not included.
    """
    t_len, n_pts = wpt.shape
    na = rot.shape[1]
    nm = mk_node.shape[0]
    nb3 = 3 * (na + 1)
    n_off = na - 1
    n_gm = 0
    for i in range(nm):
        if gcol[i] >= 0:
            n_gm += 1
    n_g = 3 * (n_off + n_gm)
    hff = np.zeros((t_len, nb3, nb3))
    gf = np.zeros((t_len, nb3))
    hfg = np.zeros((t_len, nb3, n_g))
    hgg = np.zeros((n_g, n_g))
    gg = np.zeros(n_g)
    sk = np.zeros((na + 1, 3, 3))                # -skew(lever) of each of a point's pairs
    we = np.empty(3)
    offs = np.empty(na, dtype=np.int64)
    for t in range(t_len):
        h, g, c = hff[t], gf[t], hfg[t]
        for p in range(n_pts):
            w = wpt[t, p]
            if w == 0.0:
                continue
            for i in range(3):
                we[i] = w * ept[t, p, i]
            a0, a1 = ptr[p], ptr[p + 1]
            for q in range(a0, a1):
                l0 = allp[t, lev_to[q], 0] - allp[t, lev_from[q], 0]
                l1 = allp[t, lev_to[q], 1] - allp[t, lev_from[q], 1]
                l2 = allp[t, lev_to[q], 2] - allp[t, lev_from[q], 2]
                s = sk[q - a0]                       # J block = -skew(l)
                s[0, 0], s[0, 1], s[0, 2] = 0.0, l2, -l1
                s[1, 0], s[1, 1], s[1, 2] = -l2, 0.0, l0
                s[2, 0], s[2, 1], s[2, 2] = l1, -l0, 0.0
            # frame x frame: J = [I | S_q ...]; J^T w J
            for i in range(3):
                h[i, i] += w
                g[i] += we[i]
            for q in range(a0, a1):
                bq = 3 * blk[q]
                s = sk[q - a0]
                for i in range(3):
                    for j in range(3):
                        h[i, bq + j] += w * s[i, j]          # I^T w S
                        h[bq + j, i] += w * s[i, j]
                    # S^T w e
                for j in range(3):
                    g[bq + j] += s[0, j] * we[0] + s[1, j] * we[1] + s[2, j] * we[2]
                for r in range(a0, a1):
                    br = 3 * blk[r]
                    u = sk[r - a0]
                    for i in range(3):
                        for j in range(3):
                            h[bq + i, br + j] += w * (s[0, i] * u[0, j] + s[1, i] * u[1, j] + s[2, i] * u[2, j])
            # frame x globals and globals x globals: bone offsets on the path (through the parent's rotation),
            # the marker's own offset (through its node's rotation)
            n_on = 0
            for k in range(n_off):
                if inc[p, k] != 0.0:
                    offs[n_on] = k
                    n_on += 1
            for z in range(n_on + 1):
                if z < n_on:
                    col = 3 * offs[z]
                    rg = rot[t, npar[offs[z] + 1]]
                elif p < nm and gcol[p] >= 0:
                    col = 3 * n_off + 3 * gcol[p]
                    rg = rot[t, mk_node[p]]
                else:
                    continue
                for i in range(3):
                    for j in range(3):
                        c[i, col + j] += w * rg[i, j]                 # I^T w R
                for q in range(a0, a1):
                    bq = 3 * blk[q]
                    s = sk[q - a0]
                    for i in range(3):
                        for j in range(3):
                            c[bq + i, col + j] += w * (s[0, i] * rg[0, j] + s[1, i] * rg[1, j] + s[2, i] * rg[2, j])
                for j in range(3):
                    gg[col + j] += rg[0, j] * we[0] + rg[1, j] * we[1] + rg[2, j] * we[2]
                for z2 in range(n_on + 1):
                    if z2 < n_on:
                        col2 = 3 * offs[z2]
                        rg2 = rot[t, npar[offs[z2] + 1]]
                    elif p < nm and gcol[p] >= 0:
                        col2 = 3 * n_off + 3 * gcol[p]
                        rg2 = rot[t, mk_node[p]]
                    else:
                        continue
                    for i in range(3):
                        for j in range(3):
                            hgg[col + i, col2 + j] += w * (rg[0, i] * rg2[0, j] + rg[1, i] * rg2[1, j]
                                                           + rg[2, i] * rg2[2, j])
        # rotation priors: residual rr_a with Jacobian +I on a's block and -I on its parent's
        for a in range(na):
            wr = w_rot[t, a]
            ba = 3 * (1 + a)
            for i in range(3):
                h[ba + i, ba + i] += wr
                g[ba + i] += wr * rr[t, a, i]
            if a > 0:
                bp = 3 * (1 + npar[a])
                for i in range(3):
                    h[bp + i, bp + i] += wr
                    h[ba + i, bp + i] -= wr
                    h[bp + i, ba + i] -= wr
                    g[bp + i] -= wr * rr[t, a, i]
    return hff, gf, hfg, hgg, gg
