"""Retarget a Motion from any supported skeleton onto a body's skeleton.

Both skeletons are matched to canonical joint names: by a built-in map (occlu.motion.retarget_maps) where one names the
skeleton, else by the automatic humanoid mapping (occlu.motion.humanoid_map; :func:`source_joint_map` says which and
how). For every canonical joint both have, the target bone takes the source bone's world-space rotation *relative to a
reference pose*; a fixed per-bone rest correction (the smallest rotation taking the target's rest bone direction onto
the source's reference bone direction, accumulated down the hierarchy; a full two-axis frame alignment at the root)
makes the target's rest pose (anny's A-pose) coincide with the source's reference pose (the CMU T-pose, or a file's
T-pose first frame) first. Target joints with no source counterpart keep their rest pose relative to their parent.

Root translation is scaled by the ratio of leg lengths so the feet keep pace with the floor, and shifted vertically so
the feet rest at their rest-pose height.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from occlu.core.errors import InputError
from occlu.motion.humanoid_map import HumanoidMap, map_skeleton
from occlu.motion.retarget_maps import CHAIN_CHILD, FAMILIES, load_map_yaml, match_family, resolve_map
from occlu.core.skeleton import Motion, Skeleton

#: ``source_map`` value that asks for the automatic humanoid mapping even where a built-in map fits
AUTO_MAP = "auto"

_FOOT_JOINTS = ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")


@dataclass
class RetargetInfo:
    source_family: str
    target_family: str
    mapped: dict[str, str]  # target joint -> source joint
    reference: str
    scale: float  # root-translation scale (target leg length / source leg length)
    floor_shift: float  # metres added to the root height
    auto_map: HumanoidMap | None = None  # what the automatic mapping found (source_family 'auto'), else None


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


# canonical T-pose: the direction from each canonical joint towards its chain child (facing -Y, left = +X, up = +Z)
_X, _Z, _FWD = np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, -1.0, 0])
CANONICAL_DIRECTION = {
    "LeftUpLeg": -_Z, "LeftLeg": -_Z, "LeftFoot": _FWD, "RightUpLeg": -_Z, "RightLeg": -_Z, "RightFoot": _FWD,
    "LowerBack": _Z, "Spine": _Z, "Spine1": _Z, "Neck": _Z, "Neck1": _Z,
    "LeftShoulder": _X, "LeftArm": _X, "LeftForeArm": _X, "LeftHand": _X, "LeftFingerBase": _X,
    "RightShoulder": -_X, "RightArm": -_X, "RightForeArm": -_X, "RightHand": -_X, "RightFingerBase": -_X,
}
_TPOSE_CHECK = ("LeftArm", "LeftForeArm", "RightArm", "RightForeArm", "LeftUpLeg", "LeftLeg", "RightUpLeg",
                "RightLeg", "Spine1")
AUTO_REST_OK_DEG = 25.0  # 'auto' keeps the skeleton's rest pose as reference when it is this close to a T-pose


def _root_frame(pos: np.ndarray, idx: dict[str, int]) -> np.ndarray:
    """The pelvis frame of a reference pose. A pose standing upright (hips->head within 30 degrees of +Z) takes the
    world's up axis: the head's lean over the hips is spine posture, which differs between skeletons (anny's head is
    ~3 deg forward, CMU's ~2 deg back) and must not tilt the pelvis. Otherwise (a lying rest pose) hips->head is up."""
    up = pos[idx["Head"]] - pos[idx["Hips"]]
    if up[2] > np.cos(np.radians(30.0)) * np.linalg.norm(up):
        up = np.array([0.0, 0.0, 1.0])
    return _frame(up, pos[idx["LeftUpLeg"]] - pos[idx["RightUpLeg"]])


def _chain_child(canon: str, present) -> str | None:
    child = CHAIN_CHILD.get(canon)
    while child is not None and child not in present:
        child = CHAIN_CHILD.get(child)
    return child


def tpose_error(pos: np.ndarray, idx: dict[str, int]) -> float:
    """Mean angle (degrees) between a pose's limb/spine directions and the canonical T-pose, after turning the pose
    to face -Y. ``pos`` (J, 3) world joint positions, ``idx`` canonical name -> joint index."""
    facing = _root_frame(pos, idx)
    errs = []
    for c in _TPOSE_CHECK:
        child = _chain_child(c, idx)
        if c in idx and child is not None:
            v = facing.T @ (pos[idx[child]] - pos[idx[c]])
            n = np.linalg.norm(v)
            if n > 1e-9:
                errs.append(np.degrees(np.arccos(np.clip(v @ CANONICAL_DIRECTION[c] / n, -1, 1))))
    return float(np.mean(errs)) if errs else 180.0


def canonical_correction(parents: np.ndarray, pos: np.ndarray, idx: dict[str, int], common: set[str],
                         directions: dict | None = None) -> np.ndarray:
    """World rotations (J, 3, 3) that bring a skeleton posed at ``pos`` into the canonical T-pose: at the root a
    frame alignment (up = world up for an upright pose, lateral = right hip->left hip), then, down the hierarchy,
    the smallest rotation taking each bone (rotated by its parent's correction) onto its canonical direction
    (``directions``, default CANONICAL_DIRECTION). Bones are measured towards the next canonical joint in
    ``common`` (present in both skeletons), so both sides use the same bones."""
    directions = CANONICAL_DIRECTION if directions is None else directions
    canon_of = {}
    for c, j in idx.items():
        canon_of.setdefault(j, c)
    corr = np.zeros((len(parents), 3, 3))
    for j, p in enumerate(parents):
        if p < 0:
            corr[j] = _root_frame(pos, idx).T
            continue
        corr[j] = corr[p]
        c = canon_of.get(j)
        if c is None or c not in common or c not in directions:
            continue
        child = _chain_child(c, common)
        if child is None:
            continue
        v = corr[p] @ (pos[idx[child]] - pos[j])
        if np.linalg.norm(v) > 1e-6:
            corr[j] = rotation_between(v, directions[c]) @ corr[p]
    return corr


def _leg_length(pos: np.ndarray, idx: dict[str, int]) -> float:
    total = 0.0
    for side in ("Left", "Right"):
        chain = [f"{side}UpLeg", f"{side}Leg", f"{side}Foot"]
        total += sum(np.linalg.norm(pos[idx[b]] - pos[idx[a]]) for a, b in zip(chain, chain[1:]))
    return total / 2


def retarget(motion: Motion, target: Skeleton, *, source_map: str | None = None, target_family: str | None = None,
             reference: str | None = None, path: str | None = None) -> tuple[Motion, RetargetInfo]:
    """Retarget ``motion`` onto ``target``; returns the new Motion (on ``target``) and what was done.

    ``source_map``: a family name from occlu.motion.retarget_maps.FAMILIES, ``'auto'`` or a YAML map file;
    detected when None (see :func:`source_joint_map`).
    ``reference``: the source pose taken as its T-pose: 'rest' (the skeleton's zero pose), 'first-frame', or
    'auto' (the default: the rest pose when it is within 25 degrees of a T-pose, else whichever of the two is
    closer). Either way both skeletons are then rotated bone by bone into one canonical T-pose, so the choice only
    affects the twist of the bones about their own axes, never where the joints go.
    """
    src = motion.skeleton
    s_fam, s_map, s_ref, auto = source_joint_map(src, source_map, path)
    t_fam, t_map, _ = resolve_map(target.names, target_family, "target skeleton")
    reference = reference or s_ref

    s_idx = {n: i for i, n in enumerate(src.names)}
    t_canon = {t_map[c]: c for c in t_map}  # target joint name -> canonical

    gs = motion.global_transforms()  # (T, Js, 4, 4)
    s_idx_of = {c: s_idx[n] for c, n in s_map.items()}
    t_idx = {n: i for i, n in enumerate(target.names)}
    t_idx_of = {c: t_idx[n] for c, n in t_map.items()}
    candidates = {"rest": src.rest_global(), "first-frame": gs[0]}
    if reference == "auto":
        scores = {k: tpose_error(g[:, :3, 3], s_idx_of) for k, g in candidates.items()}
        reference = "rest" if scores["rest"] < AUTO_REST_OK_DEG else min(scores, key=scores.get)
    if reference not in candidates:
        raise InputError(path, "reference", f"must be 'auto', 'rest' or 'first-frame', got {reference!r}")
    gs_ref = candidates[reference]
    ps_ref = gs_ref[:, :3, 3]
    rs = gs[..., :3, :3]

    # both skeletons are brought into one canonical T-pose; the per-frame mapping is relative to those poses
    common = set(s_idx_of) & set(t_idx_of)
    gt0 = target.rest_global()
    directions = CANONICAL_DIRECTION
    s_corr = canonical_correction(src.parents, gs_ref[:, :3, 3], s_idx_of, common, directions)
    t_corr = canonical_correction(target.parents, gt0[:, :3, 3], t_idx_of, common, directions)
    rs_ref = s_corr @ gs_ref[:, :3, :3]  # source's canonical-T-pose global rotations
    r_ref = t_corr @ gt0[:, :3, :3]  # target's
    pt0 = gt0[:, :3, 3]
    nt = target.num_joints
    source_of = np.full(nt, -1)
    for c in common:
        if t_map[c] in t_canon and t_canon[t_map[c]] == c:
            source_of[t_idx_of[c]] = s_idx_of[c]

    def tidx(canon):
        return t_idx_of.get(canon)

    def sidx(canon):
        return s_idx_of.get(canon)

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
    return out, RetargetInfo(s_fam, t_fam, mapped, reference, float(scale), shift, auto)


def source_joint_map(skeleton: Skeleton, source_map: str | None = None,
                     path: str | None = None) -> tuple[str, dict[str, str], str, HumanoidMap | None]:
    """Which source joint plays each canonical joint: ``(family, {canonical: source joint}, reference, auto)``.

    ``source_map`` None: the built-in map that names every required joint of ``skeleton``; when none does, the
    automatic humanoid mapping (family ``'auto'``; ``auto`` is then its :class:`HumanoidMap`, the report of what
    it matched and how). ``'auto'``: the automatic mapping even where a built-in map fits. A family name: that
    map. Anything else: a YAML map file. A skeleton nothing maps raises one InputError naming the joints that could
    not be placed.
    """
    if source_map == AUTO_MAP:
        auto = map_skeleton(skeleton).require(path, builtin_tried=False)
        return AUTO_MAP, auto.joints, "auto", auto
    if source_map is not None and source_map not in FAMILIES:
        spec = load_map_yaml(source_map)
        names = set(skeleton.names)
        missing = [v for v in spec["joints"].values() if v not in names]
        if missing:
            raise InputError(source_map, "joints",
                             f"source joint(s) not in {path or 'the motion'}: {', '.join(missing)}")
        return "custom", spec["joints"], spec["reference"], None
    if source_map is not None:
        return (*resolve_map(skeleton.names, source_map, path), None)
    fam, mapping, reference, missing = match_family(skeleton.names, None, path)
    if not missing:
        return fam, mapping, reference, None
    auto = map_skeleton(skeleton).require(path)
    return AUTO_MAP, auto.joints, "auto", auto
