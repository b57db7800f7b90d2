"""Subject calibration and the kinematic fit (solver/capture/kinematic.py): synthetic takes with a known skeleton,
known marker offsets and a perturbed "network" initialisation, plus one real capture (squat.c3d) when the shared
data is present."""
from __future__ import annotations

import importlib
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from solver.capture import kinematic as K

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SQUAT = DATA / "c3d" / "nimblephysics" / "squat.c3d"

# a small skeleton: pelvis, a spine chain with a head, two arms, two legs with a zero-length hip joint without
# markers (as the CMU LHipJoint), toes without markers (passive)
NAMES = ["Hips", "Spine", "Chest", "Head", "LArm", "LForeArm", "LHand", "RArm", "RForeArm", "LHipJoint",
         "LUpLeg", "LLeg", "LFoot", "LToe", "RUpLeg", "RLeg"]
PARENTS = np.array([-1, 0, 1, 2, 2, 4, 5, 2, 7, 0, 9, 10, 11, 12, 0, 14])
OFFSETS = np.array([
    [0, 0, 0], [0, 0.02, 0.15], [0, 0, 0.2], [0, 0, 0.2], [0.18, 0, 0.15], [0.28, 0, 0], [0.25, 0, 0],
    [-0.18, 0, 0.15], [-0.28, 0, 0], [0, 0, 0], [0.1, 0, -0.05], [0, 0, -0.42], [0, 0, -0.4], [0, 0.12, -0.05],
    [-0.1, 0, -0.05], [0, 0, -0.42]], dtype=np.float64)
MARKED = [0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 11, 12, 14, 15]  # not LHipJoint (9), not LToe (13)
FPS = 120.0


def _rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    return K._expmap(torch.as_tensor(w, dtype=torch.float64)).numpy()  # noqa: SLF001 (own module under test)


def _take(t_len: int = 240, seed: int = 0, noise: float = 0.0005):
    """Ground truth of a synthetic take: translation, global rotations, joints, markers, marker bones/offsets."""
    rng = np.random.default_rng(seed)
    j = len(PARENTS)
    tt = np.arange(t_len) / FPS
    amp = rng.uniform(0.2, 0.8, (j, 3))
    freq = rng.uniform(0.3, 1.2, (j, 3))
    phase = rng.uniform(0, 2 * np.pi, (j, 3))
    loc_w = amp[None] * np.sin(2 * np.pi * freq[None] * tt[:, None, None] + phase[None])
    loc_w[:, 9] = 0.05  # the hip joint barely moves (CMU-like)
    loc = _rotvec_to_matrix(loc_w)
    rot = np.empty_like(loc)
    for k in range(j):
        rot[:, k] = loc[:, k] if PARENTS[k] < 0 else rot[:, PARENTS[k]] @ loc[:, k]
    tr = np.stack([0.5 * np.sin(0.5 * tt), 0.3 * tt, 1.0 + 0.05 * np.sin(2 * tt)], -1)
    joints = K.forward_kinematics(tr, rot, OFFSETS, PARENTS)
    bones = np.repeat(MARKED, 3)
    dirs = rng.normal(size=(len(bones), 3))
    mo = 0.06 * dirs / np.linalg.norm(dirs, axis=-1, keepdims=True) + 0.5 * np.concatenate(
        [OFFSETS[np.flatnonzero(PARENTS == b)[:1]] if (PARENTS == b).any() else np.zeros((1, 3))
         for b in bones]) * rng.uniform(0.2, 0.9, (len(bones), 1))
    markers = K.marker_positions(joints, rot, bones, mo)
    observed = markers + rng.normal(scale=noise, size=markers.shape)
    return dict(tr=tr, rot=rot, joints=joints, markers=markers, observed=observed, bones=bones, mo=mo, rng=rng)


def _network(take, seed: int = 1, deg: float = 8.0, joint_cm: float = 2.0, scale: float = 1.08):
    """A poor initialisation, shaped like a per-frame network's errors: local rotations off by ~deg degrees,
    slowly varying (real network errors are low-frequency, ~1 degree frame to frame; they add up along the chain),
    the zero-length hip joint nearly right (as the network's), joints off by ~joint_cm, bones 8 % too long, markers
    off by ~2 cm."""
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(seed)
    t_len, j = take["rot"].shape[:2]
    w = gaussian_filter1d(rng.normal(size=(t_len, j, 3)), 12.0, axis=0, mode="wrap")
    w *= np.radians(deg) / np.sqrt((w ** 2).sum(-1).mean())
    w += rng.normal(scale=np.radians(0.5), size=w.shape)
    w[:, 9] *= 0.1
    err = _rotvec_to_matrix(w)
    loc = np.empty_like(take["rot"])
    for k in range(j):
        p = PARENTS[k]
        loc[:, k] = take["rot"][:, k] if p < 0 else np.swapaxes(take["rot"][:, p], -1, -2) @ take["rot"][:, k]
    rot = np.empty_like(loc)
    for k in range(j):
        lk = loc[:, k] @ err[:, k]
        rot[:, k] = lk if PARENTS[k] < 0 else rot[:, PARENTS[k]] @ lk
    joints = K.forward_kinematics(take["tr"], rot, OFFSETS * scale, PARENTS)
    joints = joints + gaussian_filter1d(rng.normal(size=joints.shape), 12.0, axis=0, mode="wrap") * joint_cm / 100 * 3
    markers = take["markers"] + rng.normal(scale=0.02, size=take["markers"].shape)
    return joints, rot, markers


def _hide(visible: np.ndarray, rng, fraction: float = 0.1) -> np.ndarray:
    """Runs of 10-60 frames of single markers until ``fraction`` of the visible samples are hidden."""
    hidden = np.zeros_like(visible)
    t_len, m = visible.shape
    while hidden.sum() < fraction * visible.sum():
        c = int(rng.integers(m))
        n = int(rng.integers(10, 61))
        s = int(rng.integers(0, max(1, t_len - n)))
        hidden[s:s + n, c] |= visible[s:s + n, c]
    return hidden


@pytest.fixture(scope="module")
def solved():
    take = _take()
    vis = np.ones(take["observed"].shape[:2], bool)
    hidden = _hide(vis, take["rng"])
    obs = take["observed"].copy()
    vis_h = vis & ~hidden
    obs[~vis_h] = np.nan
    pj, pr, pm = _network(take)
    fit = K.solve_kinematic(obs, vis_h, take["bones"], PARENTS, pj, pr, init_markers=pm, fps=FPS)
    return take, fit, hidden, vis_h, (pj, pr, pm)


# ------------------------------------------------------------------------------------------------ helpers

def test_marker_bone_indices_maps_names_case_insensitively_and_marks_unknown():
    out = K.marker_bone_indices({"lfhd": "Head", "LELB": "larm", "XTRA": "Hips"}, ["LFHD", "LELB", "NOPE"], NAMES)
    assert out.tolist() == [3, 4, -1]
    with pytest.raises(ValueError, match="not a joint"):
        K.marker_bone_indices({"LFHD": "Skull"}, ["LFHD"], NAMES)


def test_forward_kinematics_numpy_and_torch_agree_with_a_hand_computed_chain():
    rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    rot = np.stack([np.eye(3), rz90, np.eye(3)])[None]
    off = np.array([[0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    par = np.array([-1, 0, 1])
    p = K.forward_kinematics(np.array([[0.0, 0, 1]]), rot, off, par)
    np.testing.assert_allclose(p[0], [[0, 0, 1], [1, 0, 1], [1, 1, 1]], atol=1e-12)
    pt = K.forward_kinematics(torch.tensor([[0.0, 0, 1]], dtype=torch.float64), torch.as_tensor(rot), off, par)
    np.testing.assert_allclose(pt.numpy(), p)
    x = K.marker_positions(p, rot, np.array([1, -1]), np.array([[0.0, 0.1, 0], [0, 0, 0]]))
    np.testing.assert_allclose(x[0, 0], [0.9, 0, 1], atol=1e-12)
    assert np.isnan(x[0, 1]).all()
    with pytest.raises(ValueError, match="parent"):
        K.forward_kinematics(np.zeros((1, 3)), rot, off, np.array([-1, 2, 0]))


def test_bone_offsets_from_poses_recovers_the_offsets_of_consistent_poses():
    take = _take(t_len=30)
    np.testing.assert_allclose(K.bone_offsets_from_poses(take["joints"], take["rot"], PARENTS), OFFSETS, atol=1e-9)


def test_rigidity_assigns_unknown_markers_to_their_bone():
    take = _take(t_len=200)
    bones = take["bones"].copy()
    unknown = [0, 10, 20, 35]
    bones[unknown] = -1
    vis = np.ones(take["observed"].shape[:2], bool)
    got, spread = K.assign_bones_by_rigidity(take["observed"], vis, take["joints"], take["rot"], bones)
    assert got[unknown].tolist() == take["bones"][unknown].tolist()
    assert (got >= 0).all() and spread.shape == (len(bones), len(PARENTS))


def test_calibration_assigns_unknown_markers_in_the_fitted_frames():
    take = _take(t_len=160, seed=11)
    bones = take["bones"].copy()
    unknown = [1, 13, 22, 31, 40]
    bones[unknown] = -1
    pj, pr, pm = _network(take, seed=12)
    vis = np.ones(take["observed"].shape[:2], bool)
    cal = K.calibrate(take["observed"], vis, bones, PARENTS, pj, pr, init_markers=pm)
    assert sorted(cal.info["assigned_by_rigidity"]) == unknown
    np.testing.assert_array_equal(cal.marker_bones, take["bones"])


# ------------------------------------------------------------------------------------------------ the fit

def test_fit_matches_visible_markers_and_fills_hidden_runs(solved):
    take, fit, hidden, vis_h, _ = solved
    assert fit.markers.shape == take["markers"].shape
    assert fit.joints.shape == take["joints"].shape and fit.rotations.shape == take["rot"].shape
    assert np.isfinite(fit.markers).all()
    assert fit.residuals["mean_mm"] < 1.5, fit.residuals["mean_mm"]  # noise: 0.5 mm per axis
    err = np.linalg.norm(fit.markers - take["markers"], axis=-1)[hidden] * 1000
    assert err.mean() < 3.0 and np.percentile(err, 95) < 10.0, (err.mean(), np.percentile(err, 95))
    per = fit.residuals["per_marker"]
    assert per["mean"].shape == (take["markers"].shape[1],) and (per["count"] == vis_h.sum(0)).all()
    # the gap predictions equal the skeleton's on visible samples and are as good on the hidden runs here
    np.testing.assert_array_equal(fit.gap_markers[vis_h], fit.markers[vis_h])
    gerr = np.linalg.norm(fit.gap_markers - take["markers"], axis=-1)[hidden] * 1000
    assert gerr.mean() < 3.0, gerr.mean()
    for key in ("iterations", "fit_seconds", "frames_per_second", "calibration_seconds", "cost"):
        assert key in fit.info
    assert fit.info["cost"][-1] < fit.info["cost"][0]



def test_a_fit_started_from_the_holed_fit_matches_a_cold_fit_to_every_sample(solved):
    # solve_take's second fit: every measured sample, the same calibration, started from the fit to the holed take
    take, fit, hidden, vis_h, (pj, pr, _) = solved
    vis = vis_h | hidden
    obs = take["observed"].copy()
    cold = K.fit_take(obs, vis, PARENTS, pj, pr, fit.calibration, fps=FPS)
    warm = K.fit_take(obs, vis, PARENTS, pj, pr, fit.calibration, fps=FPS, warm=fit)
    assert warm.info["iterations"] == K.KinematicConfig().warm_iterations < cold.info["iterations"]
    d = np.linalg.norm(warm.markers - cold.markers, axis=-1) * 1000
    assert d.mean() < 0.5 and d.max() < 5.0, (d.mean(), d.max())
    # the samples the holed fit did not see now pull: the warm fit is closer to them than the holed fit was
    e_h = np.linalg.norm(fit.markers - take["markers"], axis=-1)[hidden].mean()
    e_w = np.linalg.norm(warm.markers - take["markers"], axis=-1)[hidden].mean()
    assert e_w < 0.8 * e_h, (e_w, e_h)
    assert abs(warm.residuals["mean_mm"] - cold.residuals["mean_mm"]) < 0.1
    with pytest.raises(ValueError, match="same take"):
        K.fit_take(obs[:-1], vis[:-1], PARENTS, pj[:-1], pr[:-1], fit.calibration, fps=FPS, warm=fit)

def test_calibration_recovers_the_subjects_skeleton(solved):
    take, fit, _, _, (pj, _, _) = solved
    cal = fit.calibration
    assert cal.offsets.shape == OFFSETS.shape and cal.marker_offsets.shape == take["mo"].shape
    np.testing.assert_array_equal(cal.marker_bones, take["bones"])
    # bone lengths (frame-independent) of the bones the motion identifies: not the zero-length hip joint (its
    # centre is a convention) nor the toe (no markers: it keeps the network's 8 % too long bone)
    check = [1, 2, 3, 4, 5, 6, 7, 8, 10, 11, 12, 14, 15]
    bl = np.abs(np.linalg.norm(cal.offsets, axis=-1) - np.linalg.norm(OFFSETS, axis=-1))[check] * 1000
    net = np.abs(np.linalg.norm(K.bone_offsets_from_poses(pj, _network(take)[1], PARENTS), axis=-1)
                 - np.linalg.norm(OFFSETS, axis=-1))[check] * 1000
    assert np.median(bl) < 3.0 and bl.max() < 8.0, bl
    assert np.median(net) > 10.0  # the initialisation was wrong by more than that
    # joint centres (functional: found from the motion) within a few mm, far better than the initialisation
    marked = [1, 2, 3, 4, 5, 6, 7, 8, 10, 11, 12, 14, 15]
    jerr = np.linalg.norm(fit.joints - take["joints"], axis=-1).mean(0)[marked] * 1000
    jnet = np.linalg.norm(pj - take["joints"], axis=-1).mean(0)[marked] * 1000
    assert np.median(jerr) < 3.0 and jerr.max() < 8.0, jerr
    assert (jerr < jnet / 3).all()


def test_joints_without_markers_follow_the_initialisation(solved):
    take, fit, _, _, (pj, pr, _) = solved
    # the passive toe keeps the initialisation's local rotation exactly
    loc_fit = np.swapaxes(fit.rotations[:, 12], -1, -2) @ fit.rotations[:, 13]
    loc_init = np.swapaxes(pr[:, 12], -1, -2) @ pr[:, 13]
    np.testing.assert_allclose(loc_fit, loc_init, atol=1e-6)
    # its bone is the initialisation's bone vector
    np.testing.assert_allclose(fit.calibration.offsets[13], K.bone_offsets_from_poses(pj, pr, PARENTS)[13],
                               atol=1e-9)
    # rotations stay rotations
    rtr = fit.rotations @ np.swapaxes(fit.rotations, -1, -2)
    np.testing.assert_allclose(rtr, np.broadcast_to(np.eye(3), rtr.shape), atol=1e-8)


def test_shifted_markers_lose_their_pull():
    take = _take(t_len=160, seed=3)
    obs = take["observed"].copy()
    vis = np.ones(obs.shape[:2], bool)
    bad = [9, 30]  # one chest marker, one thigh marker: shifted by 8 cm for 50 frames
    obs[40:90, bad] += np.array([0.08, 0.0, 0.0])
    pj, pr, pm = _network(take, seed=4)
    fit = K.solve_kinematic(obs, vis, take["bones"], PARENTS, pj, pr, init_markers=pm, fps=FPS)
    err = np.linalg.norm(fit.markers - take["markers"], axis=-1) * 1000
    # the shifted samples are predicted where the marker really is, and the other markers are not dragged
    assert err[40:90, bad].mean() < 5.0, err[40:90, bad].mean()
    good = np.ones(obs.shape[1], bool)
    good[bad] = False
    assert err[40:90][:, good].mean() < 2.0
    per = fit.residuals["per_marker"]
    assert (per["outlier_fraction"][bad] > 0.25).all() and (per["outlier_fraction"][good] == 0).all()


def test_never_visible_marker_comes_from_the_initialisation_and_unassigned_ones_are_nan():
    take = _take(t_len=120, seed=5)
    obs = take["observed"].copy()
    vis = np.ones(obs.shape[:2], bool)
    vis[:, 4] = False  # never seen: placed with the network's markers
    obs[:, 4] = np.nan
    pj, pr, pm = _network(take, seed=6)
    pm = take["markers"] + 0.003  # a decent network guess for the absent marker
    bones = take["bones"].copy()
    vis[:, 7] = False
    obs[:, 7] = np.nan
    bones[7] = -1  # unknown and never seen: no bone, no prediction
    fit = K.solve_kinematic(obs, vis, bones, PARENTS, pj, pr, init_markers=pm, fps=FPS)
    e4 = np.linalg.norm(fit.markers[:, 4] - take["markers"][:, 4], axis=-1) * 1000
    assert e4.mean() < 15.0, e4.mean()
    assert np.isnan(fit.markers[:, 7]).all() and fit.calibration.marker_bones[7] == -1
    assert np.isfinite(np.delete(fit.markers, 7, axis=1)).all()


def test_static_trial_and_frames_without_markers():
    take = _take(t_len=120, seed=7)
    static = _take(t_len=40, seed=7)  # the same subject (same offsets and marker offsets, same seed)
    sj, sr, _ = _network(static, seed=8)
    st = K.StaticTrial(static["observed"], np.ones(static["observed"].shape[:2], bool), sj, sr)
    obs = take["observed"].copy()
    vis = np.ones(obs.shape[:2], bool)
    vis[50:55] = False  # frames with no marker at all: the fit follows the network there
    obs[50:55] = np.nan
    pj, pr, pm = _network(take, seed=9)
    fit = K.solve_kinematic(obs, vis, take["bones"], PARENTS, pj, pr, init_markers=pm, fps=FPS, static=st)
    assert fit.calibration.info["static_frames"] > 0
    assert np.isfinite(fit.joints).all() and np.isfinite(fit.markers).all()
    assert fit.residuals["mean_mm"] < 1.5
    err = np.linalg.norm(fit.joints[50:55] - take["joints"][50:55], axis=-1).mean() * 1000
    assert err < 40.0, err


def test_bridge_gaps_carries_slow_skin_offsets_across_gaps():
    t_len = 200
    tt = np.arange(t_len)[:, None]
    truth = np.stack([np.sin(tt / 30.0), np.cos(tt / 40.0), 0.01 * tt], -1).repeat(3, 1)  # (T, 3, 3)
    skin = 0.01 * np.stack([np.sin(tt / 80.0), np.zeros_like(tt * 1.0), np.cos(tt / 90.0)], -1)  # slow, ~1 cm
    pred = truth - skin  # a skeleton prediction that misses the skin offset
    vis = np.ones((t_len, 3), bool)
    vis[50:100, 0] = False  # interior gap
    vis[:30, 1] = False  # gap at the take's start
    vis[:, 2] = False  # never visible: left as predicted
    obs = np.where(vis[..., None], truth, np.nan)
    obs[120, 0] += 0.3  # an outlier right at a gap edge is not carried
    vis[121:130, 0] = False
    obs[121:130, 0] = np.nan
    out = K.bridge_gaps(pred, obs, vis)
    np.testing.assert_array_equal(out[vis], pred[vis])
    np.testing.assert_array_equal(out[:, 2], pred[:, 2])
    assert np.abs(out[50:100, 0] - truth[50:100, 0]).max() < 0.001  # 1 mm, vs ~10 mm for pred
    assert np.abs(pred[50:100, 0] - truth[50:100, 0]).max() > 0.005
    assert np.abs(out[:30, 1] - truth[:30, 1]).max() < 0.003
    assert np.abs(out[121:130, 0] - truth[121:130, 0]).max() < 0.012  # bridged from one good edge only


def test_degenerate_inputs_a_single_rigid_body_and_a_take_without_markers():
    t_len = 60
    tt = np.arange(t_len)[:, None, None] / FPS
    rot = _rotvec_to_matrix(0.5 * np.sin(2 * np.pi * tt * np.array([0.5, 0.8, 1.1])))  # (T, 1, 3, 3)
    tr = 0.3 * np.sin(2 * np.pi * tt[:, 0] * np.array([0.3, 0.4, 0.2]))
    mo = np.random.default_rng(0).normal(scale=0.1, size=(4, 3))
    x = K.marker_positions(tr[:, None], rot, np.zeros(4, int), mo)
    # one rigid body, bones unknown (assigned by rigidity), a poor initial rotation
    init = _rotvec_to_matrix(np.full((t_len, 1, 3), 0.1)) @ rot
    fit = K.solve_kinematic(x, None, np.full(4, -1), [-1], tr[:, None] + 0.01, init, fps=FPS)
    assert fit.residuals["mean_mm"] < 0.5 and (fit.calibration.marker_bones == 0).all()
    # nothing ever visible: the pose is the initialisation's, the markers cannot be placed
    fit = K.solve_kinematic(x * np.nan, None, np.zeros(4, int), [-1], tr[:, None], rot, fps=FPS)
    assert np.isnan(fit.markers).all() and np.isnan(fit.residuals["mean_mm"])
    np.testing.assert_allclose(fit.joints, tr[:, None], atol=1e-6)


def test_input_errors_are_reported():
    take = _take(t_len=20, seed=2)
    pj, pr, _ = _network(take)
    vis = np.ones(take["observed"].shape[:2], bool)
    with pytest.raises(ValueError, match="observed"):
        K.calibrate(take["observed"][:, :, :2], vis, take["bones"], PARENTS, pj, pr)
    with pytest.raises(ValueError, match="marker_bones"):
        K.calibrate(take["observed"], vis, take["bones"][:-1], PARENTS, pj, pr)
    with pytest.raises(ValueError, match="init_joints"):
        K.calibrate(take["observed"], vis, take["bones"], PARENTS, pj[:-1], pr)


# ------------------------------------------------------------------------------------------------ a real capture

def _find(name: str, modules: list[str]):
    for mod in modules:
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        if hasattr(m, name):
            return getattr(m, name)
    raise AssertionError(f"{name} not found in any of {modules}")


@pytest.mark.skipif(not SQUAT.exists(), reason=f"real capture not available ({SQUAT} is absent: the shared "
                                               "data folder ../shared/data is not checked out next to the repo)")
def test_real_squat_capture_with_network_init():
    load_capture = _find("load_capture", ["occlu.formats", "occlu.formats.capture"])
    match_markers = _find("match_markers", ["solver.capture.matching", "solver.capture", "solver.pipeline"])
    solve_capture = _find("solve_capture", ["solver.capture.solve", "solver.capture", "solver.pipeline"])
    default_model_path = _find("default_model_path", ["solver.capture.solve", "solver.capture", "solver.pipeline"])
    hide_runs = _find("hide_runs", ["solver.capture.holdout", "benchmarks.holdout"])
    load_layout = _find("load_layout", ["occlu.markers", "occlu.markers.layout"])
    load_checkpoint = _find("load_checkpoint", ["solver.checkpoint"])
    from dataclasses import replace

    model, ck = load_checkpoint(default_model_path(), "cpu")
    cap = load_capture(SQUAT)
    match = match_markers(cap, ck["marker_names"])
    cols = match.column[match.column >= 0]
    hidden = hide_runs(cap.visible, cols, 0.1, np.random.default_rng(0))
    pos = cap.positions.copy()
    pos[hidden] = np.nan
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the network is small: one thread is as fast and not slowed by a busy machine
    try:
        solved = solve_capture(model, ck, replace(cap, positions=pos, visible=cap.visible & ~hidden), match)
    finally:
        torch.set_num_threads(threads)
    bone_of = {r.name: r.bone for r in load_layout("production56").rules}
    bones = K.marker_bone_indices(bone_of, ck["marker_names"], ck["joint_names"])
    t0 = time.perf_counter()
    fit = K.solve_kinematic(solved.observed, solved.visible, bones, ck["joint_parents"], solved.joints,
                            solved.joint_rotations, init_markers=solved.markers, fps=solved.fps)
    seconds = time.perf_counter() - t0
    errs = []
    for i, c in enumerate(match.column):
        if c >= 0 and hidden[:, c].any():
            rows = hidden[:, c]
            errs.append(np.linalg.norm(fit.gap_markers[rows, i] - cap.positions[rows, c], axis=-1))
    hold = np.concatenate(errs) * 1000
    assert fit.residuals["mean_mm"] <= 10.0, fit.residuals["mean_mm"]
    assert hold.mean() <= 15.0, (hold.mean(), np.median(hold), np.percentile(hold, 95))
    assert np.isfinite(fit.markers[:, match.column >= 0]).all()
    assert seconds < 60.0  # generous: the fit itself takes ~2-3 s on an idle 2-core machine
