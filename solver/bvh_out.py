"""The solved skeleton as a BVH animation.

The solver predicts, per frame, joint positions ``p_j(t)`` and global joint rotations ``Q_j(t)`` *relative to the
training body's rest pose* (MakeHuman's A-pose: ``Q = I`` when the body stands in its rest pose). A BVH needs a rest
skeleton (offsets) and local rotations. We use a canonical T-pose as the BVH rest pose:

* ``h_j``: the body's rest joint positions, rebuilt from the checkpoint's ``rest_offsets`` (``h_j - h_parent`` in the
  rest frame, median over the training bodies);
* ``Ct_j = canonical_correction(...)``: world rotations that take the rest pose into the canonical T-pose;
* offsets ``o_j = Ct_parent (h_j - h_parent)``, rescaled to the take's robust bone lengths (median over frames of
  ``|p_j - p_parent|``);
* global rotations relative to the T-pose ``Q'_j = Q_j Ct_j^T`` and local rotations ``L_j = Q'_parent^T Q'_j``.

Forward kinematics of the result reproduces the predicted joints up to the bone-length differences (and to the
model's own rotation/position disagreement).
"""
from __future__ import annotations

import os

import numpy as np

from occlu.formats.bvh import write_bvh
from occlu.retarget import canonical_correction
from occlu.skeleton import Motion, Skeleton

#: metres per BVH unit written by default (centimetres: what MotionBuilder/Blender users expect)
BVH_UNITS = {"cm": 0.01, "m": 1.0, "mm": 0.001}


def rest_joint_positions(rest_offsets: np.ndarray, parents) -> np.ndarray:
    """(J, 3) rest joint positions (root at the origin) from per-joint rest offsets ``h_j - h_parent``."""
    off = np.asarray(rest_offsets, dtype=np.float64).reshape(-1, 3)
    h = np.zeros_like(off)
    for j, p in enumerate(parents):
        h[j] = 0.0 if p < 0 else h[p] + off[j]
    return h


def robust_bone_lengths(joints: np.ndarray, parents) -> np.ndarray:
    """(J,) median over frames of ``|p_j - p_parent|`` (finite frames only); 0 for the root."""
    joints = np.asarray(joints, dtype=np.float64)
    out = np.zeros(len(parents))
    for j, p in enumerate(parents):
        if p >= 0:
            d = np.linalg.norm(joints[:, j] - joints[:, p], axis=-1)
            d = d[np.isfinite(d)]
            out[j] = float(np.median(d)) if d.size else 0.0
    return out


def orthonormalise(r: np.ndarray) -> np.ndarray:
    """Nearest rotation matrices (SVD, det +1) of (..., 3, 3)."""
    u, _, vt = np.linalg.svd(r)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= d[..., None]
    return u @ vt


def tpose_correction(names, parents, rest_positions: np.ndarray) -> np.ndarray:
    """(J, 3, 3) world corrections taking the rest pose onto the canonical T-pose (see occlu.retarget)."""
    idx = {n: i for i, n in enumerate(names)}
    return canonical_correction(np.asarray(parents), np.asarray(rest_positions, dtype=np.float64), idx, set(names))


def solved_motion(joints: np.ndarray, joint_rotations: np.ndarray, names, parents, rest_positions: np.ndarray,
                  fps: float, name: str = "", source: str = "") -> Motion:
    """A :class:`Motion` on a T-pose rest skeleton (metres, Z-up) that reproduces the solved frames.

    joints (T, J, 3) metres; joint_rotations (T, J, 3, 3) global, relative to the rest pose ``rest_positions``.
    """
    names = list(names)
    parents = np.asarray(parents, dtype=np.int64)
    joints = np.asarray(joints, dtype=np.float64)
    q = orthonormalise(np.asarray(joint_rotations, dtype=np.float64))
    h = np.asarray(rest_positions, dtype=np.float64)
    ct = tpose_correction(names, parents, h)
    lengths = robust_bone_lengths(joints, parents)
    nj = len(names)
    offsets = np.zeros((nj, 3))
    for j in range(1, nj):
        p = parents[j]
        v = ct[p] @ (h[j] - h[p])
        n = np.linalg.norm(v)
        offsets[j] = v * (lengths[j] / n) if n > 1e-6 else v
    offsets[np.abs(offsets) < 1e-12] = 0.0  # no "-0.000000" in the file
    qt = q @ np.swapaxes(ct, -1, -2)[None]  # global rotations relative to the T-pose
    local = np.empty_like(qt)
    local[:, 0] = qt[:, 0]
    local[:, 1:] = np.swapaxes(qt[:, parents[1:]], -1, -2) @ qt[:, 1:]
    ends = {}
    children = {int(p) for p in parents[1:]}
    for j in range(nj):
        if j in children:
            continue
        d = offsets[j]
        n = np.linalg.norm(d)
        direction = d / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])
        ends[j] = direction * float(np.clip(0.5 * n, 0.02, 0.1))
    sk = Skeleton(names, parents, offsets, None, ends)
    return Motion(sk, local, joints[:, 0].copy(), float(fps), name=name, source=source, meta={"scale": 0.01})


def write_solved_bvh(path: str | os.PathLike, motion: Motion, units: str = "cm") -> None:
    """Write ``motion`` as BVH: Y-up, ``Zrotation Xrotation Yrotation`` channels, ``units`` (cm, m or mm)."""
    if units not in BVH_UNITS:
        raise ValueError(f"units must be one of {', '.join(BVH_UNITS)}")
    write_bvh(path, motion, channel_order="ZXY", up="y", scale=BVH_UNITS[units])
