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


def test_change_speed_plays_the_take_faster_or_slower_at_its_own_rate():
    from occlu.motion.ops import change_speed, speed_frame_count

    m = _motion()  # 121 frames, 1 s at 120 Hz
    assert change_speed(m, 1.0) is m
    half = change_speed(m, 0.5)
    assert half.fps == m.fps and half.num_frames == speed_frame_count(121, 0.5) == 241
    # every second frame of the slowed take is an original one; the ones between are halfway poses
    np.testing.assert_allclose(half.joint_positions()[::2], m.joint_positions(), atol=1e-9)
    mid = half.rotations[1::2, 1]
    angle = np.sin(2 * np.arange(121) / 120.0)
    ref = Rotation.from_rotvec(np.outer((angle[:-1] + angle[1:]) / 2, [0, 1.0, 0])).as_matrix()
    np.testing.assert_allclose(mid, ref, atol=1e-9)  # about one axis, halfway by slerp is the mean angle
    np.testing.assert_allclose(half.root_translation[1::2], (m.root_translation[:-1] + m.root_translation[1:]) / 2)
    double = change_speed(m, 2.0)
    assert double.num_frames == speed_frame_count(121, 2.0) == 61
    np.testing.assert_allclose(double.joint_positions(), m.joint_positions()[::2], atol=1e-9)
    odd = change_speed(m, 1.25)
    assert odd.num_frames == speed_frame_count(121, 1.25) == 97  # 0, 1.25, ..., 120
    assert odd.meta["speed"] == 1.25
    np.testing.assert_allclose(odd.root_translation[-1], m.root_translation[-1])
