"""The embedded anny body bank, numba skinning, vertex normals, anny's pose convention and the bank render."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlu.body import bank
from occlu.body.anny_live import anny_pose_from_motion, motion_from_anny_pose
from occlu.body.normals import vertex_normals
from occlu.body.posing import pose_body
from occlu.body.skinning import lbs, skin, skinning_matrices
from occlu.core.errors import InputError
from occlu.core.skeleton import Motion

FIXTURE = Path(__file__).parent / "data" / "anny_pose_reference.npz"
CMU_BONES = ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LowerBack", "Spine",
             "Spine1", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LThumb", "LeftFingerBase",
             "LeftHandIndex1", "Neck", "Neck1", "Head", "RightShoulder", "RightArm", "RightForeArm", "RightHand",
             "RThumb", "RightFingerBase", "RightHandIndex1", "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot",
             "RightToeBase"]


def _raw():
    return np.load(bank.BANK_FILE)


def test_bank_files_small_and_bodies_listed():
    size = sum(p.stat().st_size for p in bank.ASSETS.glob("*.npz"))
    assert size <= 10e6, f"embedded assets are {size / 1e6:.1f} MB"
    names = bank.list_bodies()
    assert len(names) >= 24 and len(set(names)) == len(names)
    info = bank.body_info()
    cats = {r["category"] for r in info}
    assert {"adult", "child", "elderly", "heavy"} <= cats
    adults = [r["height_m"] for r in info if r["category"] == "adult"]
    assert 1.35 < min(adults) and max(adults) < 2.0  # realistic adult statures


def test_body_skeleton_is_cmu_rig_and_rest_frames_match_export():
    raw = _raw()
    for i in (0, 5, len(bank.list_bodies()) - 1):
        body = bank.load_body(i)
        sk = body.skeleton
        assert sk.names == CMU_BONES
        np.testing.assert_array_equal(sk.parents, raw["parents"])
        np.testing.assert_allclose(sk.rest_global(), raw["rest_bone_frames"][i], atol=1e-12)
        leaves = [j for j in range(sk.num_joints) if not sk.children(j)]
        assert sorted(sk.end_sites) == leaves


def test_bodies_stand_on_the_floor_facing_minus_y():
    for name in ("neutral_m", "child00_f", "heavy_f"):
        body = bank.load_body(name)
        v = body.rest_vertices
        assert v.dtype == np.float32 and v.shape == (13348, 3)
        assert abs(float(v[:, 2].min())) < 1e-6
        assert abs(float(v[:, 2].max()) - body.shape["height_m"]) < 1e-4
        sk = body.skeleton
        toes = sk.rest_global()[[sk.index("LeftToeBase"), sk.index("RightToeBase")], :3, 3]
        heels = sk.rest_global()[[sk.index("LeftFoot"), sk.index("RightFoot")], :3, 3]
        assert np.all(toes[:, 1] < heels[:, 1])  # toes ahead of the ankles: facing -Y
        left = sk.rest_global()[sk.index("LeftHand"), 0, 3]
        assert left > 0.3  # subject's left at +X


def test_skin_weights_and_faces_valid():
    body = bank.load_body(0)
    np.testing.assert_allclose(body.skin_weights.sum(axis=1), 1.0, atol=1e-5)
    assert body.skin_indices.min() >= 0 and body.skin_indices.max() < body.skeleton.num_joints
    assert body.faces.shape == (26692, 3) and body.faces.max() == body.num_vertices - 1
    assert np.all(body.skin_weights >= 0)


def test_load_errors_and_cache():
    assert bank.load_body("neutral_m") is bank.load_body(0)
    with pytest.raises(InputError, match="unknown body"):
        bank.load_body("nobody")
    with pytest.raises(InputError, match="out of range"):
        bank.load_body(999)
    with pytest.raises(ValueError):
        bank.load_body(0).rest_vertices[0, 0] = 1.0  # shared arrays are read-only


def test_sample_body_seeded_and_filtered():
    a = [bank.sample_body(np.random.default_rng(7)).name for _ in range(3)]
    assert len(set(a)) == 1
    drawn = {bank.sample_body(np.random.default_rng(s)).name for s in range(60)}
    assert len(drawn) > 10
    kids = {bank.sample_body(np.random.default_rng(s), categories=["child"]).shape["category"] for s in range(10)}
    assert kids == {"child"}
    with pytest.raises(InputError):
        bank.sample_body(np.random.default_rng(0), categories=["alien"])


def test_identity_motion_gives_rest_vertices():
    body = bank.load_body("adult03_m")
    sk = body.skeleton
    t = 3
    motion = Motion(sk, np.tile(np.eye(3), (t, sk.num_joints, 1, 1)), np.tile(sk.offsets[0], (t, 1)), 30.0)
    verts, g = pose_body(body, motion)
    assert verts.shape == (t, body.num_vertices, 3) and verts.dtype == np.float32
    np.testing.assert_allclose(verts, np.broadcast_to(body.rest_vertices, verts.shape), atol=2e-6)
    np.testing.assert_allclose(g[0], sk.rest_global(), atol=1e-12)


def test_pose_body_is_the_one_dispatch_and_checks_the_skeleton():
    from occlu.body.posing import pose_vertices

    body = bank.load_body(0)
    sk = body.skeleton
    motion = Motion(sk, np.tile(np.eye(3), (2, sk.num_joints, 1, 1)), np.tile(sk.offsets[0], (2, 1)), 30.0)
    verts, g = pose_body(body, motion)
    np.testing.assert_array_equal(pose_vertices(body, g), verts)  # a bank body needs no local rotations
    np.testing.assert_array_equal(skin(body, g), verts)
    out = np.empty_like(verts)
    assert pose_body(body, motion, out=out)[0] is out
    other = Motion(type(sk)(["root", "tip"], np.array([-1, 0]), np.zeros((2, 3))), np.tile(np.eye(3), (2, 2, 1, 1)),
                   np.zeros((2, 3)), 30.0)
    with pytest.raises(ValueError, match="retarget it first"):
        pose_body(body, other)


def test_skinning_matches_anny_reference_poses():
    """Our Motion, built from anny's pose parameters, skinned by our kernel, reproduces anny's own posed vertices
    (fixture exported by scripts/export_body.py; anny itself is not needed here)."""
    ref = np.load(FIXTURE)
    assert len(ref["body_index"]) >= 9 and len(set(ref["body_name"])) == 3
    errs = []
    for k in range(len(ref["body_index"])):
        body = bank.load_body(int(ref["body_index"][k]))
        assert body.name == str(ref["body_name"][k])
        shift = body.shape["floor_shift"]
        assert abs(shift - float(ref["floor_shift"][k])) < 1e-9
        motion = motion_from_anny_pose(body.skeleton, ref["pose_parameters"][k], floor_shift=shift)
        verts, g = pose_body(body, motion)
        lift = np.array([0.0, 0.0, shift])
        errs.append(np.abs(verts[0, ref["vertex_index"]] - (ref["vertices"][k] + lift)).max())
        bones = ref["bone_poses"][k].copy()
        bones[:, :3, 3] += lift
        np.testing.assert_allclose(g[0], bones, atol=1e-9)
        # and back: our Motion -> anny pose parameters
        np.testing.assert_allclose(anny_pose_from_motion(motion, shift)[0], ref["pose_parameters"][k], atol=1e-12)
    assert max(errs) < 1e-5, f"max vertex error vs anny {max(errs):.2e} m"


def test_motion_from_anny_pose_local_rotation_formula():
    """A world-axes rotation D about the LeftArm's head appears as R_c^T D R_c in the bone's rest frame, and the
    elbow swings about the shoulder by exactly D."""
    body = bank.load_body(0)
    sk = body.skeleton
    pose = np.tile(np.eye(4), (1, sk.num_joints, 1, 1))
    pose[0, 0, :3, 3] = sk.offsets[0] - [0, 0, body.shape["floor_shift"]]  # Hips at their rest place
    d = Rotation.from_euler("y", 40, degrees=True).as_matrix()
    arm, fore = sk.index("LeftArm"), sk.index("LeftForeArm")
    pose[0, arm, :3, :3] = d
    motion = motion_from_anny_pose(sk, pose, floor_shift=body.shape["floor_shift"])
    rest = sk.rest_global()
    g = motion.global_transforms()[0]
    np.testing.assert_allclose(g[0], rest[0], atol=1e-12)
    expected = rest[arm, :3, 3] + d @ (rest[fore, :3, 3] - rest[arm, :3, 3])
    np.testing.assert_allclose(g[fore, :3, 3], expected, atol=1e-12)
    np.testing.assert_allclose(motion.rotations[0, arm], rest[arm, :3, :3].T @ d @ rest[arm, :3, :3], atol=1e-12)


def test_lbs_kernel_against_numpy():
    rng = np.random.default_rng(3)
    v, j, k, t = 500, 6, 4, 5
    rest = rng.normal(size=(v, 3)).astype(np.float32)
    idx = rng.integers(0, j, size=(v, k)).astype(np.int32)
    w = rng.random(size=(v, k)).astype(np.float32)
    w[:, -1] = 0.0  # zero weights are skipped
    w /= w.sum(axis=1, keepdims=True)
    mats = np.tile(np.eye(4), (t, j, 1, 1))
    mats[..., :3, :3] = Rotation.random(t * j, random_state=4).as_matrix().reshape(t, j, 3, 3)
    mats[..., :3, 3] = rng.normal(size=(t, j, 3))
    got = lbs(rest, idx, w, mats)
    blend = np.einsum("vk,tvkab->tvab", w.astype(np.float64), mats[:, idx])
    want = np.einsum("tvab,vb->tva", blend[..., :3, :3], rest) + blend[..., :3, 3]
    np.testing.assert_allclose(got, want, atol=2e-5)
    with pytest.raises(ValueError):
        lbs(rest, idx, w, mats[..., :2, :])


def test_skin_rigid_motion_of_whole_body_and_shape_checks():
    body = bank.load_body(1)
    rest = body.skeleton.rest_global()
    r = np.eye(4)
    r[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    r[:3, 3] = [1.0, 2.0, 0.0]
    verts = skin(body, r @ rest)  # (J,4,4): one frame
    want = body.rest_vertices.astype(np.float64) @ r[:3, :3].T + r[:3, 3]
    np.testing.assert_allclose(verts[0], want, atol=5e-6)
    np.testing.assert_allclose(skinning_matrices(rest[None], rest)[0], np.tile(np.eye(4), (31, 1, 1)), atol=1e-12)
    with pytest.raises(ValueError):
        skin(body, rest[:5])


def test_vertex_normals_point_outward():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    n = vertex_normals(sphere.vertices, sphere.faces)
    radial = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    assert np.min(np.sum(n * radial, axis=1)) > 0.99
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    batch = vertex_normals(np.stack([sphere.vertices, 2 * sphere.vertices + 1]), sphere.faces)
    np.testing.assert_allclose(batch[1], n, atol=1e-5)
    body = bank.load_body(0)
    bn = vertex_normals(body.rest_vertices, body.faces)
    sk = body.skeleton
    head = sk.rest_global()[sk.index("Head"), :3, 3]
    top = int(np.argmax(body.rest_vertices[:, 2]))
    assert bn[top, 2] > 0.9 and body.rest_vertices[top, 2] > head[2]  # the crown's normal points up


def test_lowres_occluder_mesh_follows_the_same_skeleton():
    full = bank.load_body("neutral_f")
    low = bank.load_body("neutral_f", lowres=True)
    assert low.num_vertices < 2000 and low.source == "anny-bank-lowres"
    np.testing.assert_allclose(low.skeleton.rest_global(), full.skeleton.rest_global(), atol=1e-12)
    raw_low = np.load(bank.LOWRES_FILE)
    np.testing.assert_allclose(raw_low["rest_bone_frames"], _raw()["rest_bone_frames"], atol=1e-9)
    assert abs(float(low.rest_vertices[:, 2].min())) < 0.02  # soles near the floor (no toes in this topology)
    lo, hi = full.rest_vertices.min(0), full.rest_vertices.max(0)
    assert np.all(low.rest_vertices >= lo - 0.02) and np.all(low.rest_vertices <= hi + 0.02)
    verts = skin(low, full.skeleton.rest_global())
    np.testing.assert_allclose(verts[0], low.rest_vertices, atol=2e-6)


def test_render_bodies_png(tmp_path):
    from occlu.viz.render import render_bodies

    bodies = [bank.load_body(n, lowres=True) for n in ("neutral_m", "child00_f")]
    path = tmp_path / "bank.png"
    fig = render_bodies(bodies, path=path, dpi=40)
    assert path.stat().st_size > 1000
    ax = fig.axes[0]
    assert len(ax.collections) == 2 and ax.get_ylim()[0] < 0.0 < ax.get_ylim()[1]


@pytest.mark.skipif(not __import__("os").environ.get("OCCLU_ANNY_TESTS"),
                    reason="live anny test: set OCCLU_ANNY_TESTS=1 (needs anny; first build ~1 min, ~2 GB RAM)")
def test_live_anny_body_reproduces_bank_body():
    pytest.importorskip("anny")
    from occlu.body.anny_live import live_body

    info = bank.body_info()[0]
    live = live_body(info["phenotype"], name="live")
    ref = bank.load_body(0)
    assert live.skeleton.names == ref.skeleton.names
    np.testing.assert_allclose(live.rest_vertices, ref.rest_vertices, atol=1e-6)
    np.testing.assert_allclose(live.skeleton.rest_global(), ref.skeleton.rest_global(), atol=1e-9)
