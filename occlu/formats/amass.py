"""AMASS-style SMPL / SMPL-H / SMPL-X pose files (``.npz``) -> :class:`~occlu.core.skeleton.Motion`.

Keys read: ``poses (T, 3*J)`` axis-angle (72 SMPL, 156 SMPL-H, 165 SMPL-X), ``trans (T, 3)`` metres, ``betas``,
``gender``, ``mocap_framerate`` (SMPL-H "G" release) or ``mocap_frame_rate`` (SMPL-X "N" release). AMASS worlds are
already Z-up and in metres: the per-frame root orientation maps SMPL's Y-up model space into that world.

Frame handling. Our skeletons are Z-up at rest (:mod:`occlu.body.smpl`: model points ``p`` become ``C p + lift`` with
``C = Rx(+90 deg)``). With ``R_j`` the file's local rotations (SMPL frame) the Motion holds

    root local rotation   = R_0 @ C^T
    other local rotations = C @ R_j @ C^T
    root translation      = trans + J_0            (J_0: the pelvis regressed in SMPL model space, not rotated)

so world joint positions equal SMPL's (``smplx``-style) joints in the AMASS world, and the world rotation of every
joint is SMPL's times ``C^T``. A person standing upright in AMASS therefore has a root rotation near identity.

Rest offsets. With ``body=`` (a Body from :func:`occlu.body.smpl.load_smpl_body`) or ``model=`` (a model file path,
built for the file's betas and gender), the Motion uses that body's skeleton (all its joints; joints the pose file
lacks keep identity rotations; pose joints the body lacks are dropped, matched by name). Without either, a generic
SMPL-neutral-like layout :data:`GENERIC_REST_JOINTS` is used: body joints only (24 for SMPL files, 22 otherwise).
"""
from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from occlu.body.model import Body
from occlu.body.smpl import (SMPL_JOINT_NAMES, SMPLH_JOINT_NAMES, SMPLX_JOINT_NAMES, Y_UP_TO_Z_UP,
                             load_smpl_body)
from occlu.core.errors import InputError
from occlu.formats.c3d import MAX_COORD_M, MAX_RATE_HZ
from occlu.core.skeleton import Motion, Skeleton

__all__ = ["load_amass", "generic_skeleton", "GENERIC_REST_JOINTS"]

#: Approximate rest joint positions of a neutral SMPL body in SMPL model space (Y-up, metres, facing +Z), rounded to
#: the centimetre and made left/right symmetric. Values are typical of the SMPL neutral template (pelvis about 0.22 m
#: below the model origin, knees about 0.70 m and ankles about 1.09 m below it, wrists at about +-0.68 m); they are an
#: approximation for drawing and generic marker work only. Load a real model (``model=``) for exact joints.
GENERIC_REST_JOINTS = {
    "pelvis": (0.00, -0.22, 0.03),
    "left_hip": (0.07, -0.31, 0.02), "right_hip": (-0.07, -0.31, 0.02),
    "spine1": (0.00, -0.11, 0.00),
    "left_knee": (0.11, -0.70, 0.01), "right_knee": (-0.11, -0.70, 0.01),
    "spine2": (0.00, 0.03, 0.03),
    "left_ankle": (0.09, -1.09, -0.03), "right_ankle": (-0.09, -1.09, -0.03),
    "spine3": (0.00, 0.08, 0.00),
    "left_foot": (0.12, -1.14, 0.10), "right_foot": (-0.12, -1.14, 0.10),
    "neck": (0.00, 0.29, -0.01),
    "left_collar": (0.08, 0.20, -0.01), "right_collar": (-0.08, 0.20, -0.01),
    "head": (0.00, 0.36, 0.05),
    "left_shoulder": (0.17, 0.23, -0.02), "right_shoulder": (-0.17, 0.23, -0.02),
    "left_elbow": (0.42, 0.21, -0.03), "right_elbow": (-0.42, 0.21, -0.03),
    "left_wrist": (0.68, 0.22, -0.04), "right_wrist": (-0.68, 0.22, -0.04),
    "left_hand": (0.76, 0.21, -0.05), "right_hand": (-0.76, 0.21, -0.05),
}
_GENERIC_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
#: sole of the generic foot below the ankle joint (m), to stand the rest pose on z = 0
_GENERIC_ANKLE_HEIGHT = 0.07

_POSE_LAYOUTS = {72: SMPL_JOINT_NAMES, 156: SMPLH_JOINT_NAMES, 165: SMPLX_JOINT_NAMES}


def generic_skeleton(num_joints: int = 24) -> Skeleton:
    """The generic SMPL-like skeleton (22 or 24 joints) in our frame (Z-up, facing -Y, ankles 7 cm above z = 0)."""
    if num_joints not in (22, 24):
        raise ValueError("the generic SMPL layout has 22 or 24 joints")
    names = SMPL_JOINT_NAMES[:num_joints]
    j = np.array([GENERIC_REST_JOINTS[n] for n in names]) @ Y_UP_TO_Z_UP.T
    j[:, 2] -= j[names.index("left_ankle"), 2] - _GENERIC_ANKLE_HEIGHT
    parents = np.array(_GENERIC_PARENTS[:num_joints])
    offsets = j.copy()
    offsets[1:] = j[1:] - j[parents[1:]]
    return Skeleton(names, parents, offsets)


def _scalar_text(value) -> str:
    v = np.asarray(value)
    v = v.item() if v.size == 1 else v
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    return str(v).strip().lower()


def _read(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(path, None, f"cannot read AMASS npz ({exc})") from None


def _numbers(path: Path, data: dict, key: str) -> np.ndarray:
    try:
        return np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(path, key, "not numbers") from None


def _resample(rot: np.ndarray, trans: np.ndarray, src_fps: float, dst_fps: float) -> tuple[np.ndarray, np.ndarray]:
    t_count, n_j = rot.shape[:2]
    duration = (t_count - 1) / src_fps
    n_out = int(np.floor(duration * dst_fps + 1e-9)) + 1
    t_src = np.arange(t_count) / src_fps
    t_dst = np.minimum(np.arange(n_out) / dst_fps, t_src[-1])
    if t_count == 1:
        return rot[:1].copy(), trans[:1].copy()
    out = np.empty((n_out, n_j, 3, 3))
    for j in range(n_j):
        out[:, j] = Slerp(t_src, Rotation.from_matrix(rot[:, j]))(t_dst).as_matrix()
    tr = np.stack([np.interp(t_dst, t_src, trans[:, k]) for k in range(3)], axis=1)
    return out, tr


def load_amass(path: str | os.PathLike, fps: float | None = None, *, body: Body | None = None,
               model: str | os.PathLike | None = None) -> Motion:
    """Read an AMASS-style pose npz into a Motion (metres, Z-up; see module doc for the exact frame handling).

    ``fps``: output frame rate; ``None`` keeps the file's rate (rotations are slerped, translations interpolated
    linearly when resampling). ``body`` / ``model``: take rest offsets (and the pelvis position) from a real body model
    instead of the generic layout. Malformed files raise :class:`~occlu.core.errors.InputError` naming the file and key.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    if body is not None and model is not None:
        raise ValueError("give body= or model=, not both")
    data = _read(path)

    if "poses" not in data:
        raise InputError(path, "poses", "missing (is this an AMASS pose file? a body-shape-only file has no poses)")
    poses = _numbers(path, data, "poses")
    if poses.ndim != 2 or poses.shape[1] not in _POSE_LAYOUTS or poses.shape[0] < 1:
        raise InputError(path, "poses", f"expected (T, 72|156|165) axis-angle values, got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InputError(path, "poses", "contains NaN or infinite values")
    t_count = poses.shape[0]
    if "trans" not in data:
        raise InputError(path, "trans", "missing")
    trans = _numbers(path, data, "trans")
    if trans.shape != (t_count, 3):
        raise InputError(path, "trans", f"expected ({t_count}, 3), got {trans.shape}")
    if not np.all(np.isfinite(trans)):
        raise InputError(path, "trans", "contains NaN or infinite values")
    if not np.all(np.abs(trans) <= MAX_COORD_M):
        raise InputError(path, "trans", f"translations beyond {MAX_COORD_M:g} m")

    rate_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in data), None)
    if rate_key is None:
        raise InputError(path, "mocap_framerate", "missing (neither mocap_framerate nor mocap_frame_rate)")
    try:
        src_fps = float(np.asarray(data[rate_key]).reshape(-1)[0])
    except (ValueError, IndexError, TypeError):
        raise InputError(path, rate_key, "not a number") from None
    if not (np.isfinite(src_fps) and src_fps > 0):
        raise InputError(path, rate_key, f"frame rate must be positive, got {src_fps}")
    if not 1.0 / 60.0 <= src_fps <= MAX_RATE_HZ:  # one frame a minute to 1 MHz, as for BVH
        raise InputError(path, rate_key, f"{src_fps:g} Hz is not a capture frame rate")
    if fps is not None and not fps > 0:
        raise InputError(path, "fps", f"requested frame rate must be positive, got {fps}")

    betas = _numbers(path, data, "betas").reshape(-1) if "betas" in data else np.zeros(0)
    if not np.all(np.isfinite(betas)):
        raise InputError(path, "betas", "contains NaN or infinite values")
    gender = _scalar_text(data["gender"]) if "gender" in data else "neutral"
    if gender not in ("male", "female", "neutral"):
        raise InputError(path, "gender", f"expected male, female or neutral, got {gender!r}")

    names_in_file = _POSE_LAYOUTS[poses.shape[1]]
    local_smpl = Rotation.from_rotvec(poses.reshape(-1, 3)).as_matrix().reshape(t_count, -1, 3, 3)
    c = Y_UP_TO_Z_UP

    if model is not None:
        body = load_smpl_body(model, betas=betas, gender=gender)
    if body is not None:
        skeleton = body.skeleton
        # pelvis in SMPL model space = C^T (rest root position - lift); lift only moves z, recover it from the body
        lift_z = _body_lift(body)
        pelvis_smpl = c.T @ (skeleton.offsets[0] - np.array([0.0, 0.0, lift_z]))
    else:
        n_generic = 24 if poses.shape[1] == 72 else 22
        skeleton = generic_skeleton(n_generic)
        pelvis_smpl = np.asarray(GENERIC_REST_JOINTS["pelvis"], dtype=np.float64)

    index_in_file = {n: k for k, n in enumerate(names_in_file)}
    rot = np.broadcast_to(np.eye(3), (t_count, skeleton.num_joints, 3, 3)).copy()
    for j, name in enumerate(skeleton.names):
        k = index_in_file.get(name)
        if k is not None:
            rot[:, j] = c @ local_smpl[:, k] @ c.T
    if skeleton.names[0] != "pelvis" or names_in_file[0] != "pelvis":  # pragma: no cover - SMPL always roots at pelvis
        raise InputError(path, "poses", "the root joint must be the pelvis")
    rot[:, 0] = local_smpl[:, 0] @ c.T
    root = trans + pelvis_smpl

    if fps is not None and abs(float(fps) - src_fps) > 1e-9:
        rot, root = _resample(rot, root, src_fps, float(fps))
        out_fps = float(fps)
    else:
        out_fps = src_fps
    return Motion(skeleton=skeleton, rotations=rot, root_translation=root, fps=out_fps, name=path.stem,
                  source=f"amass:{path}")


def _body_lift(body: Body) -> float:
    """The z lift that load_smpl_body applied (stored on body.shape, else: lowest rest vertex is z = 0 -> unknown)."""
    lift = body.shape.get("lift_z") if isinstance(body.shape, dict) else None
    if lift is None:
        raise ValueError("body= must come from occlu.body.smpl.load_smpl_body (it records the floor lift)")
    return float(lift)
