"""Pure functions on whole takes: resampling, playing faster or slower, windowing, rotating about the up axis, turning
the arms out."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from occlu.core.skeleton import Motion


def resample(motion: Motion, fps: float) -> Motion:
    """Resample to ``fps``: integer ratios take every n-th frame; other ratios slerp rotations and interpolate
    translations linearly. The first frame is kept; the last sample is at or before the original end."""
    if not fps > 0:
        raise ValueError("fps must be positive")
    if abs(fps - motion.fps) < 1e-9:
        return motion
    ratio = motion.fps / fps
    if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1:
        out = motion.slice(0, motion.num_frames, int(round(ratio)))
        return replace(out, fps=float(fps))
    t_src = np.arange(motion.num_frames) / motion.fps
    t_new = np.arange(0.0, t_src[-1] + 1e-9, 1.0 / fps)
    return replace(_at(motion, t_new * motion.fps), fps=float(fps))


def _at(motion: Motion, where: np.ndarray) -> Motion:
    """The take at fractional frame indices ``where`` (ascending, within the take): slerped rotations, linearly
    interpolated translations."""
    i0 = np.clip(np.floor(where).astype(int), 0, motion.num_frames - 1)
    i1 = np.minimum(i0 + 1, motion.num_frames - 1)
    w = np.clip(where - i0, 0.0, 1.0)
    tn, j = len(where), motion.skeleton.num_joints
    q0 = Rotation.from_matrix(motion.rotations[i0].reshape(-1, 3, 3)).as_quat().reshape(tn, j, 4)
    q1 = Rotation.from_matrix(motion.rotations[i1].reshape(-1, 3, 3)).as_quat().reshape(tn, j, 4)
    q1 = np.where((np.sum(q0 * q1, axis=-1) < 0)[..., None], -q1, q1)  # shortest arc
    q = _slerp(q0, q1, w[:, None])
    rot = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(tn, j, 3, 3)
    lerp = lambda a: a[i0] * (1 - w).reshape(-1, *([1] * (a.ndim - 1))) + a[i1] * w.reshape(-1, *([1] * (a.ndim - 1)))
    lt = None if motion.local_translations is None else lerp(motion.local_translations)
    return replace(motion, rotations=rot, root_translation=lerp(motion.root_translation), local_translations=lt)


def change_speed(motion: Motion, factor: float) -> Motion:
    """The take played ``factor`` times as fast (0.5: half speed) at its own frame rate: frame k is the pose at
    k·``factor`` of the original frames (slerped rotations, interpolated translations, as :func:`resample`), so
    a take of T frames has :func:`speed_frame_count` frames after it. ``factor`` 1 returns ``motion`` itself."""
    if not factor > 0:
        raise ValueError("speed factor must be positive")
    if abs(factor - 1.0) < 1e-12:
        return motion
    n = speed_frame_count(motion.num_frames, factor)
    out = _at(motion, np.minimum(np.arange(n) * float(factor), motion.num_frames - 1))
    return replace(out, meta={**motion.meta, "speed": float(factor)})


def speed_frame_count(num_frames: int, factor: float) -> int:
    """The number of frames :func:`change_speed` gives for a take of ``num_frames`` (the generator plans with it,
    without loading the take): every whole multiple of ``factor`` up to the last frame."""
    if abs(factor - 1.0) < 1e-12:
        return int(num_frames)
    return int(np.floor((num_frames - 1) / float(factor) + 1e-9)) + 1


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    dot = np.clip(np.sum(q0 * q1, axis=-1), -1.0, 1.0)
    theta = np.arccos(dot)
    s = np.sin(theta)
    small = s < 1e-8
    a = np.where(small, 1 - w, np.sin((1 - w) * theta) / np.where(small, 1, s))
    b = np.where(small, w, np.sin(w * theta) / np.where(small, 1, s))
    q = a[..., None] * q0 + b[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def windows(num_frames: int, length: int | None, stride: int | None = None) -> list[tuple[int, int]]:
    """(start, stop) frame windows; ``length`` None = the whole take. A short tail (< half a window) is dropped
    unless it is the only window."""
    if length is None or length >= num_frames:
        return [(0, num_frames)]
    stride = stride or length
    out = [(s, s + length) for s in range(0, num_frames - length + 1, stride)]
    tail = out[-1][1]
    if num_frames - tail >= length // 2:
        out.append((num_frames - length, num_frames))
    return out


def rotate_about_up(motion: Motion, angle_rad: float) -> Motion:
    """Rotate a whole take about the world Z axis through the origin."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    rest = motion.skeleton.rest_rotations_or_identity()[0]
    rot = motion.rotations.copy()
    rot[:, 0] = (rest.T @ rz @ rest) @ rot[:, 0]  # G_root = rest @ R_root, so world Rz G_root needs this local
    return replace(motion, rotations=rot, root_translation=motion.root_translation @ rz.T)


def abduct_arms(global_transforms: np.ndarray, names, parents, degrees: float) -> np.ndarray:
    """``global_transforms`` (T, J, 4, 4) with both upper arms (and everything they carry) turned ``degrees`` away
    from the trunk about the chest's front axis, at the shoulder joints -- a pose change for measuring how much the
    arms' closeness to the trunk matters (positive: abduction, the same on both sides).

    ``names``: the skeleton's canonical joint names (``LeftArm``, ``RightArm`` and the ``Hips``/``Neck`` used for
    the trunk's up axis must be among them, else :class:`ValueError`); ``parents``: the parent index per joint."""
    G = np.array(global_transforms, np.float64, copy=True)
    if not degrees:
        return G
    names = list(names)
    need = ("LeftArm", "RightArm", "Hips", "Neck")
    missing = [n for n in need if n not in names]
    if missing:
        raise ValueError(f"abduct_arms: the skeleton lacks {', '.join(missing)}")
    parents = np.asarray(parents)
    pos = G[:, :, :3, 3]
    la, ra = names.index("LeftArm"), names.index("RightArm")
    left = _unit_rows(pos[:, la] - pos[:, ra])
    up = pos[:, names.index("Neck")] - pos[:, names.index("Hips")]
    up = _unit_rows(up - np.sum(up * left, -1, keepdims=True) * left)
    front = np.cross(left, up)
    th = np.radians(float(degrees))
    for root, sign in ((la, 1.0), (ra, -1.0)):
        sub = [root]
        for j in range(len(parents)):  # parents precede children in the skeleton's order
            if parents[j] in sub and j not in sub:
                sub.append(j)
        k = front
        c, s = np.cos(sign * th), np.sin(sign * th)
        K = np.zeros((G.shape[0], 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 0] = -k[:, 2], k[:, 1], k[:, 2]
        K[:, 1, 2], K[:, 2, 0], K[:, 2, 1] = -k[:, 0], -k[:, 1], k[:, 0]
        R = np.eye(3)[None] + s * K + (1 - c) * (K @ K)  # Rodrigues, per frame
        p0 = pos[:, root].copy()
        for j in sub:
            G[:, j, :3, :3] = R @ G[:, j, :3, :3]
            G[:, j, :3, 3] = np.einsum("tij,tj->ti", R, G[:, j, :3, 3] - p0) + p0
    return G


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` scaled to unit length."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)
