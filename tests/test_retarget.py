import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlu.core.errors import InputError
from occlu.motion.retarget import retarget, rotation_between
from occlu.motion.retarget_maps import CHAIN_CHILD, FAMILIES, resolve_map
from occlu.core.skeleton import Motion, Skeleton

# a small humanoid: (canonical name, parent, T-pose offset in metres, Z-up, facing -Y, left = +X)
HUMANOID = [
    ("Hips", None, (0, 0, 0.95)),
    ("LeftUpLeg", "Hips", (0.09, 0, -0.05)), ("LeftLeg", "LeftUpLeg", (0, 0, -0.42)),
    ("LeftFoot", "LeftLeg", (0, 0, -0.40)), ("LeftToeBase", "LeftFoot", (0, -0.14, -0.06)),
    ("RightUpLeg", "Hips", (-0.09, 0, -0.05)), ("RightLeg", "RightUpLeg", (0, 0, -0.42)),
    ("RightFoot", "RightLeg", (0, 0, -0.40)), ("RightToeBase", "RightFoot", (0, -0.14, -0.06)),
    ("LowerBack", "Hips", (0, 0, 0.1)), ("Spine", "LowerBack", (0, 0, 0.15)), ("Spine1", "Spine", (0, 0, 0.15)),
    ("Neck", "Spine1", (0, 0, 0.12)), ("Head", "Neck", (0, 0, 0.12)),
    ("LeftShoulder", "Spine1", (0.04, 0, 0.08)), ("LeftArm", "LeftShoulder", (0.14, 0, 0)),
    ("LeftForeArm", "LeftArm", (0.28, 0, 0)), ("LeftHand", "LeftForeArm", (0.25, 0, 0)),
    ("LeftHandIndex1", "LeftHand", (0.08, 0, 0)),
    ("RightShoulder", "Spine1", (-0.04, 0, 0.08)), ("RightArm", "RightShoulder", (-0.14, 0, 0)),
    ("RightForeArm", "RightArm", (-0.28, 0, 0)), ("RightHand", "RightForeArm", (-0.25, 0, 0)),
    ("RightHandIndex1", "RightHand", (-0.08, 0, 0)),
]


def humanoid(family: str, scale=1.0, arm_drop_deg=0.0) -> Skeleton:
    """The humanoid with ``family``'s joint names; arms dropped by ``arm_drop_deg`` (an A-pose) if asked."""
    names_map = FAMILIES[family]["joints"]
    names, parents, offsets = [], [], []
    drop = Rotation.from_euler("y", arm_drop_deg, degrees=True).as_matrix()
    skipped = {}  # canonical joints the family lacks: (nearest present ancestor, accumulated offset)
    for canon, parent, off in HUMANOID:
        off = np.array(off, float) * scale
        if canon in ("LeftForeArm", "LeftHand", "LeftHandIndex1"):
            off = drop @ off
        if canon in ("RightForeArm", "RightHand", "RightHandIndex1"):
            off = drop.T @ off
        while parent in skipped:
            parent, extra = skipped[parent]
            off = off + extra
        if canon not in names_map:
            skipped[canon] = (parent, off)
            continue
        names.append(names_map[canon])
        parents.append(-1 if parent is None else names.index(names_map[parent]))
        offsets.append(off)
    return Skeleton(names, parents, offsets)


def random_motion(sk: Skeleton, frames=20, seed=0) -> Motion:
    rng = np.random.default_rng(seed)
    rot = Rotation.from_rotvec(rng.normal(0, 0.5, (frames * sk.num_joints, 3))).as_matrix()
    root = np.stack([np.linspace(0, 2, frames), np.zeros(frames), np.full(frames, 0.95)], 1)
    return Motion(sk, rot.reshape(frames, sk.num_joints, 3, 3), root, 120.0)


def bone_direction_errors(src: Motion, dst: Motion, mapped: dict[str, str]) -> np.ndarray:
    ps, pd = src.joint_positions(), dst.joint_positions()
    si = {n: i for i, n in enumerate(src.skeleton.names)}
    di = {n: i for i, n in enumerate(dst.skeleton.names)}
    errs = []
    for t, s in mapped.items():
        child = CHAIN_CHILD.get(t)
        while child is not None and child not in mapped:
            child = CHAIN_CHILD.get(child)
        if child is None:
            continue
        a = pd[:, di[child]] - pd[:, di[t]]
        b = ps[:, si[mapped[child]]] - ps[:, si[s]]
        na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
        ok = (na > 1e-6) & (nb > 1e-6)  # zero-length bones have no direction
        cos = np.sum(a[ok] * b[ok], -1) / na[ok] / nb[ok]
        errs.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.concatenate(errs)


@pytest.mark.parametrize("family", ["smpl", "asf", "cmu_3dsmax", "daz"])
def test_bone_directions_follow_the_source_across_rest_poses(family):
    src = random_motion(humanoid(family, scale=1.1))
    target = humanoid("cmu_mb", scale=0.9, arm_drop_deg=49)  # an A-pose target, like anny's rest
    out, info = retarget(src, target)
    assert info.source_family == family
    assert not np.isnan(out.rotations).any()
    errs = bone_direction_errors(src, out, {t: info.mapped[t] for t in info.mapped})
    assert errs.max() < 1e-4
    assert info.scale == pytest.approx(0.9 / 1.1, rel=1e-6)


def test_feet_rest_on_the_floor_and_root_is_scaled():
    sk = humanoid("cmu_mb")
    frames = 10
    rot = np.broadcast_to(np.eye(3), (frames, sk.num_joints, 3, 3)).copy()
    root = np.stack([np.linspace(0, 1, frames), np.zeros(frames), np.full(frames, 0.95)], 1)
    src = Motion(sk, rot, root, 120.0)
    target = humanoid("cmu_mb", scale=0.8)
    target.offsets[0] = 0.0  # rest root at the origin: the floor is then below it
    out, info = retarget(src, target)
    toes = out.joint_positions()[:, [target.index("LeftToeBase"), target.index("RightToeBase")], 2]
    rest_toe = target.rest_global()[target.index("LeftToeBase"), 2, 3]
    np.testing.assert_allclose(toes.min(1), rest_toe, atol=1e-9)
    np.testing.assert_allclose(np.diff(out.root_translation[:, 0]), 0.8 / 9, rtol=1e-9)


def test_identity_retarget_is_exact():
    src = random_motion(humanoid("cmu_mb"))
    out, info = retarget(src, src.skeleton)
    np.testing.assert_allclose(out.rotations, src.rotations, atol=1e-9)
    assert info.scale == pytest.approx(1.0)


def test_unknown_skeleton_lists_what_is_missing():
    sk = Skeleton(["pelvis_bone", "thigh_l", "calf_l"], [-1, 0, 1], np.zeros((3, 3)))
    with pytest.raises(InputError, match="lacks .*LeftUpLeg"):
        resolve_map(sk.names, path="odd.bvh")


def test_custom_yaml_map(tmp_path):
    src = random_motion(humanoid("smpl"))
    rename = {n: f"bone_{i}" for i, n in enumerate(src.skeleton.names)}
    sk = Skeleton([rename[n] for n in src.skeleton.names], src.skeleton.parents, src.skeleton.offsets)
    custom = Motion(sk, src.rotations, src.root_translation, src.fps)
    smpl = FAMILIES["smpl"]["joints"]
    lines = ["joints:"] + [f"  {c}: {rename[s]}" for c, s in smpl.items() if s in rename]
    (tmp_path / "map.yaml").write_text("\n".join(lines) + "\n")
    out_a, _ = retarget(custom, humanoid("cmu_mb"), source_map=str(tmp_path / "map.yaml"))
    out_b, _ = retarget(src, humanoid("cmu_mb"))
    np.testing.assert_allclose(out_a.joint_positions(), out_b.joint_positions(), atol=1e-9)
    (tmp_path / "bad.yaml").write_text("joints: {NotAJoint: x}\n")
    with pytest.raises(InputError, match="bad.yaml: joints: unknown canonical"):
        retarget(custom, humanoid("cmu_mb"), source_map=str(tmp_path / "bad.yaml"))


def test_rotation_between_handles_opposite_vectors():
    for a, b in [((1, 0, 0), (0, 1, 0)), ((0, 0, 1), (0, 0, -1)), ((1, 0, 0), (-1, 0, 0))]:
        r = rotation_between(np.array(a, float), np.array(b, float))
        np.testing.assert_allclose(r @ np.array(a, float), b, atol=1e-12)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_auto_reference_picks_a_tpose_first_frame_when_the_rest_pose_is_not_one():
    tpose = humanoid("cmu_mb")
    # a skeleton whose rest pose has the arms hanging down; its first frame lifts them into a T-pose
    rest = humanoid("cmu_mb", arm_drop_deg=85)
    frames = 6
    rot = np.broadcast_to(np.eye(3), (frames, rest.num_joints, 3, 3)).copy()
    lift = Rotation.from_euler("y", -85, degrees=True).as_matrix()
    rot[:, rest.index("LeftArm")] = lift
    rot[:, rest.index("RightArm")] = lift.T
    rot[3:, rest.index("LeftForeArm")] = Rotation.from_euler("z", 60, degrees=True).as_matrix()
    root = np.tile([0, 0, 0.95], (frames, 1))
    src = Motion(rest, rot, root, 120.0)
    np.testing.assert_allclose(src.joint_positions()[0], Motion(tpose, np.broadcast_to(np.eye(3), rot.shape),
                                                                root, 120.0).joint_positions()[0], atol=1e-9)
    out, info = retarget(src, humanoid("cmu_mb", arm_drop_deg=49))
    assert info.reference == "first-frame"
    assert bone_direction_errors(src, out, info.mapped).max() < 1e-4


PELVIS_BONES = ("LHipJoint", "RHipJoint")  # pelvis geometry: rigid with the hips, its direction is the body's own


def real_motion_files(root):
    files = sorted((root / "bvh").rglob("*.bvh"))
    extra = root / "motion-extra"
    files += sorted(extra.glob("cmu-acrnn-daz/*/0[1-5].bvh.gz"))
    files += sorted(extra.glob("cmu-*-amc/*.amc.gz"))
    files += sorted(extra.glob("hdm05-jointlearning/test/*/*_01[0-2]_120.amc.gz"))[:12]
    return files


def test_every_real_motion_retargets_onto_the_body(shared_data):
    from occlu.body.bank import load_body
    from occlu.body.skinning import skin
    from occlu.formats import load_motion

    body = load_body(0)
    files = real_motion_files(shared_data)
    assert len(files) > 60
    walks = ("007_", "002_01", "002_02", "131_02")
    for f in files:
        m = load_motion(f)
        out, info = retarget(m, body.skeleton, path=str(f))
        mapped = {t: s for t, s in info.mapped.items() if t not in PELVIS_BONES}
        errs = bone_direction_errors(m, out, mapped)
        assert errs.max() < 0.5, f"{f.name}: bone directions off by {errs.max():.2f} deg"
        step = max(1, m.num_frames // 60)
        verts = skin(body, out.global_transforms()[::step])
        assert np.isfinite(verts).all(), f.name
        if f.name.startswith(walks):
            # the soles stay on the floor: the lowest vertex follows the source's lowest foot joint (some takes
            # drift up a few cm themselves) with a nearly constant clearance, and sits near z = 0
            low = verts[..., 2].min(axis=1)
            feet = [m.skeleton.index(info.mapped[c]) for c in ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")
                    if c in info.mapped]
            src_low = info.scale * m.joint_positions()[::step, feet, 2].min(axis=1)
            p5, p95 = np.percentile(low - src_low, [5, 95])
            assert p95 - p5 < 0.05, f"{f.name}: foot clearance varies by {p95 - p5:.3f} m"
            assert abs(np.median(low)) < 0.05, f"{f.name}: median lowest vertex at {np.median(low):.3f} m"
