import re

import numpy as np
import pytest

from occlu.motion.builtin import CMU_UNIT, builtin_motion, cmu_skeleton, list_builtin
from occlu.core.errors import InputError

REQUIRED = ["stand", "walk", "squat", "bend_forward", "twist", "arms_overhead", "reach_across", "kneel",
            "sit_on_floor", "jumping_jacks", "turn_in_place"]


@pytest.fixture(scope="module")
def motions():
    return {n: builtin_motion(n) for n in list_builtin()}


def test_names_and_skeleton(motions):
    assert list_builtin() == REQUIRED
    sk = cmu_skeleton()
    assert sk.num_joints == 31
    for n in ("Hips", "LHipJoint", "LeftToeBase", "LowerBack", "Neck1", "LeftFingerBase", "LeftHandIndex1", "LThumb",
              "RightHandIndex1", "RThumb"):
        sk.index(n)
    for name, m in motions.items():
        assert m.skeleton.names == sk.names and m.fps == 120.0 and m.name == name
        assert m.source == f"builtin:{name}"
        assert 2.5 <= m.num_frames / m.fps <= 8.0
    with pytest.raises(InputError, match="unknown built-in motion"):
        builtin_motion("moonwalk")


def test_fk_valid_on_floor_and_smooth(motions):
    for name, m in motions.items():
        r = m.rotations
        assert np.allclose(r @ np.swapaxes(r, -1, -2), np.eye(3), atol=1e-9), name
        p = m.joint_positions()
        assert np.isfinite(p).all(), name
        z = p[..., 2]
        assert z.min() > 0.0, name  # every joint above the floor
        # the lowest joint is close to the floor in every frame (jumping jacks hop a few cm)
        assert z.min(axis=1).max() < (0.12 if name == "jumping_jacks" else 0.08), name
        step = np.linalg.norm(np.diff(p, axis=0), axis=-1).max()
        assert step < 0.06, (name, step)  # < 7.2 m/s for any joint at 120 fps
        # standing height: head well above the floor at the start
        assert p[0, m.skeleton.index("Head"), 2] > 1.4, name


def test_poses_reach_their_goals(motions):
    def z(name, joint):
        m = motions[name]
        return m.joint_positions()[:, m.skeleton.index(joint), 2]

    hips0 = z("stand", "Hips")[0]
    assert z("squat", "Hips").min() < hips0 - 0.35
    assert z("sit_on_floor", "Hips")[-1] < 0.25
    assert z("kneel", "LeftLeg").min() < 0.08  # knee on the floor
    assert z("arms_overhead", "LeftHand").max() > z("arms_overhead", "Head").max() + 0.3
    assert z("bend_forward", "Head").min() < z("bend_forward", "Hips").max() + 0.3
    m = motions["reach_across"]
    p = m.joint_positions()
    assert p[:, m.skeleton.index("RightHand"), 0].max() > 0.1  # right hand crosses to the subject's left (+X)


def test_walk_moves_forward_without_sliding(motions):
    m = motions["walk"]
    p = m.joint_positions()
    assert m.root_translation[-1, 1] < -3.0  # facing -Y, walks ~1 m/s for 4.4 s
    feet = [m.skeleton.index("LeftFoot"), m.skeleton.index("RightFoot")]
    fz = p[:, feet, 2]
    stance = np.argmin(fz, axis=1)
    fxy = p[:, feet, :2][np.arange(len(p)), stance]
    same = stance[1:] == stance[:-1]
    slide = np.linalg.norm(np.diff(fxy, axis=0), axis=1)[same]
    assert slide.max() < 1e-9


def test_fps_and_determinism():
    a = builtin_motion("walk", fps=30)
    b = builtin_motion("walk", fps=30)
    c = builtin_motion("walk", fps=120)
    np.testing.assert_array_equal(a.rotations, b.rotations)
    assert a.fps == 30 and abs(a.num_frames * 4 - c.num_frames) <= 4
    np.testing.assert_allclose(a.rotations[10], c.rotations[40], atol=1e-12)


def test_skeleton_matches_cmu_bvh(shared_data):
    text = (shared_data / "bvh" / "cmu" / "01_01.bvh").read_text().split("MOTION")[0]
    names, parents, offsets, stack, last = [], [], [], [], None
    in_end = False
    for line in text.splitlines():
        tok = line.split()
        if not tok:
            continue
        if tok[0] in ("ROOT", "JOINT"):
            names.append(tok[1])
            parents.append(stack[-1] if stack else -1)
            last = len(names) - 1
        elif tok[0] == "End":
            in_end = True
        elif tok[0] == "{":
            stack.append(last) if not in_end else None
        elif tok[0] == "}":
            if in_end:
                in_end = False
            else:
                stack.pop()
        elif tok[0] == "OFFSET" and not in_end and len(offsets) < len(names):
            offsets.append([float(v) for v in tok[1:4]])
    sk = cmu_skeleton()
    # this file names the finger joint LFingers / RFingers, the MotionBuilder variant LeftHandIndex1
    canon = [re.sub(r"^([LR])Fingers$", lambda mm: ("Left" if mm.group(1) == "L" else "Right") + "HandIndex1", n)
             for n in names]
    assert canon == sk.names
    assert parents == list(sk.parents)
    o = np.array(offsets)
    zup = np.stack([o[:, 0], -o[:, 2], o[:, 1]], axis=1) * CMU_UNIT
    np.testing.assert_allclose(sk.offsets, zup, atol=2e-4)
