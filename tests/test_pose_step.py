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
