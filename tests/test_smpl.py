"""SMPL/SMPL-H body from a (synthetic) model file: reading npz and chumpy pkl, frame conversion, blend shapes."""
from __future__ import annotations

import pickle

import numpy as np
import pytest

from occlu.body.smpl import (SMPL_JOINT_NAMES, SMPLH_JOINT_NAMES, Y_UP_TO_Z_UP, load_smpl_body, load_smpl_model,
                             pose_feature, pose_offsets)
from occlu.core.errors import InputError
from smpl_synth import lbs_reference, make_model, write_chumpy_pkl, write_npz

C = Y_UP_TO_Z_UP


@pytest.fixture(scope="module")
def model():
    return make_model(seed=1)


@pytest.fixture()
def npz_path(tmp_path, model):
    return write_npz(tmp_path / "model.npz", model)


def test_npz_body_shapes_and_skeleton(npz_path, model):
    body = load_smpl_body(npz_path, betas=np.linspace(-1, 1, 10), gender="neutral")
    n_v, n_j = model["v_template"].shape[0], 24
    assert body.rest_vertices.shape == (n_v, 3) and body.rest_vertices.dtype == np.float32
    assert body.faces.shape == model["f"].shape and body.faces.dtype == np.int32
    assert body.skeleton.names == SMPL_JOINT_NAMES
    expected_parents = [-1 if p >= n_j else p for p in model["kintree_table"][0]]
    assert body.skeleton.parents.tolist() == expected_parents
    # the synthetic weights have 3 non-zero bones per vertex -> K = 3, same bones, same weights
    assert body.skin_indices.shape == (n_v, 3)
    np.testing.assert_allclose(body.skin_weights.sum(axis=1), 1.0, atol=1e-6)
    dense = np.zeros((n_v, n_j))
    np.add.at(dense, (np.arange(n_v)[:, None], body.skin_indices), body.skin_weights)
    np.testing.assert_allclose(dense, model["weights"], atol=1e-6)
    assert body.posedirs.shape == (n_v * 3, 9 * (n_j - 1))
    assert body.source.startswith("smpl:") and body.shape["gender"] == "neutral"


def test_rest_pose_applies_betas_and_regresses_joints(npz_path, model):
    betas = np.array([0.5, -1.0, 2.0])  # fewer than the model's 10: the rest are zero
    body = load_smpl_body(npz_path, betas=betas)
    b = np.zeros(10)
    b[:3] = betas
    v_shaped = model["v_template"] + model["shapedirs"] @ b
    lift = -(v_shaped @ C.T)[:, 2].min()
    np.testing.assert_allclose(body.rest_vertices, v_shaped @ C.T + [0, 0, lift], atol=1e-6)
    joints = body.skeleton.rest_global()[:, :3, 3]
    np.testing.assert_allclose(joints, (model["J_regressor"] @ v_shaped) @ C.T + [0, 0, lift], atol=1e-9)
    assert np.allclose(body.skeleton.rest_rotations_or_identity(), np.eye(3))
    # identity pose reproduces the rest mesh (the Body contract)
    from occlu.core.skeleton import Motion
    m = Motion(body.skeleton, np.eye(3)[None, None].repeat(24, 1), joints[:1], fps=30.0)
    np.testing.assert_allclose(lbs_reference(body, m)[0], body.rest_vertices, atol=1e-6)


def test_synthetic_body_stands_up_along_z(npz_path):
    body = load_smpl_body(npz_path)
    sk = body.skeleton
    j = sk.rest_global()[:, :3, 3]
    z = {n: j[sk.index(n), 2] for n in ("head", "neck", "pelvis", "left_knee", "left_ankle")}
    assert z["head"] > z["neck"] > z["pelvis"] > z["left_knee"] > z["left_ankle"] > 0
    assert body.rest_vertices[:, 2].min() == pytest.approx(0.0, abs=1e-7)  # feet on the floor
    assert j[sk.index("left_hip"), 0] > 0 > j[sk.index("right_hip"), 0]  # subject's left at +X
    assert j[sk.index("left_foot"), 1] < j[sk.index("left_ankle"), 1]  # toes forward = facing -Y


def test_pkl_without_chumpy_matches_npz(tmp_path, model):
    pkl = write_chumpy_pkl(tmp_path / "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl", model)
    import sys
    assert "chumpy" not in sys.modules  # the fake module was only registered while pickling
    raw = load_smpl_model(pkl)
    for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "f"):
        np.testing.assert_array_equal(raw[key], model[key])
    a = load_smpl_body(pkl, betas=[1.0, 0.5])
    b = load_smpl_body(write_npz(tmp_path / "m.npz", model), betas=[1.0, 0.5])
    np.testing.assert_array_equal(a.rest_vertices, b.rest_vertices)
    np.testing.assert_array_equal(a.posedirs, b.posedirs)
    np.testing.assert_array_equal(a.skin_indices, b.skin_indices)


def test_pkl_chumpy_expression_is_a_clear_error(tmp_path, model):
    pkl = write_chumpy_pkl(tmp_path / "expr.pkl", model, expression_key="posedirs")
    with pytest.raises(InputError, match="chumpy") as ei:
        load_smpl_body(pkl)
    assert ei.value.field == "posedirs" and "expr.pkl" in str(ei.value)


def test_posedirs_reexpressed_for_our_frame(npz_path, model):
    body = load_smpl_body(npz_path)
    rng = np.random.default_rng(5)
    from scipy.spatial.transform import Rotation
    local_ours = Rotation.from_rotvec(rng.normal(scale=0.5, size=(2 * 24, 3))).as_matrix().reshape(2, 24, 3, 3)
    got = pose_offsets(body, local_ours)
    local_smpl = np.einsum("ab,tjbc,cd->tjad", C.T, local_ours, C)  # R = C^T L C
    feat = pose_feature(local_smpl)
    want = np.einsum("vcp,tp->tvc", model["posedirs"], feat) @ C.T
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert pose_feature(local_ours).shape == (2, 23 * 9)


def test_smplh_model_and_gender_folder(tmp_path):
    m = make_model(seed=2, hands=True, num_betas=16)
    for g in ("male", "female"):
        (tmp_path / g).mkdir()
        write_npz(tmp_path / g / "model.npz", m)
    body = load_smpl_body(tmp_path, gender="female", betas=np.ones(16))
    assert body.skeleton.names == SMPLH_JOINT_NAMES and body.name == "smplh-female"
    assert str(body.source).endswith("female/model.npz")
    flat = tmp_path / "flat"
    flat.mkdir()
    write_npz(flat / "SMPLH_MALE.npz", m)
    write_npz(flat / "SMPLH_FEMALE.npz", m)
    assert str(load_smpl_body(flat, gender="male").source).endswith("SMPLH_MALE.npz")
    with pytest.raises(InputError, match="gender"):
        load_smpl_body(flat, gender="neutral")


def test_influence_cap(tmp_path, model):
    m = dict(model)
    rng = np.random.default_rng(0)
    w = rng.uniform(0.01, 1.0, size=m["weights"].shape)  # every vertex influenced by all 24 bones
    m["weights"] = w / w.sum(axis=1, keepdims=True)
    body = load_smpl_body(write_npz(tmp_path / "dense.npz", m), max_influences=8)
    assert body.skin_indices.shape[1] == 8
    np.testing.assert_allclose(body.skin_weights.sum(axis=1), 1.0, atol=1e-6)
    strongest = np.argsort(-m["weights"], axis=1)[:, :8]
    assert np.array_equal(np.sort(body.skin_indices, axis=1), np.sort(strongest, axis=1))


@pytest.mark.parametrize("key", ["v_template", "posedirs", "J_regressor", "kintree_table", "f"])
def test_missing_key_names_file_and_key(tmp_path, model, key):
    m = {k: v for k, v in model.items() if k != key}
    p = write_npz(tmp_path / "bad.npz", m)
    with pytest.raises(InputError) as ei:
        load_smpl_body(p)
    assert ei.value.field == key and "bad.npz" in str(ei.value)


@pytest.mark.parametrize("key,value", [("weights", np.ones((3, 24))), ("posedirs", np.ones((5, 3, 2))),
                                       ("shapedirs", np.ones(4)), ("f", np.array([[0, 1, 10 ** 6]]))])
def test_wrong_shape(tmp_path, model, key, value):
    m = dict(model)
    m[key] = value
    with pytest.raises(InputError) as ei:
        load_smpl_body(write_npz(tmp_path / "bad.npz", m))
    assert ei.value.field == key


def test_unreadable_files(tmp_path):
    junk = tmp_path / "junk.pkl"
    junk.write_bytes(b"not a pickle")
    with pytest.raises(InputError, match="junk.pkl"):
        load_smpl_body(junk)
    lst = tmp_path / "list.pkl"
    lst.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(InputError, match="dict"):
        load_smpl_body(lst)
    with pytest.raises(InputError, match="not found"):
        load_smpl_body(tmp_path / "nope.npz")
