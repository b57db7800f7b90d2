"""occlu.analysis.marker_rigidity: which bone a generated marker moves with."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlu.analysis.marker_rigidity import bone_frame_offsets, candidate_bones, wobble


def _chain(t=50):
    """Root (0) at the origin turning about z, a child (1) 1 m up bending about x; global rotations."""
    a = np.linspace(0.0, 1.0, t)
    r0 = Rotation.from_rotvec(np.outer(a, [0, 0, 1])).as_matrix()
    r1 = r0 @ Rotation.from_rotvec(np.outer(np.sin(3 * a), [1, 0, 0])).as_matrix()
    rot = np.stack([r0, r1], 1)
    joints = np.zeros((t, 2, 3))
    joints[:, 1] = r0 @ np.array([0.0, 0.0, 1.0])
    return joints, rot


def test_a_marker_rigid_on_a_bone_does_not_wobble_there_and_does_on_its_parent():
    joints, rot = _chain()
    o1, o0 = np.array([0.05, -0.1, 0.3]), np.array([0.1, 0.0, 0.5])
    markers = np.stack([joints[:, 1] + rot[:, 1] @ o1, joints[:, 0] + rot[:, 0] @ o0], 1)  # (T, 2, 3)
    np.testing.assert_allclose(bone_frame_offsets(markers, joints, rot, 1)[:, 0], np.tile(o1, (len(joints), 1)),
                               atol=1e-12)
    w_own = wobble(markers, joints, rot, [1, 0])
    w_swapped = wobble(markers, joints, rot, [0, 1])
    np.testing.assert_allclose(w_own, 0.0, atol=1e-12)
    assert (w_swapped > 0.05).all()  # 0.3 m from the bending joint, bent by up to 0.84 rad: centimetres


def test_missing_frames_are_skipped_and_too_few_give_nan():
    joints, rot = _chain()
    o = np.array([0.0, 0.1, 0.2])
    m = joints[:, 1] + rot[:, 1] @ o
    markers = np.stack([m, m], 1)
    markers[::2, 0] = np.nan
    markers[1:, 1] = np.nan  # one frame left
    w = wobble(markers, joints, rot, [1, 1])
    assert w[0] == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(w[1])


def test_candidates_and_bad_input():
    parents = np.array([-1, 0, 1, 1, 0])
    assert candidate_bones(parents, 1) == [1, 0, 2, 3]
    assert candidate_bones(parents, 0) == [0, 1, 4]
    joints, rot = _chain()
    with pytest.raises(ValueError, match="bones"):
        wobble(np.zeros((len(joints), 2, 3)), joints, rot, [0])
