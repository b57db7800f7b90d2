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
from occlu.motion.retarget import canonical_correction
from occlu.core.skeleton import Motion, Skeleton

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


def take_rest_offsets(joints: np.ndarray, joint_rotations: np.ndarray, parents) -> np.ndarray:
    """(J, 3) the take's own rest bone vectors ``h_j - h_parent``: per-component median over frames of
    ``Q_parent^T (p_j - p_parent)`` (how the checkpoint's ``rest_offsets`` are measured on training data)."""
    p = np.asarray(joints, dtype=np.float64)
    q = np.asarray(joint_rotations, dtype=np.float64)
    out = np.zeros((len(parents), 3))
    for j, par in enumerate(parents):
        if par >= 0:
            v = np.einsum("tji,tj->ti", q[:, par], p[:, j] - p[:, par])
            v = v[np.isfinite(v).all(-1)]
            out[j] = np.median(v, axis=0) if len(v) else 0.0
    return out


def orthonormalise(r: np.ndarray) -> np.ndarray:
    """Nearest rotation matrices (SVD, det +1) of (..., 3, 3)."""
    u, _, vt = np.linalg.svd(r)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= d[..., None]
    return u @ vt


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3, 3) smallest rotations taking directions a (T, 3) onto b (T, 3) (identity where either is ~0)."""
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    v = np.cross(a, b)
    c = np.einsum("ti,ti->t", a, b)
    k = np.zeros(a.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    f = 1.0 / np.maximum(1.0 + c, 1e-9)
    r = np.eye(3) + k + k @ k * f[..., None, None]
    flip = c < -0.9999  # (anti-)parallel: half a turn about an axis perpendicular to a
    if flip.any():
        ax = np.cross(a[flip], [1.0, 0.0, 0.0])
        weak = np.linalg.norm(ax, axis=-1) < 1e-3
        ax[weak] = np.cross(a[flip][weak], [0.0, 1.0, 0.0])
        ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
        r[flip] = 2 * np.einsum("ti,tj->tij", ax, ax) - np.eye(3)
    return orthonormalise(r)


def fit_rotations_to_joints(global_rot: np.ndarray, joints: np.ndarray, offsets: np.ndarray, parents) -> np.ndarray:
    """Correct global rotations (T, J, 3, 3) so that every bone points where the predicted joints say.

    For a joint with one child bone: the smallest rotation taking ``R_j o_child`` onto ``p_child - p_j`` (the
    predicted twist is kept); with several child bones: the Kabsch fit of all of them. Leaves keep their rotation.
    FK with the corrected rotations then reproduces the joints up to bone-length differences, whatever the
    model's rotation/position disagreement.
    """
    r = np.array(global_rot, dtype=np.float64)
    p = np.asarray(joints, dtype=np.float64)
    parents = np.asarray(parents)
    for j in range(len(parents)):
        kids = [c for c in np.nonzero(parents == j)[0] if np.linalg.norm(offsets[c]) > 1e-6]
        if not kids:
            continue
        d = np.einsum("tab,kb->tka", r[:, j], offsets[kids])  # predicted bone vectors
        tgt = p[:, kids] - p[:, j, None]
        ok = np.isfinite(tgt).all((-1, -2))
        if len(kids) == 1:
            fix = _min_rotation(d[:, 0], np.where(ok[:, None], tgt[:, 0], d[:, 0]))
        else:
            w = np.linalg.norm(offsets[kids], axis=-1)
            dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
            tn = tgt / np.maximum(np.linalg.norm(tgt, axis=-1, keepdims=True), 1e-12)
            h = np.einsum("k,tka,tkb->tab", w, dn, np.where(ok[:, None, None], tn, dn))
            u, _, vt = np.linalg.svd(h)
            sgn = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
            dm = np.broadcast_to(np.eye(3), h.shape).copy()
            dm[:, 2, 2] = sgn
            fix = np.swapaxes(vt, -1, -2) @ dm @ np.swapaxes(u, -1, -2)
        r[:, j] = fix @ r[:, j]
    return r


def tpose_correction(names, parents, rest_positions: np.ndarray) -> np.ndarray:
    """(J, 3, 3) world corrections taking the rest pose onto the canonical T-pose (see occlu.motion.retarget)."""
    idx = {n: i for i, n in enumerate(names)}
    return canonical_correction(np.asarray(parents), np.asarray(rest_positions, dtype=np.float64), idx, set(names))


def solved_motion(joints: np.ndarray, joint_rotations: np.ndarray, names, parents,
                  rest_positions: np.ndarray | None, fps: float, name: str = "", source: str = "",
                  fit_joints: bool = True) -> Motion:
    """A :class:`Motion` on a T-pose rest skeleton (metres, Z-up) that reproduces the solved frames.

    joints (T, J, 3) metres; joint_rotations (T, J, 3, 3) global, relative to the model's rest pose.
    rest_positions (J, 3): that rest pose's joint positions (the checkpoint's, :func:`rest_joint_positions`);
    ``None`` measures it from the take itself (:func:`take_rest_offsets`), which follows the subject's proportions
    and the model's own conventions, so FK of the result reproduces the predicted joints more closely.
    fit_joints: correct the rotations so the bones point at the predicted joints (:func:`fit_rotations_to_joints`).
    """
    names = list(names)
    parents = np.asarray(parents, dtype=np.int64)
    joints = np.asarray(joints, dtype=np.float64)
    q = orthonormalise(np.asarray(joint_rotations, dtype=np.float64))
    if rest_positions is None:
        rest_positions = rest_joint_positions(take_rest_offsets(joints, q, parents), parents)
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
    if fit_joints:
        qt = fit_rotations_to_joints(qt, joints, offsets, parents)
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
