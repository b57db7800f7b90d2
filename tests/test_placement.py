"""occlu.analysis.placement: marker distances, the trunk frame and the arm pose measured from marker positions."""
from __future__ import annotations

import numpy as np
import pytest

from occlu.analysis.placement import compare_table, summarise
from occlu.motion.ops import abduct_arms

NAMES = ["LFWT", "RFWT", "LBWT", "RBWT", "CLAV", "C7", "LFSH", "LBSH", "RFSH", "RBSH", "RELB", "RIEL", "RIWR", "ROWR"]


def standing(T=5, flex_deg=90.0):
    """A subject with left +X, up +Z and front = left x up = -Y: the right arm hangs at the side, the elbow bent
    ``flex_deg`` forwards."""
    P = np.zeros((T, len(NAMES), 3))
    ix = {n: i for i, n in enumerate(NAMES)}
    P[:, ix["LFWT"]] = [0.12, -0.08, 1.0]
    P[:, ix["RFWT"]] = [-0.12, -0.08, 1.0]
    P[:, ix["LBWT"]] = [0.12, 0.08, 1.0]
    P[:, ix["RBWT"]] = [-0.12, 0.08, 1.0]
    P[:, ix["CLAV"]] = [0.0, -0.08, 1.45]
    P[:, ix["C7"]] = [0.0, 0.08, 1.5]
    P[:, ix["LFSH"]] = [0.2, -0.05, 1.45]
    P[:, ix["LBSH"]] = [0.2, 0.05, 1.45]
    P[:, ix["RFSH"]] = [-0.2, -0.05, 1.45]
    P[:, ix["RBSH"]] = [-0.2, 0.05, 1.45]
    elbow = np.array([-0.2, 0.0, 1.15])
    P[:, ix["RELB"]] = elbow + [-0.04, 0, 0]  # lateral
    P[:, ix["RIEL"]] = elbow + [0.04, 0, 0]  # medial: 80 mm apart
    th = np.radians(flex_deg)
    wrist = elbow + 0.25 * np.array([0.0, -np.sin(th), -np.cos(th)])  # bent forwards (front = -Y)
    P[:, ix["RIWR"]] = wrist + [0.02, 0, 0]
    P[:, ix["ROWR"]] = wrist + [-0.02, 0, 0]
    return P


def test_summarise_distances_and_arm_pose():
    P = standing()
    V = np.ones(P.shape[:2], bool)
    s = summarise(P, V, NAMES)
    assert s["distances_mm"]["RIEL-RELB"] == pytest.approx(80.0)
    arm = s["arms"]["R"]
    assert arm["elbow_flexion_deg"] == pytest.approx(90.0, abs=0.1)
    assert arm["upper_arm_abduction_deg"] == pytest.approx(0.0, abs=0.1)
    assert arm["arm_out_of_trunk_plane_deg"] == pytest.approx(0.0, abs=0.1)
    assert arm["IEL_direction_deg"] == pytest.approx(0.0, abs=0.1)  # straight at the trunk
    assert arm["IEL_minus_ELB_from_axis_mm"] == pytest.approx(-80.0, abs=0.1)
    assert arm["IEL_axis_tilt_to_forearm_deg"] == pytest.approx(0.0, abs=0.1)  # across the hinge
    # both epicondyle markers turned 45 deg round the arm (about its axis, the elbow centre kept): the axis now
    # tilts 45 deg towards the forearm's side
    P2 = P.copy()
    turn = 0.04 * np.array([np.cos(np.pi / 4), -np.sin(np.pi / 4), 0])
    P2[:, NAMES.index("RIEL")] = np.array([-0.2, 0.0, 1.15]) + turn
    P2[:, NAMES.index("RELB")] = np.array([-0.2, 0.0, 1.15]) - turn
    assert summarise(P2, V, NAMES)["arms"]["R"]["IEL_axis_tilt_to_forearm_deg"] == pytest.approx(45.0, abs=0.5)
    # unseen frames are left out, not counted as zeros
    V2 = V.copy()
    V2[:3, NAMES.index("RIEL")] = False
    P3 = P.copy()
    P3[:3, NAMES.index("RIEL")] = 0.0
    s3 = summarise(P3, V2, NAMES)
    assert s3["distances_mm"]["RIEL-RELB"] == pytest.approx(80.0)
    assert s3["lost_pct"]["RIEL"] == pytest.approx(60.0)
    assert "RIEL-RELB" in compare_table({"a": s, "b": s3})


def test_abduct_arms_turns_the_arm_about_the_front_axis():
    names = ["Hips", "Neck", "LeftArm", "LeftForeArm", "RightArm", "RightForeArm"]
    parents = np.array([-1, 0, 1, 2, 1, 4])
    G = np.tile(np.eye(4), (2, 6, 1, 1))
    pos = np.array([[0, 0, 1.0], [0, 0, 1.5], [0.2, 0, 1.45], [0.2, 0, 1.15], [-0.2, 0, 1.45], [-0.2, 0, 1.15]])
    G[:, :, :3, 3] = pos
    out = abduct_arms(G, names, parents, 10.0)
    np.testing.assert_allclose(out[:, :2], G[:, :2])  # the trunk stays
    np.testing.assert_allclose(out[:, [2, 4], :3, 3], G[:, [2, 4], :3, 3])  # the shoulder joints turn in place
    for fore, arm, sign in ((3, 2, 1.0), (5, 4, -1.0)):
        d = out[0, fore, :3, 3] - out[0, arm, :3, 3]
        assert np.degrees(np.arccos(-d[2] / np.linalg.norm(d))) == pytest.approx(10.0)
        assert np.sign(d[0]) == sign  # away from the midline on both sides
        assert np.linalg.norm(d) == pytest.approx(0.3)
    np.testing.assert_allclose(abduct_arms(G, names, parents, 0.0), G)
    with pytest.raises(ValueError, match="Neck"):
        abduct_arms(G, ["Hips", "X", "LeftArm", "LeftForeArm", "RightArm", "RightForeArm"], parents, 5.0)
