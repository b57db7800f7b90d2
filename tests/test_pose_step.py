"""The numba Gauss-Newton step of the whole-take pose fit (solver/capture/pose_step.py) on a small random tree."""
import numpy as np
from scipy.spatial.transform import Rotation

from solver.capture import kinematic as K
from solver.capture import pose_step as P

NPAR = np.array([-1, 0, 1, 2, 2, 4, 0, 6], dtype=np.int64)      # root, a spine of 3, an arm of 2, a leg of 2


def _problem(t_len=30, seed=0):
    rng = np.random.default_rng(seed)
    na = len(NPAR)
    off = rng.normal(scale=0.2, size=(na, 3))
    off[0] = 0.0
    mk_node = np.repeat(np.arange(na), 3).astype(np.int64)
    mo = rng.normal(scale=0.05, size=(len(mk_node), 3))
    rot = Rotation.random(t_len * na, random_state=seed).as_matrix().reshape(t_len, na, 3, 3)
    tr = rng.normal(size=(t_len, 3))
    return rng, off, mo, mk_node, rot, tr


def _zeros_like_priors(t_len, na, nm):
    return (np.zeros((t_len, na, 3)), np.tile(np.eye(3), (t_len, na, 1, 1)), np.zeros((t_len, na)),
            np.zeros((t_len, na)), np.zeros(t_len))


def test_geometry_is_the_forward_kinematics():
    _, off, mo, mk_node, rot, tr = _problem()
    pj, x = P.geometry(tr, rot, off, mo, mk_node, NPAR)
    joints = K.forward_kinematics(tr, rot, off, NPAR)
    np.testing.assert_allclose(pj, joints, atol=1e-12)
    np.testing.assert_allclose(x, K.marker_positions(joints, rot, mk_node, mo), atol=1e-12)


def test_steps_converge_to_the_pose_that_made_the_markers():
    rng, off, mo, mk_node, rot, tr = _problem()
    t_len, na, nm = rot.shape[0], len(NPAR), len(mk_node)
    _, x_obs = P.geometry(tr, rot, off, mo, mk_node, NPAR)
    v_obs = np.ones((t_len, nm), dtype=bool)
    # start 0.2 rad and 5 cm away from the truth
    kick = Rotation.from_rotvec(rng.normal(scale=0.12, size=(t_len * na, 3))).as_matrix().reshape(rot.shape)
    r = np.ascontiguousarray(kick @ rot)
    t = tr + rng.normal(scale=0.03, size=tr.shape)
    pj, x = P.geometry(t, r, off, mo, mk_node, NPAR)
    p_net, loc, w_rot, w_jp, w_sm = _zeros_like_priors(t_len, na, nm)
    lam = np.full(t_len, 1e-3)
    history = []
    for _ in range(12):
        costs = P.gn_step(t, r, pj, x, lam, x_obs, v_obs, p_net, loc, w_rot, w_jp, w_sm, x, pj, 10.0, 1e4, off, mo,
                          mk_node, NPAR)
        history.append(costs)
    history = np.array(history)
    assert (np.diff(history, axis=0) <= 1e-12).all()                 # no frame's cost ever goes up
    np.testing.assert_allclose(x, x_obs, atol=1e-9)                   # exact data: the markers are met
    np.testing.assert_allclose(t, tr, atol=1e-8)
    np.testing.assert_allclose(r, rot, atol=1e-7)
    # Gauss-Newton on a zero-residual problem converges fast: the cost falls by orders of magnitude per step
    assert history[4].max() < 1e-6 * history[0].min()


def test_priors_and_smoothness_enter_the_cost():
    rng, off, mo, mk_node, rot, tr = _problem(t_len=5, seed=2)
    t_len, na, nm = rot.shape[0], len(NPAR), len(mk_node)
    pj, x = P.geometry(tr, rot, off, mo, mk_node, NPAR)
    v_obs = np.zeros((t_len, nm), dtype=bool)
    p_net, loc, w_rot, w_jp, w_sm = _zeros_like_priors(t_len, na, nm)
    w_jp[:] = 2.0
    base = P.frame_costs(rot, pj, x, x, v_obs, p_net, loc, w_rot, w_jp, w_sm, x, pj, 0.1, 1e4, NPAR)
    np.testing.assert_allclose(base, (pj ** 2).sum(axis=(1, 2)), rtol=1e-12)   # 0.5 * 2 * |p - 0|^2
    w_sm[:] = 4.0
    mid_m, mid_j = x + 0.01, pj
    with_sm = P.frame_costs(rot, pj, x, x, v_obs, p_net, loc, w_rot, w_jp, w_sm, mid_m, mid_j, 0.1, 1e4, NPAR)
    np.testing.assert_allclose(with_sm - base, 0.5 * 4.0 * nm * 3 * 1e-4, rtol=1e-9)


def test_bundle_normal_equations_match_numerical_jacobians():
    """J^T W J and J^T W e of the calibration's bundle adjustment against finite differences of the skeleton."""
    rng = np.random.default_rng(7)
    parents = np.array([-1, 0, 1, 2, 1, 0])                    # joint 5: no markers, no marked child (passive)
    bones = np.array([0, 0, 1, 2, 2, 3, 3, 4, 4, 4])
    tree = K._Tree(parents, bones)                              # noqa: SLF001 (own module under test)
    st = tree.dense_structure()
    na, nm = len(tree.act), len(tree.mk)
    npts, nb = nm + na, na + 1
    t_len = 3
    off = rng.normal(scale=0.2, size=(len(parents), 3))
    mo = rng.normal(scale=0.05, size=(len(bones), 3))
    rot = Rotation.random(t_len * na, random_state=8).as_matrix().reshape(t_len, na, 3, 3)
    tr = rng.normal(size=(t_len, 3))
    npar = tree.node_parent
    off_n = np.where(np.arange(na)[:, None] > 0, off[tree.act], 0.0)

    def points(tr_t, rot_t, off_n, mo_k):
        pj, x = P.geometry(tr_t[None], rot_t[None], off_n, mo_k, tree.mk_node.astype(np.int64), npar)
        return np.concatenate([x[0], pj[0]])                    # markers, then joints (the kernel's points)

    wpt = rng.uniform(0.5, 2.0, size=(t_len, npts))
    ept = rng.normal(size=(t_len, npts, 3))
    gcol = np.full(nm, -1, dtype=np.int64)
    seen = np.array([0, 1, 2, 4, 5, 6, 8, 9])                   # marker 3 and 7 unseen: no offset column
    gcol[seen] = np.arange(seen.size)
    w_rot = rng.uniform(0.1, 1.0, size=(t_len, na))
    rr = rng.normal(size=(t_len, na, 3))
    ptr = np.concatenate([[0], np.cumsum(np.bincount(st["pt"], minlength=npts))]).astype(np.int64)
    allp = np.empty((t_len, na + nm, 3))
    for t in range(t_len):
        pts = points(tr[t], rot[t], off_n, mo[tree.mk])
        allp[t] = np.concatenate([pts[nm:], pts[:nm]])
    hff, gf, hfg, hgg, gg = P.bundle_normal_equations(
        wpt, ept, allp, rot, w_rot, rr, npar.astype(np.int64), ptr, st["blk"].astype(np.int64),
        st["to"].astype(np.int64), st["frm"].astype(np.int64), np.ascontiguousarray(st["inc"].numpy()), gcol,
        tree.mk_node.astype(np.int64))
    n_off = na - 1
    n_g = 3 * (n_off + seen.size)
    eps = 1e-6
    hgg_ref, gg_ref = np.zeros((n_g, n_g)), np.zeros(n_g)
    for t in range(t_len):
        base = points(tr[t], rot[t], off_n, mo[tree.mk])
        jf = np.zeros((npts, 3, 3 * nb))
        jg = np.zeros((npts, 3, n_g))
        for c in range(3 * nb):
            tr2, rot2 = tr[t].copy(), rot[t].copy()
            if c < 3:
                tr2[c] += eps
            else:
                a, k = divmod(c - 3, 3)
                rot2[a] = Rotation.from_rotvec(np.eye(3)[k] * eps).as_matrix() @ rot2[a]
            jf[:, :, c] = (points(tr2, rot2, off_n, mo[tree.mk]) - base) / eps
        for c in range(n_g):
            off2, mo2 = off_n.copy(), mo[tree.mk].copy()
            if c < 3 * n_off:
                off2[1 + c // 3, c % 3] += eps
            else:
                mo2[seen[(c - 3 * n_off) // 3], (c - 3 * n_off) % 3] += eps
            jg[:, :, c] = (points(tr[t], rot[t], off2, mo2) - base) / eps
        w = wpt[t][:, None, None]
        h_ref = np.einsum("pia,pib->ab", w * jf, jf)
        g_ref = np.einsum("pia,pi->a", w * jf, ept[t])
        for a in range(na):                                     # rotation priors: +I on a, -I on its parent
            sel = np.zeros((3, 3 * nb))
            sel[:, 3 * (1 + a):3 * (2 + a)] = np.eye(3)
            if a > 0:
                sel[:, 3 * (1 + npar[a]):3 * (2 + npar[a])] = -np.eye(3)
            h_ref += w_rot[t, a] * sel.T @ sel
            g_ref += w_rot[t, a] * sel.T @ rr[t, a]
        np.testing.assert_allclose(hff[t], h_ref, atol=2e-5 * np.abs(h_ref).max())
        np.testing.assert_allclose(gf[t], g_ref, atol=2e-5 * np.abs(g_ref).max())
        np.testing.assert_allclose(hfg[t], np.einsum("pia,pib->ab", w * jf, jg), atol=2e-5 * np.abs(hfg[t]).max())
        hgg_ref += np.einsum("pia,pib->ab", w * jg, jg)
        gg_ref += np.einsum("pia,pi->a", w * jg, ept[t])
    np.testing.assert_allclose(hgg, hgg_ref, atol=2e-5 * np.abs(hgg_ref).max())
    np.testing.assert_allclose(gg, gg_ref, atol=2e-5 * np.abs(gg_ref).max())


def test_gap_targets_slerp_local_rotations_across_undetermined_runs():
    from scipy.spatial.transform import Slerp

    _, _, _, _, rot, _ = _problem(t_len=40, seed=3)
    nodes = np.array([0, 3, 5], dtype=np.int64)
    dense = np.ones((3, 40), dtype=bool)
    dense[0, 5:12] = False     # an interior run of 7 frames
    dense[1, :4] = False       # the take's start: held at the first dense frame
    dense[1, 20:36] = False    # an interior run of 16, longer than max_len below
    dense[2, 30:] = False      # the take's end: held at the last dense frame
    tgt, use = P.gap_targets(rot, NPAR, nodes, dense, 10, np.zeros(40, dtype=np.int64))
    assert tgt.shape == (40, 3, 3, 3) and use.shape == (40, 3)
    for k, nd in enumerate(nodes):
        q = NPAR[nd]
        loc = rot[:, nd] if q < 0 else np.swapaxes(rot[:, q], -1, -2) @ rot[:, nd]
        want_use = ~dense[k].copy()
        if k == 1:
            want_use[20:36] = False  # 16 frames > max_len
        np.testing.assert_array_equal(use[:, k], want_use)
        np.testing.assert_allclose(tgt[dense[k], k], loc[dense[k]], atol=1e-12)
    # interior run: the slerp between the frames either side
    key = Rotation.from_matrix(np.stack([rot[4, 0], rot[12, 0]]))
    want = Slerp([4, 12], key)(np.arange(5, 12)).as_matrix()
    np.testing.assert_allclose(tgt[5:12, 0], want, atol=1e-9)
    loc3 = np.swapaxes(rot[:, 2], -1, -2) @ rot[:, 3]
    np.testing.assert_allclose(tgt[:4, 1], np.broadcast_to(loc3[4], (4, 3, 3)), atol=1e-12)
    loc5 = np.swapaxes(rot[:, 4], -1, -2) @ rot[:, 5]
    np.testing.assert_allclose(tgt[30:, 2], np.broadcast_to(loc5[29], (10, 3, 3)), atol=1e-12)


def test_gap_targets_do_not_reach_across_a_segment_boundary():
    _, _, _, _, rot, _ = _problem(t_len=40, seed=3)
    nodes = np.array([0], dtype=np.int64)
    dense = np.ones((1, 40), dtype=bool)
    dense[0, 15:25] = False                      # a run of 10 frames with a jump in its middle (frame 20)
    seg = (np.arange(40) >= 20).astype(np.int64)
    whole, use_w = P.gap_targets(rot, NPAR, nodes, dense, 30, np.zeros(40, dtype=np.int64))
    tgt, use = P.gap_targets(rot, NPAR, nodes, dense, 30, seg)
    assert use_w[15:25, 0].all() and use[15:25, 0].all()
    # each side is held at its own segment's last / first dense frame, not slerped towards the other side
    np.testing.assert_allclose(tgt[15:20, 0], np.broadcast_to(rot[14, 0], (5, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(tgt[20:25, 0], np.broadcast_to(rot[25, 0], (5, 3, 3)), atol=1e-12)
    assert np.abs(whole[15:25, 0] - tgt[15:25, 0]).max() > 1e-3
