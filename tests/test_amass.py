"""AMASS-style pose npz -> Motion: frame handling against the textbook SMPL formula, generic layout, rates, errors."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlu.body.smpl import SMPL_JOINT_NAMES, SMPLH_JOINT_NAMES, Y_UP_TO_Z_UP, load_smpl_body
from occlu.core.errors import InputError
from occlu.formats.amass import GENERIC_REST_JOINTS, generic_skeleton, load_amass
from smpl_synth import lbs_reference, make_model, smpl_reference, write_amass, write_npz

C = Y_UP_TO_Z_UP


def random_poses(rng, t_count: int, n_joints: int, scale: float = 0.4) -> np.ndarray:
    """Axis-angle poses whose root first turns SMPL's Y-up into AMASS's Z-up (as AMASS files do), then wobbles."""
    root = Rotation.from_rotvec(rng.normal(scale=0.3, size=(t_count, 3))) * Rotation.from_euler("x", 90, degrees=True)
    rest = rng.normal(scale=scale, size=(t_count, n_joints - 1, 3))
    return np.concatenate([root.as_rotvec()[:, None], rest], axis=1).reshape(t_count, -1)


@pytest.fixture(scope="module")
def smpl_model():
    return make_model(seed=3)


@pytest.fixture(scope="module")
def smplh_model():
    return make_model(seed=4, hands=True, num_betas=16)


def check_against_reference(motion, body, model, betas, poses, trans):
    want_v, want_j, want_r = smpl_reference(model, betas, poses, trans)
    np.testing.assert_allclose(lbs_reference(body, motion), want_v, atol=1e-6)
    g = motion.global_transforms()
    np.testing.assert_allclose(g[..., :3, 3], want_j, atol=1e-9)
    np.testing.assert_allclose(g[..., :3, :3], want_r @ C.T, atol=1e-9)


def test_smpl_round_trip_matches_textbook_formula(tmp_path, smpl_model):
    rng = np.random.default_rng(0)
    poses = random_poses(rng, 6, 24)
    trans = rng.normal(size=(6, 3))
    betas = rng.normal(size=10)
    model_path = write_npz(tmp_path / "model.npz", smpl_model)
    f = write_amass(tmp_path / "take.npz", poses, trans, betas, gender="male", fps=120)
    motion = load_amass(f, model=model_path)
    body = load_smpl_body(model_path, betas=betas, gender="male")
    assert motion.skeleton.names == SMPL_JOINT_NAMES and motion.fps == 120 and motion.num_frames == 6
    np.testing.assert_allclose(motion.skeleton.offsets, body.skeleton.offsets)
    check_against_reference(motion, body, smpl_model, betas, poses, trans)
    # body= given directly gives the same Motion
    again = load_amass(f, body=body)
    np.testing.assert_array_equal(again.rotations, motion.rotations)
    np.testing.assert_array_equal(again.root_translation, motion.root_translation)


def test_smplh_round_trip_with_16_betas_and_hands(tmp_path, smplh_model):
    rng = np.random.default_rng(1)
    poses = random_poses(rng, 4, 52)
    trans = rng.normal(size=(4, 3))
    betas = rng.normal(size=16)
    model_path = write_npz(tmp_path / "model.npz", smplh_model)
    f = write_amass(tmp_path / "take.npz", poses, trans, betas, gender="female", fps=60,
                    rate_key="mocap_frame_rate")
    motion = load_amass(f, model=model_path)
    assert motion.skeleton.names == SMPLH_JOINT_NAMES and motion.fps == 60
    body = load_smpl_body(model_path, betas=betas)
    check_against_reference(motion, body, smplh_model, betas, poses, trans)


def test_smplh_poses_on_smpl_body_match_by_name(tmp_path, smpl_model):
    """SMPL-H finger rotations have no joint on a 24-joint body; its hand joints stay at identity."""
    rng = np.random.default_rng(2)
    poses = random_poses(rng, 3, 52)
    trans = rng.normal(size=(3, 3))
    f = write_amass(tmp_path / "take.npz", poses, trans, np.zeros(16))
    body = load_smpl_body(write_npz(tmp_path / "model.npz", smpl_model))
    motion = load_amass(f, body=body)
    as_smpl = np.concatenate([poses[:, :66], np.zeros((3, 6))], axis=1)
    check_against_reference(motion, body, smpl_model, np.zeros(10), as_smpl, trans)


def test_generic_layout_without_model(tmp_path, smpl_model):
    rng = np.random.default_rng(3)
    for width, n_joints in ((72, 24), (156, 22), (165, 22)):
        poses = random_poses(rng, 5, width // 3)
        trans = rng.normal(size=(5, 3))
        motion = load_amass(write_amass(tmp_path / f"t{width}.npz", poses, trans, np.zeros(10)))
        assert motion.skeleton.names == SMPL_JOINT_NAMES[:n_joints]
        g = motion.global_transforms()
        np.testing.assert_allclose(g[:, 0, :3, 3], trans + GENERIC_REST_JOINTS["pelvis"], atol=1e-12)
        # world rotations do not depend on offsets: compare with the textbook chain (same SMPL kintree)
        ref_poses = poses[:, :66] if n_joints == 22 else poses
        if n_joints == 22:
            ref_poses = np.concatenate([ref_poses, np.zeros((5, 6))], axis=1)
        _, _, want_r = smpl_reference(smpl_model, np.zeros(10), ref_poses, trans)
        np.testing.assert_allclose(g[..., :3, :3], want_r[:, :n_joints] @ C.T, atol=1e-9)


def test_standing_amass_pose_is_upright(tmp_path):
    """An AMASS frame with root orientation Rx(90) and no other rotation stands along +Z."""
    poses = np.zeros((1, 72))
    poses[0, :3] = [np.pi / 2, 0, 0]
    motion = load_amass(write_amass(tmp_path / "stand.npz", poses, np.zeros((1, 3)), np.zeros(10)))
    np.testing.assert_allclose(motion.rotations[0, 0], np.eye(3), atol=1e-12)
    j = motion.joint_positions()[0]
    sk = motion.skeleton
    assert j[sk.index("head"), 2] > j[sk.index("pelvis"), 2] > j[sk.index("left_ankle"), 2]
    rest = generic_skeleton(24).rest_global()[:, :3, 3]
    np.testing.assert_allclose(j - j[0], rest - rest[0], atol=1e-12)  # identical to the Z-up rest layout
    assert rest[sk.index("left_ankle"), 2] == pytest.approx(0.07)


def test_resample_to_requested_fps(tmp_path):
    rng = np.random.default_rng(4)
    poses = random_poses(rng, 9, 24, scale=0.1)
    trans = rng.normal(size=(9, 3))
    f = write_amass(tmp_path / "t.npz", poses, trans, np.zeros(10), fps=120)
    full = load_amass(f)
    half = load_amass(f, fps=60)
    assert half.fps == 60 and half.num_frames == 5
    np.testing.assert_allclose(half.rotations, full.rotations[::2], atol=1e-9)
    np.testing.assert_allclose(half.root_translation, full.root_translation[::2], atol=1e-12)
    up = load_amass(f, fps=240)
    assert up.num_frames == 17
    np.testing.assert_allclose(up.root_translation[1], full.root_translation[:2].mean(axis=0), atol=1e-12)
    mid = Rotation.from_matrix(up.rotations[1, 3])
    err = (Rotation.from_matrix(full.rotations[0, 3]).inv() * mid).magnitude()
    half_angle = (Rotation.from_matrix(full.rotations[0, 3]).inv() * Rotation.from_matrix(full.rotations[1, 3]))
    assert err == pytest.approx(half_angle.magnitude() / 2, abs=1e-9)
    assert load_amass(f, fps=120).num_frames == 9


def good_arrays():
    return dict(poses=np.zeros((4, 72)), trans=np.zeros((4, 3)), betas=np.zeros(10), gender=np.array("male"),
                mocap_framerate=np.array(120.0))


@pytest.mark.parametrize("key,value", [
    ("poses", None), ("trans", None), ("mocap_framerate", None),
    ("poses", np.zeros((4, 70))), ("poses", np.full((4, 72), np.nan)), ("trans", np.zeros((3, 3))),
    ("mocap_framerate", np.array(-5.0)), ("gender", np.array("robot")), ("betas", np.array([np.inf])),
])
def test_malformed_npz_names_file_and_key(tmp_path, key, value):
    arrays = good_arrays()
    if value is None:
        del arrays[key]
    else:
        arrays[key] = value
    p = tmp_path / "broken_take.npz"
    np.savez(p, **arrays)
    with pytest.raises(InputError) as ei:
        load_amass(p)
    assert ei.value.field == key
    assert "broken_take.npz" in str(ei.value) and "\n" not in str(ei.value)


def test_bytes_gender_and_not_an_npz(tmp_path):
    arrays = good_arrays()
    arrays["gender"] = np.array(b"female")
    np.savez(tmp_path / "ok.npz", **arrays)
    assert load_amass(tmp_path / "ok.npz").num_frames == 4
    bad = tmp_path / "text.npz"
    bad.write_text("hello")
    with pytest.raises(InputError, match="text.npz"):
        load_amass(bad)
    with pytest.raises(InputError, match="not found"):
        load_amass(tmp_path / "missing.npz")
    with pytest.raises(InputError, match="fps"):
        load_amass(tmp_path / "ok.npz", fps=0)


def test_pose_body_agrees_with_the_reference_lbs(tmp_path, smpl_model):
    """occlu.body.posing.pose_body (the package's numba LBS) on an SMPL body agrees with the reference LBS."""
    posing = pytest.importorskip("occlu.body.posing")
    from dataclasses import replace

    rng = np.random.default_rng(6)
    poses = random_poses(rng, 4, 24)
    trans = rng.normal(size=(4, 3))
    body = load_smpl_body(write_npz(tmp_path / "model.npz", smpl_model), betas=rng.normal(size=10))
    motion = load_amass(write_amass(tmp_path / "t.npz", poses, trans, np.zeros(10)), body=body)
    plain = replace(body, posedirs=None)  # linear blend skinning alone
    verts, _ = posing.pose_body(plain, motion)
    np.testing.assert_allclose(verts, lbs_reference(plain, motion), atol=2e-5)
    verts, _ = posing.pose_body(body, motion)  # with the pose blend shapes
    np.testing.assert_allclose(verts, lbs_reference(body, motion), atol=2e-5)
    assert not np.allclose(verts, lbs_reference(plain, motion), atol=2e-5)  # the blend shapes do move vertices


def test_pose_body_applies_blend_shapes(tmp_path, smpl_model):
    """pose_body on an SMPL body (pose blend shapes + the numba LBS) equals the textbook SMPL formula."""
    pytest.importorskip("occlu.body.skinning")
    from occlu.body.posing import pose_body

    rng = np.random.default_rng(7)
    poses = random_poses(rng, 5, 24)
    trans = rng.normal(size=(5, 3))
    betas = rng.normal(size=10)
    model_path = write_npz(tmp_path / "model.npz", smpl_model)
    motion = load_amass(write_amass(tmp_path / "t.npz", poses, trans, betas), model=model_path)
    body = load_smpl_body(model_path, betas=betas)
    verts, g = pose_body(body, motion)
    want_v, want_j, _ = smpl_reference(smpl_model, betas, poses, trans)
    np.testing.assert_allclose(verts, want_v, atol=2e-5)
    np.testing.assert_allclose(g[..., :3, 3], want_j, atol=1e-9)
