"""Retarget a Motion from any supported skeleton onto a body's skeleton.

Both skeletons are matched to canonical joint names (occlu.retarget_maps). For every canonical joint both have, the
target bone takes the source bone's world-space rotation *relative to a reference pose*; a fixed per-bone rest
correction (the smallest rotation taking the target's rest bone direction onto the source's reference bone direction,
accumulated down the hierarchy; a full two-axis frame alignment at the root) makes the target's rest pose (anny's
A-pose) coincide with the source's reference pose (the CMU T-pose, or a file's T-pose first frame) first.
Target joints with no source counterpart keep their rest pose relative to their parent.

Root translation is scaled by the ratio of leg lengths so the feet keep pace with the floor, and shifted vertically so
the feet rest at their rest-pose height.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from occlu.errors import InputError
from occlu.retarget_maps import CHAIN_CHILD, load_map_yaml, resolve_map
from occlu.skeleton import Motion, Skeleton

_FOOT_JOINTS = ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")


@dataclass
class RetargetInfo:
    source_family: str
    target_family: str
    mapped: dict[str, str]  # target joint -> source joint
    reference: str
    scale: float  # root-translation scale (target leg length / source leg length)
    floor_shift: float  # metres added to the root height


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking direction ``a`` onto direction ``b`` (3x3)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = np.linalg.norm(v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # opposite: rotate 180 degrees about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k * ((1 - c) / s**2)


def _frame(up: np.ndarray, lateral: np.ndarray) -> np.ndarray:
    """Orthonormal frame (columns: lateral, forward, up) from an up vector and a left-right vector."""
    z = up / np.linalg.norm(up)
    x = lateral - z * np.dot(lateral, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _leg_length(pos: np.ndarray, idx: dict[str, int]) -> float:
    total = 0.0
    for side in ("Left", "Right"):
        chain = [f"{side}UpLeg", f"{side}Leg", f"{side}Foot"]
        total += sum(np.linalg.norm(pos[idx[b]] - pos[idx[a]]) for a, b in zip(chain, chain[1:]))
    return total / 2


def retarget(motion: Motion, target: Skeleton, *, source_map: str | None = None, target_family: str | None = None,
             reference: str | None = None, path: str | None = None) -> tuple[Motion, RetargetInfo]:
    """Retarget ``motion`` onto ``target``; returns the new Motion (on ``target``) and what was done.

    ``source_map``: a family name from occlu.retarget_maps.FAMILIES or a YAML map file; auto-detected when None.
    ``reference``: 'rest' (the skeleton's zero pose) or 'first-frame'; the family's default when None.
    """
    src = motion.skeleton
    if source_map is not None and source_map not in _families():
        spec = load_map_yaml(source_map)
        names = set(src.names)
        missing = [v for v in spec["joints"].values() if v not in names]
        if missing:
            raise InputError(source_map, "joints", f"source joint(s) not in {path or 'the motion'}: {', '.join(missing)}")
        s_fam, s_map, s_ref = "custom", spec["joints"], spec["reference"]
    else:
        s_fam, s_map, s_ref = resolve_map(src.names, source_map, path)
    t_fam, t_map, _ = resolve_map(target.names, target_family, "target skeleton")
    reference = reference or s_ref

    s_idx = {n: i for i, n in enumerate(src.names)}
    t_canon = {t_map[c]: c for c in t_map}  # target joint name -> canonical

    gs = motion.global_transforms()  # (T, Js, 4, 4)
    if reference == "first-frame":
        gs_ref = gs[0]
    elif reference == "rest":
        gs_ref = src.rest_global()
    else:
        raise InputError(path, "reference", f"must be 'rest' or 'first-frame', got {reference!r}")
    rs, rs_ref, ps_ref = gs[..., :3, :3], gs_ref[:, :3, :3], gs_ref[:, :3, 3]

    gt0 = target.rest_global()
    rt0, pt0 = gt0[:, :3, :3], gt0[:, :3, 3]
    t_idx = {n: i for i, n in enumerate(target.names)}

    def sidx(canon):
        name = s_map.get(canon)
        return None if name is None else s_idx[name]

    def tidx(canon):
        name = t_map.get(canon)
        return None if name is None else t_idx[name]

    # --- rest correction, down the target hierarchy -------------------------------------------------------------
    nt = target.num_joints
    corr = np.zeros((nt, 3, 3))
    source_of = np.full(nt, -1)
    for j in range(nt):
        canon = t_canon.get(target.names[j])
        si = sidx(canon) if canon else None
        if si is not None:
            source_of[j] = si
        p = target.parents[j]
        if p < 0:
            up_t = pt0[tidx("Head")] - pt0[j]
            up_s = ps_ref[sidx("Head")] - ps_ref[sidx("Hips")]
            lat_t = pt0[tidx("LeftUpLeg")] - pt0[tidx("RightUpLeg")]
            lat_s = ps_ref[sidx("LeftUpLeg")] - ps_ref[sidx("RightUpLeg")]
            corr[j] = _frame(up_s, lat_s) @ _frame(up_t, lat_t).T
            continue
        acc = corr[p]
        corr[j] = acc
        if si is None:
            continue
        child = CHAIN_CHILD.get(canon)
        while child is not None and (tidx(child) is None or sidx(child) is None):
            child = CHAIN_CHILD.get(child)
        if child is None:
            continue
        v_t = acc @ (pt0[tidx(child)] - pt0[j])
        v_s = ps_ref[sidx(child)] - ps_ref[si]
        if np.linalg.norm(v_t) > 1e-6 and np.linalg.norm(v_s) > 1e-6:
            corr[j] = rotation_between(v_t, v_s) @ acc
    r_ref = corr @ rt0  # target's reference-pose global rotations

    # --- per-frame global rotations, then local ---------------------------------------------------------------
    nf = motion.num_frames
    rt = np.zeros((nf, nt, 3, 3))
    for j in range(nt):
        si = source_of[j]
        if si >= 0:
            rt[:, j] = rs[:, si] @ (rs_ref[si].T @ r_ref[j])
        else:
            p = target.parents[j]
            rt[:, j] = rt[:, p] @ (r_ref[p].T @ r_ref[j])
    rest_rot = target.rest_rotations_or_identity()
    local = np.empty_like(rt)
    local[:, 0] = rest_rot[0].T @ rt[:, 0]
    par = target.parents[1:]
    local[:, 1:] = np.swapaxes(rest_rot[1:], -1, -2)[None] @ np.swapaxes(rt[:, par], -1, -2) @ rt[:, 1:]

    # --- root translation: leg-length scale, feet on the floor ------------------------------------------------
    s_pos_idx = {c: sidx(c) for c in ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot")}
    t_pos_idx = {c: tidx(c) for c in s_pos_idx}
    scale = _leg_length(pt0, t_pos_idx) / max(_leg_length(ps_ref, s_pos_idx), 1e-9)
    src_root = gs[:, s_idx[s_map["Hips"]], :3, 3]
    root = scale * src_root
    out = Motion(target, local, root, motion.fps, name=motion.name, source=motion.source)
    feet = [tidx(c) for c in _FOOT_JOINTS if tidx(c) is not None]
    z = out.joint_positions()[:, feet, 2].min(axis=1)
    rest_floor = pt0[feet, 2].min()
    shift = float(rest_floor - np.percentile(z, 2))
    root[:, 2] += shift
    out.root_translation = root
    mapped = {target.names[j]: src.names[source_of[j]] for j in range(nt) if source_of[j] >= 0}
    return out, RetargetInfo(s_fam, t_fam, mapped, reference, float(scale), shift)


def _families():
    from occlu.retarget_maps import FAMILIES
    return FAMILIES
