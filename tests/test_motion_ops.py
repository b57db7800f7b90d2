import numpy as np
from scipy.spatial.transform import Rotation

from occlu.motion.ops import resample, rotate_about_up, windows
from occlu.core.skeleton import Motion, Skeleton


def _motion(frames=121, fps=120.0, rest=None):
    sk = Skeleton(["root", "a", "b"], [-1, 0, 1], [[0, 0, 1], [0, 0, 0.5], [0.3, 0, 0]], rest_rotations=rest)
    t = np.arange(frames) / fps
    rot = np.broadcast_to(np.eye(3), (frames, 3, 3, 3)).copy()
    rot[:, 1] = Rotation.from_rotvec(np.outer(np.sin(2 * t), [0, 1.0, 0])).as_matrix()
    rot[:, 0] = Rotation.from_rotvec(np.outer(t, [0, 0, 1.0])).as_matrix()
    root = np.stack([t, 0.1 * t, np.ones_like(t)], axis=1)
    return Motion(sk, rot, root, fps)


def test_resample_integer_ratio_takes_every_nth_frame():
    m = _motion()
    r = resample(m, 30)
    assert r.fps == 30 and r.num_frames == 31
    np.testing.assert_allclose(r.joint_positions(), m.joint_positions()[::4])


def test_resample_fractional_ratio_interpolates_smoothly():
    m = _motion()
    r = resample(m, 50)
    assert r.num_frames == 51  # 0 .. 1.0 s at 50 Hz
    # compare with the analytic motion at the new sample times
    ref = _motion(frames=51, fps=50.0)
    np.testing.assert_allclose(r.joint_positions(), ref.joint_positions(), atol=2e-4)


def test_windows_cover_the_take():
    assert windows(100, None) == [(0, 100)]
    assert windows(100, 40) == [(0, 40), (40, 80), (60, 100)]
    assert windows(90, 40) == [(0, 40), (40, 80)]


def test_rotate_about_up_rotates_every_joint_even_with_rest_rotations():
    rest = Rotation.from_euler("xyz", [[20, 5, 40], [0, 0, 0], [10, 0, 0]], degrees=True).as_matrix()
    m = _motion(frames=5, rest=rest)
    r = rotate_about_up(m, np.pi / 2)
    rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    np.testing.assert_allclose(r.joint_positions(), m.joint_positions() @ rz.T, atol=1e-12)
