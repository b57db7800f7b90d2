"""A skeleton without the network: the first pose from the labels the marker layouts name
(:mod:`solver.capture.initpose`), the kinematic fit from it, and `mocap-solve` writing a BVH for a Plug-in Gait
take."""
from __future__ import annotations

import numpy as np
import pytest

from occlu.markers.layout import load_layout, rest_landmarks
from solver.capture.initpose import initial_pose, labels_give_a_skeleton
from test_solve_cli import model_path, run, skel, write_test_c3d  # noqa: F401  (fixtures)

PIG = [r.name for r in load_layout("plugin-gait39").rules]


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rigid_take(t=40):
    """The Plug-in Gait markers on the default body at rest, turning about Z and walking: every bone moves with
    the same rigid motion, so the pose is known exactly (all rotations R_t, joints R_t rest + c_t)."""
    lm = rest_landmarks(PIG)
    rest = lm.positions
    ang = np.linspace(0.0, 1.5, t)
    rot = np.stack([_rot_z(a) for a in ang])
    shift = np.stack([np.linspace(0, 0.8, t), np.linspace(0, -0.3, t), np.zeros(t)], axis=1)
    obs = np.einsum("tij,mj->tmi", rot, rest) + shift[:, None]
    rest_j = lm.joint_positions
    joints = np.einsum("tij,mj->tmi", rot, rest_j) + shift[:, None]
    return obs, rot, joints


def test_labels_that_name_layout_landmarks_give_a_skeleton():
    assert labels_give_a_skeleton(PIG)
    assert labels_give_a_skeleton([n.lower() for n in PIG])          # names compare case-insensitively
    assert not labels_give_a_skeleton([f"Q{i}" for i in range(40)])
    assert not labels_give_a_skeleton([n for n in PIG if n[1:] not in ("ASI", "PSI")])   # no pelvis markers


def test_rigid_motion_of_the_rest_body_is_recovered_exactly():
    obs, rot, joints = _rigid_take()
    vis = np.ones(obs.shape[:2], bool)
    vis[10:25, PIG.index("CLAV")] = False        # a trunk bone down to 2 markers + its joint for a while
    vis[5:30, PIG.index("LWRB")] = False
    ip = initial_pose(np.where(vis[..., None], obs, np.nan), vis, PIG)
    assert ip is not None
    marked = sorted(set(ip.marker_bones[ip.marker_bones >= 0].tolist()))
    np.testing.assert_allclose(ip.rotations[:, marked], np.broadcast_to(rot[:, None], (len(rot), len(marked), 3, 3)),
                               atol=1e-6)
    np.testing.assert_allclose(ip.joints, joints, atol=1e-6)     # every joint, marked or not
    names = ip.joint_names
    assert ip.marker_bones[PIG.index("LASI")] == names.index("Hips")


def test_too_few_known_labels_give_no_pose():
    obs, _, _ = _rigid_take(t=5)
    vis = np.ones(obs.shape[:2], bool)
    assert initial_pose(obs, vis, [f"Q{i}" for i in range(len(PIG))]) is None


def test_plug_in_gait_take_gets_a_bvh_without_the_network(tmp_path, model_path):  # noqa: F811
    obs, _, _ = _rigid_take(t=60)
    obs = obs + np.array([0.0, 0.0, 0.02]) * np.sin(np.arange(60) / 6.0)[:, None, None]   # some bobbing
    gaps = np.zeros(obs.shape[:2], bool)
    gaps[20:32, PIG.index("LKNE")] = True
    path = tmp_path / "pig.c3d"
    write_test_c3d(path, PIG, obs, gaps, analog=False)
    out = tmp_path / "o.bvh"
    r = run([path, out, "--npz", tmp_path / "o.npz", "--model", model_path])
    assert r.exit_code == 0, r.output
    assert out.exists() and "network prior: not used" in r.output and "skeleton: kinematic" in r.output
    z = np.load(tmp_path / "o.npz")
    assert str(z["skeleton"]) == "kinematic" and np.isfinite(z["joints"]).all()
    k = PIG.index("LKNE")
    assert (z["fill_method"][20:32, k] != "").all()
    err = np.linalg.norm(z["markers"][20:32, k] - obs[20:32, k], axis=-1)    # the file is Z-up, as written
    assert err.max() < 0.01, err.max()


def test_real_plug_in_gait_trials_fit_without_the_network(shared_data):
    from occlu.formats import load_capture
    from solver.capture.take import solve_take, summarise_take

    for name, limit in (("Static_trial.c3d", 2.0), ("Movement_trial.c3d", 5.0)):
        path = shared_data / "c3d" / "pycgm" / name
        if not path.exists():
            pytest.skip(f"{path} not found")
        cap = load_capture(path)
        sol = solve_take(cap, fill_method="auto")
        s = summarise_take(sol)
        assert sol.skeleton_source == "kinematic" and not s["network_prior"]
        assert s["residual_mm_mean"] < limit, (name, s["residual_mm_mean"])
        e = np.linalg.norm(sol.predicted[:, :cap.n_markers] - cap.positions, axis=-1)
        frame_mean = np.nanmean(np.where(cap.visible, e, np.nan), axis=1)
        assert np.nanmax(frame_mean) < 0.02, (name, np.nanmax(frame_mean))   # no frame where the fit lost track
