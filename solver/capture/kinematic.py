"""Subject calibration and a batched kinematic fit of a marker capture onto a skeleton (pure arrays: numpy, scipy,
torch; no file formats, no CLI).

Model
-----
Skeleton: ``J`` joints with ``parents`` (J,) (-1 for the root; parents precede children). A pose is a root
translation (3,) and global joint rotations ``R`` (J, 3, 3); forward kinematics::

    p_root = translation,    p_j = p_parent(j) + R_parent(j) @ offsets[j]

with ``offsets`` (J, 3) the subject's constant bone vectors in the parent's frame. Marker ``m`` rides bone
``b = marker_bones[m]`` (a joint index) with a constant offset ``o_m`` in that bone's frame::

    x_m = p_b + R_b @ marker_offsets[m]

Rotations follow the convention of the network's output (global rotations relative to the model's rest pose), so
the network's joints and rotations are a valid initial pose.

Pipeline (:func:`solve_kinematic` = :func:`calibrate` + :func:`fit_take`)
---------------------------------------------------------------------------
1. :func:`calibrate` — subject calibration from the take itself (optionally with a static trial) on
   ``calib_frames`` evenly spread frames: bone offsets (J, 3) and marker offsets (M, 3). Unknown marker bones (-1)
   are first assigned by rigidity (:func:`assign_bones_by_rigidity`). Starting values are measured on the network's
   output; then a pose fit (below, without temporal terms), one linear least-squares solve of (per-frame root
   translations, bone offsets, marker offsets) given the rotations, and a few Levenberg-Marquardt iterations of
   poses *and* offsets together (a small bundle adjustment: the frames' blocks are eliminated onto the offsets by a
   Schur complement). Plain alternation converges slowly along the joint-centre / marker-offset trade-off, the
   joint refinement does not. Joints without markers keep the network's bone vectors (tight prior), and the root's
   place among the pelvis markers (which markers alone leave free) is tied to the network's root. With a body-shape
   prior (``shape``, :mod:`solver.capture.shape_prior`) the bone and marker offsets it covers are pulled to the body
   bank's joint Gaussian instead of one by one to the network's values (a Student-t per row in the joint
   refinement), and joints without markers take its mean given the calibrated rest.
2. :func:`fit_take` — all frames at once: damped Gauss-Newton (Levenberg-Marquardt with a per-frame damping and
   per-frame step acceptance) over root translation + world-frame rotation increments of every joint that carries
   markers or has marked descendants, bone offsets fixed. Each frame's normal equations are solved exactly in O(J)
   by eliminating the kinematic tree from the leaves to the root (6x6 node blocks in (position, rotation),
   closed-form 3x3 inverses), each frame in scalar numba code (:mod:`solver.capture.pose_step`), so the cost is
   linear in frames and joints. Terms:

   * Geman-McClure robust distances of predicted to visible markers, the scale annealed from 10 cm to 2 cm, so
     shifted or mislabelled samples lose their pull;
   * a temporal smoothness term (predicted markers and joints pulled to the midpoint of their neighbours, a
     Laplacian spring re-linearised every iteration; weak by default: the hold-out prefers it so);
   * the network as soft prior: its local rotations (smoothed over a few frames), weakly everywhere, more strongly
     where a segment has fewer than 3 visible markers, and for joints without markers that position marked
     descendants (LHipJoint, LowerBack, Neck1 ...); its joint positions, very weakly where a segment has fewer than
     3 visible markers (stronger priors measured worse on the hold-out);
   * where a segment's rotation is under-determined in a frame (fewer than two anchors besides its joint: visible
     markers, children whose subtree has a visible marker), its local rotation is pulled to the slerp of the fitted
     local rotation between the nearest determined frames (a rigid-body fill in joint space, re-linearised).

   Joints with neither markers nor marked descendants (fingers, toes, end effectors) keep the network's local
   rotation and bone vector. Where the take jumps (``cuts``, :mod:`solver.capture.segments`), neither the
   smoothness term, the gap fill of local rotations nor the smoothing of the prior reaches across the jump.
3. Outputs (:class:`KinematicFit`): joints, global rotations, root translation, the skeleton's predicted markers
   for every marker and frame, ``gap_markers`` (:func:`bridge_gaps`: the skeleton's residual at a gap's edges
   carried across it), the calibration, per-marker residual stats (:func:`residual_stats`) and iteration / timing
   info. Measured samples are never part of the returned predictions: a caller that outputs gap-filled data keeps
   the measured samples bit-exact and uses ``gap_markers`` only for the gaps.

Units are the caller's (metres in this project); the ``sigma_*`` / ``robust_*`` defaults of
:class:`KinematicConfig` assume metres.
"""
from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
import torch

from solver.capture import pose_step
from solver.capture import shape_prior as shape_prior_mod
from solver.capture.segments import find_cuts, segment_ids
from solver.capture.smoothing import smooth_rotations
from solver.threads import torch_threads

__all__ = [
    "KinematicConfig", "Calibration", "KinematicFit", "StaticTrial",
    "marker_bone_indices", "forward_kinematics", "marker_positions", "bone_offsets_from_poses",
    "assign_bones_by_rigidity", "calibrate", "fit_take", "solve_kinematic", "residual_stats", "bridge_gaps",
    "torch_threads",
]

_DT = torch.float64


# ------------------------------------------------------------------------------------------------ configuration

@dataclass(frozen=True)
class KinematicConfig:
    """Weights are inverse variances of residuals in the caller's length unit (defaults: metres, 120 Hz)."""

    sigma_marker: float = 0.01  #: nominal marker residual (data term weight 1/sigma^2)
    robust_start: float = 0.10  #: Geman-McClure scale at the first iteration
    robust_final: float = 0.02  #: ... annealed geometrically to this by ``robust_anneal`` of the iterations
    robust_anneal: float = 0.3
    sigma_smooth: float = 0.01  #: |x_t - (x_{t-1} + x_{t+1}) / 2| of predicted markers and joints at 120 Hz
    #: (the smoothness term's scale; 0: off)
    smooth_fps: float = 120.0  #: frame rate ``sigma_smooth`` refers to (scaled by (smooth_fps / fps)^2)
    smooth_start: float = 0.5  #: fraction of the iterations run before the smoothness term and the gap fill of
    #: local rotations are switched on (both are re-linearised around the current fit)
    sigma_joint_prior: float = 0.3  #: joint position vs the network where the segment has < 3 visible markers
    sigma_rot_sparse: float = 1.0  #: rad, local rotation vs the network where the segment has < 3 visible markers
    sigma_rot_sparse_shape: float = 1.5  #: rad, ``sigma_rot_sparse`` where the calibration keeps the body-shape
    #: prior (solver.capture.take: its calibration with the prior and the fits after it); on the two generated
    #: validation sets (docs/mocap_solve.md) JPE / constrained JOE 1.055 / 9.29, 1.012 / 8.43 with 1.0 -> 0.990 / 9.14,
    #: 0.948 / 8.39 with 1.5 (2.0: 0.977 / 9.22, 0.932 / 8.56; 3.0: 0.984 / 9.47, 0.928 / 9.02)
    sigma_rot_dense: float = 3.0  #: rad, the same where the segment has >= 3 visible markers (keeps it regular)
    sigma_rot_unmarked: float = 0.3  #: rad, local rotation vs the network for joints without markers
    sigma_rot_gap: float = 0.05  #: rad, local rotation of a segment the frame leaves under-determined vs the
    #: slerp of its fitted local rotation between the nearest determined frames (0: off)
    gap_max_frames: int = 240  #: longer under-determined runs get the network prior only
    min_visible_segment: int = 3  #: a segment with fewer visible markers gets the network prior
    iterations: int = 10  #: Gauss-Newton iterations of the full-take fit
    warm_iterations: int = 4  #: ... of a fit started from a fit of the same take with fewer samples (fit_take's warm)
    damping: float = 1e-3  #: initial Levenberg-Marquardt damping (relative to the normal equations' diagonal)
    # calibration
    calib_frames: int = 100  #: frames of the take used for calibration (evenly spread)
    calib_rounds: int = 1  #: alternations pose fit / linear calibration before the joint refinement
    calib_iterations: int = 8  #: Gauss-Newton iterations per calibration pose fit
    calib_joint_iterations: int = 6  #: Levenberg-Marquardt iterations of poses and offsets together
    sigma_offset_prior: float = 0.03  #: bone offsets vs their initial value (network bone vectors)
    sigma_offset_unmarked: float = 0.003  #: the same for joints without markers (no data places their centre)
    sigma_root_prior: float = 0.05  #: calibration: root joint vs the network's (fixes where the root sits among
    #: the pelvis markers, which the markers alone leave free)
    prior_smooth_frames: float = 2.0  #: Gaussian sigma (frames) of the temporal smoothing of the network's
    #: rotations before they serve as initialisation and prior (a per-frame network jitters)
    sigma_marker_offset_prior: float = 0.1  #: marker offsets vs their initial value
    #: whether the caller (solver.capture.take) calibrates with the body-bank shape prior
    #: (solver.capture.shape_prior) where the skeleton is the bank's; it replaces the two pulls above on the offsets
    #: it covers. "on": always; "auto" (the default): calibrate without it first, and with it only where the take's
    #: landmarks are near it (take.PRE_CHECK_MEDIAN_U), keeping that only where they conform after it (their median
    #: discrepancy, shape_prior.CONFORMING_MEDIAN_U); "off": never. It puts the joints where the bank's bodies have
    #: them (synthetic takes: JPE 2.0 -> 0.9 cm); real captures place markers differently from the packaged
    #: layouts, and there it fits their markers less well, so "auto" leaves every shared real capture without it
    #: (docs/mocap_solve.md, "The body-shape prior")
    shape_prior: str = "auto"
    shape_floor: float = 0.002  #: m, isotropic spread added to every landmark's offset in the shape prior (on two
    #: generated validation sets, DAZ/HDM05/CMU-AMC motions and the built-in motions with seed 12: 5 mm -> JPE
    #: 1.159 / 1.055 cm, 4 mm 1.121 / 1.031, 3 mm 1.085 / 1.013, 2 mm 1.055 / 1.012, 1.5 mm 1.046 / 1.028, 1 mm
    #: 1.043 / 1.041; docs/mocap_solve.md)
    shape_bone_floor: float = 0.002  #: m, the same for bone offsets
    shape_check_floor: float = 0.005  #: m, the isotropic spread of the Gaussian that the conformity check
    #: (``shape_median_u``, ``--shape-prior auto``) measures the calibrated landmarks with: the value its threshold
    #: (shape_prior.CONFORMING_MEDIAN_U) was measured at, kept apart from the fit's ``shape_floor``
    shape_nu: float = 3.0  #: degrees of freedom of the shape prior's Student-t reweighting per row (0: Gaussian)
    outlier_mm: float = 30.0  #: residual_stats: a visible sample further than this (mm) counts as an outlier
    bridge_max: float = 0.05  #: gap_markers: a gap-edge residual larger than this is not carried into the gap
    bridge_decay_frames: float = 120.0  #: gap_markers: a one-sided (take-edge) residual fades with this time
    #: constant (frames)
    threads: int | None = 1  #: torch intra-op threads while calibrating / fitting (restored afterwards); the
    #: work is many small batched ops, for which one thread measured fastest on 2 cores; None: leave as is


@dataclass
class Calibration:
    """Subject calibration: bone offsets (J, 3) in the parent's frame (root row unused), marker offsets (M, 3) in
    their bone's frame (NaN for a marker that could not be calibrated), marker bones (M,) (-1: unassigned)."""

    offsets: np.ndarray
    marker_offsets: np.ndarray
    marker_bones: np.ndarray
    info: dict = field(default_factory=dict)


@dataclass
class StaticTrial:
    """An extra trial (e.g. a T-pose) to calibrate from: observed (T, M, 3) NaN where missing, visible (T, M), and
    an initial pose for it (the network's joints (T, J, 3) and global rotations (T, J, 3, 3))."""

    observed: np.ndarray
    visible: np.ndarray
    joints: np.ndarray
    rotations: np.ndarray


@dataclass
class KinematicFit:
    """The fitted take. ``markers`` are the skeleton's predictions for every marker and frame (NaN only for markers
    without a bone or offset); ``gap_markers`` are the better predictions *for missing samples*. Measured samples
    are not copied in: a caller that writes gap-filled data keeps them bit-exact and takes ``gap_markers`` for the
    gaps only."""

    joints: np.ndarray  # (T, J, 3)
    rotations: np.ndarray  # (T, J, 3, 3) global
    translation: np.ndarray  # (T, 3) root translation (= joints[:, root])
    markers: np.ndarray  # (T, M, 3) predicted by the skeleton, every marker and frame
    gap_markers: np.ndarray  # (T, M, 3) predictions for gaps: `markers` + the skeleton's residual at the gap's
    #: edges carried across the gap (bridge_gaps); equal to `markers` on visible samples
    calibration: Calibration
    residuals: dict  # residual_stats(...) on the visible samples
    info: dict  # iterations, timings, cost history


# ------------------------------------------------------------------------------------------------ small helpers

def marker_bone_indices(marker_to_bone: dict, marker_names, joint_names) -> np.ndarray:
    """(M,) joint index of each marker's bone from a ``{marker_name: bone_name}`` dict; -1 for a marker the dict
    lacks. Names compare case-insensitively. ValueError for a bone name that is not a joint."""
    jidx = {str(n).upper(): i for i, n in enumerate(joint_names)}
    lookup = {str(k).upper(): v for k, v in marker_to_bone.items()}
    out = np.full(len(marker_names), -1, dtype=np.int64)
    for i, name in enumerate(marker_names):
        bone = lookup.get(str(name).upper())
        if bone is None:
            continue
        j = jidx.get(str(bone).upper())
        if j is None:
            raise ValueError(f"marker {name!r}: bone {bone!r} is not a joint of the skeleton")
        out[i] = j
    return out


def _check_parents(parents) -> np.ndarray:
    par = np.asarray(parents, dtype=np.int64)
    if par.ndim != 1 or len(par) == 0:
        raise ValueError("parents must be a non-empty (J,) array")
    if par[0] != -1 or (par[1:] < 0).any() or (par[1:] >= np.arange(1, len(par))).any():
        raise ValueError("parents must have the root first (-1) and every parent before its children")
    return par


def forward_kinematics(translation, rotations, offsets, parents):
    """Joint positions (..., J, 3) from root translation (..., 3), global rotations (..., J, 3, 3) and bone offsets
    (J, 3). numpy in, numpy out; torch in, torch out."""
    par = _check_parents(parents)
    is_np = not isinstance(rotations, torch.Tensor)
    r = torch.as_tensor(np.asarray(rotations, dtype=np.float64)) if is_np else rotations
    tr = torch.as_tensor(np.asarray(translation, dtype=np.float64)) if is_np else translation
    off = torch.as_tensor(np.asarray(offsets, dtype=np.float64), dtype=r.dtype) if not isinstance(
        offsets, torch.Tensor) else offsets.to(r.dtype)
    pos = [tr]
    for j in range(1, len(par)):
        p = par[j]
        pos.append(pos[p] + r[..., p, :, :] @ off[j])
    out = torch.stack(pos, dim=-2)
    return out.numpy() if is_np else out


def marker_positions(joints, rotations, marker_bones, marker_offsets):
    """(..., M, 3) marker positions ``p_b + R_b @ o_m``; NaN for markers with bone -1. numpy or torch."""
    is_np = not isinstance(joints, torch.Tensor)
    p = torch.as_tensor(np.asarray(joints, dtype=np.float64)) if is_np else joints
    r = torch.as_tensor(np.asarray(rotations, dtype=np.float64)) if is_np else rotations
    b = np.asarray(marker_bones, dtype=np.int64)
    o = torch.as_tensor(np.asarray(marker_offsets, dtype=np.float64), dtype=p.dtype) if not isinstance(
        marker_offsets, torch.Tensor) else marker_offsets.to(p.dtype)
    bb = torch.as_tensor(np.where(b >= 0, b, 0))
    x = p[..., bb, :] + (r[..., bb, :, :] @ o[..., None])[..., 0]
    if (b < 0).any():
        x = x.clone()
        x[..., torch.as_tensor(b < 0), :] = float("nan")
    return x.numpy() if is_np else x


def bone_offsets_from_poses(joints, rotations, parents) -> np.ndarray:
    """(J, 3) median bone vector of each joint in its parent's frame over frames (root row 0): the offsets a pose
    sequence (e.g. the network's output) implies."""
    par = _check_parents(parents)
    p = np.asarray(joints, dtype=np.float64)
    r = np.asarray(rotations, dtype=np.float64)
    out = np.zeros((len(par), 3))
    if len(par) > 1:
        ch = np.arange(1, len(par))
        v = np.einsum("tjki,tjk->tji", r[:, par[ch]], p[:, ch] - p[:, par[ch]])
        out[1:] = np.nanmedian(v, axis=0)
    return out


def _orthonormalise(r: np.ndarray) -> np.ndarray:
    """Nearest-ish rotation by Gram-Schmidt of the first two columns (vectorised; inputs are near-rotations)."""
    r = np.asarray(r, dtype=np.float64)
    a, b = r[..., :, 0], r[..., :, 1]
    a = a / np.linalg.norm(a, axis=-1, keepdims=True).clip(1e-12)
    b = b - (a * b).sum(-1, keepdims=True) * a
    b = b / np.linalg.norm(b, axis=-1, keepdims=True).clip(1e-12)
    return np.stack([a, b, np.cross(a, b)], axis=-1)


def _skew(v: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return torch.stack([torch.stack([z, -w, y], -1), torch.stack([w, z, -x], -1),
                        torch.stack([-y, x, z], -1)], -2)


def _expmap(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues: (..., 3) axis-angle -> (..., 3, 3)."""
    th = w.norm(dim=-1, keepdim=True)[..., None]
    k = _skew(w)
    small = th < 1e-8
    ths = torch.where(small, torch.ones_like(th), th)
    a = torch.where(small, 1.0 - th ** 2 / 6.0, torch.sin(ths) / ths)
    b = torch.where(small, 0.5 - th ** 2 / 24.0, (1.0 - torch.cos(ths)) / ths ** 2)
    eye = torch.eye(3, dtype=w.dtype).expand(k.shape)
    return eye + a * k + b * (k @ k)


def _logmap(r: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation -> (..., 3) axis-angle (accurate below ~179 degrees)."""
    s = torch.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1) / 2
    c = ((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]) - 1.0) / 2.0
    sn = s.norm(dim=-1)
    th = torch.atan2(sn, c.clamp(-1.0, 1.0))
    f = torch.where(sn > 1e-10, th / sn.clamp_min(1e-30), 1.0 + sn ** 2 / 6.0)
    return s * f[..., None]


def _gm_weight(r2: torch.Tensor, c: float) -> torch.Tensor:
    """Geman-McClure IRLS weight for squared residual r2 at scale c: 1 / (1 + r^2/c^2)^2."""
    return 1.0 / (1.0 + r2 / (c * c)) ** 2


def _gm_cost(r2: torch.Tensor, c: float) -> torch.Tensor:
    """Geman-McClure rho(r) = c^2 r^2 / (2 (c^2 + r^2)) (quadratic r^2/2 near 0, bounded by c^2/2)."""
    return 0.5 * c * c * r2 / (c * c + r2)


def _inputs(observed, visible) -> tuple[np.ndarray, np.ndarray]:
    obs = np.asarray(observed, dtype=np.float64)
    if obs.ndim != 3 or obs.shape[-1] != 3:
        raise ValueError(f"observed must be (T, M, 3), got {obs.shape}")
    vis = np.isfinite(obs).all(-1) if visible is None else (np.asarray(visible, dtype=bool) & np.isfinite(obs).all(-1))
    if vis.shape != obs.shape[:2]:
        raise ValueError(f"visible must be {obs.shape[:2]}, got {vis.shape}")
    return obs, vis


# ------------------------------------------------------------------------------------------------ skeleton structure

class _Tree:
    """Index structures of the fit: active joints (with markers or marked descendants), their depth levels."""

    def __init__(self, parents: np.ndarray, marker_bones: np.ndarray):
        self.parents = _check_parents(parents)
        j = len(self.parents)
        self.n_joints = j
        self.marker_bones = np.asarray(marker_bones, dtype=np.int64)
        marked = np.zeros(j, bool)
        marked[self.marker_bones[self.marker_bones >= 0]] = True
        self.marked = marked
        active = marked.copy()
        for k in range(j - 1, 0, -1):
            if active[k]:
                active[self.parents[k]] = True
        active[0] = True
        self.active = active
        self.act = np.flatnonzero(active)  # active joint ids in topological order
        self.node = np.full(j, -1, np.int64)
        self.node[self.act] = np.arange(len(self.act))
        self.node_parent = np.array([-1] + [self.node[self.parents[a]] for a in self.act[1:]], np.int64)
        depth = np.zeros(len(self.act), np.int64)
        for n in range(1, len(self.act)):
            depth[n] = depth[self.node_parent[n]] + 1
        self.depth = depth
        self.levels = [np.flatnonzero(depth == d) for d in range(depth.max(), 0, -1)]
        self.mk = np.flatnonzero(self.marker_bones >= 0)  # markers in the fit
        self.mk_node = self.node[self.marker_bones[self.mk]]
        # (n_markers_fit, n_nodes) assignment matrix
        a = np.zeros((len(self.mk), len(self.act)))
        a[np.arange(len(self.mk)), self.mk_node] = 1.0
        self.assign = torch.as_tensor(a, dtype=_DT)
        self.passive = np.flatnonzero(~active)
        self._dense = None

    def dense_structure(self):
        """Index structures of the dense per-frame Jacobians (calibration only): points = fit markers then active
        joints; for each (point, rotation block) pair the lever's end points in the array cat(joints, markers);
        the offset incidence (point, non-root node): which bone offsets lie on the point's path from the root."""
        if self._dense is not None:
            return self._dense
        na, nm = len(self.act), len(self.mk)
        paths = []
        for n in range(na):
            path, k = [], n
            while k >= 0:
                path.append(k)
                k = self.node_parent[k]
            paths.append(path[::-1])
        pt, blk, to, frm = [], [], [], []
        inc = np.zeros((nm + na, na - 1))
        for i in range(nm):
            b = self.mk_node[i]
            pth = paths[b]
            for q, a in enumerate(pth):
                pt.append(i)
                blk.append(1 + a)
                if a == b:
                    to.append(na + i)
                    frm.append(b)
                else:
                    to.append(pth[q + 1])
                    frm.append(a)
            for a in pth[1:]:
                inc[i, a - 1] = 1.0
        for n in range(na):
            pth = paths[n]
            for q, a in enumerate(pth[:-1]):
                pt.append(nm + n)
                blk.append(1 + a)
                to.append(pth[q + 1])
                frm.append(a)
            for a in pth[1:]:
                inc[nm + n, a - 1] = 1.0
        self._dense = {"pt": np.array(pt), "blk": np.array(blk), "to": np.array(to), "frm": np.array(frm),
                       "inc": torch.as_tensor(inc, dtype=_DT)}
        return self._dense


# ------------------------------------------------------------------------------------------------ the pose fit

@dataclass
class _Pose:
    tr: torch.Tensor  # (T, 3)
    rot: torch.Tensor  # (T, Ja, 3, 3) active joints


def _fk_active(tree: _Tree, pose: _Pose, offsets: torch.Tensor) -> torch.Tensor:
    """(T, Ja, 3) active joint positions."""
    pos = [pose.tr]
    for n in range(1, len(tree.act)):
        q = tree.node_parent[n]
        pos.append(pos[q] + pose.rot[:, q] @ offsets[tree.act[n]])
    return torch.stack(pos, 1)


def _priors(tree: _Tree, v_obs: torch.Tensor, prior_joints: np.ndarray, prior_rot: np.ndarray,
            cfg: KinematicConfig):
    """Network prior of the active joints: positions (T, Ja, 3), local rotations (T, Ja, 3, 3) (root: global),
    their weights (T, Ja) and the visible markers per segment (T, Ja)."""
    act, npar = tree.act, tree.node_parent
    t_len = v_obs.shape[0]
    p_net = torch.as_tensor(prior_joints[:, act], dtype=_DT)
    r_net = torch.as_tensor(prior_rot[:, act], dtype=_DT)
    rp_net = torch.cat([torch.eye(3, dtype=_DT).expand(t_len, 1, 3, 3), r_net[:, npar[1:]]], 1)
    loc_net = rp_net.transpose(-1, -2) @ r_net
    nvis = v_obs.to(_DT) @ tree.assign
    sparse_seg = nvis < cfg.min_visible_segment
    unmarked = torch.as_tensor(~tree.marked[act])
    w_rot = torch.where(sparse_seg, 1.0 / cfg.sigma_rot_sparse ** 2, 1.0 / cfg.sigma_rot_dense ** 2)
    w_rot = torch.where(unmarked, torch.full_like(w_rot, 1.0 / cfg.sigma_rot_unmarked ** 2), w_rot)
    w_jp = torch.where(sparse_seg, 1.0 / cfg.sigma_joint_prior ** 2, 0.0)
    return p_net, loc_net, w_rot, w_jp, nvis


def _local_residual(tree: _Tree, rot: torch.Tensor, loc_target: torch.Tensor) -> torch.Tensor:
    """log(R_a (R_parent L_target)^T) (T, Ja, 3): the world-frame rotation taking the target to the current one."""
    t_len = rot.shape[0]
    rpar = torch.cat([torch.eye(3, dtype=_DT).expand(t_len, 1, 3, 3), rot[:, tree.node_parent[1:]]], 1)
    return _logmap(rot @ (rpar @ loc_target).transpose(-1, -2))


def _support(tree: _Tree, nvis: np.ndarray) -> np.ndarray:
    """(Ja, T) anchors of each segment's rotation: its visible markers plus its children whose subtree has a
    visible marker (the joint itself is the third point that makes a rotation determinate)."""
    sub = nvis.astype(np.float64).copy()
    for n in range(len(tree.act) - 1, 0, -1):
        sub[tree.node_parent[n]] += sub[n]
    out = nvis.astype(np.float64).copy()
    for n in range(1, len(tree.act)):
        out[tree.node_parent[n]] += sub[n] > 0
    return out


def _pose_fit(tree: _Tree, obs: np.ndarray, vis: np.ndarray, prior_joints: np.ndarray, prior_rot: np.ndarray,
              offsets: np.ndarray, marker_offsets: np.ndarray, cfg: KinematicConfig, *, iterations: int,
              smooth: bool, fps: float, init: _Pose | None = None, cuts: np.ndarray | None = None
              ) -> tuple[_Pose, dict]:
    """Damped Gauss-Newton over all frames at once; see the module docstring. ``prior_*`` (the network's pose)
    are the soft prior and, unless ``init`` is given, the starting point. Each iteration fixes the smoothness and
    local-rotation targets, then :func:`solver.capture.pose_step.gn_step` solves and steps every frame. ``cuts``:
    frames where the take jumps (:func:`solver.capture.segments.find_cuts`); neither term reaches across one."""
    t_len = len(obs)
    na = len(tree.act)
    npar = tree.node_parent
    mk = tree.mk
    nmk = len(mk)
    if not nmk or not vis[:, mk].any():
        iterations = 0  # no marker to fit: the pose stays the initial one (the network's)
    ok_m = np.isfinite(marker_offsets[mk]).all(-1)
    x_obs = np.ascontiguousarray(np.nan_to_num(obs[:, mk]), dtype=np.float64)  # (T, Mk, 3)
    v_obs = np.ascontiguousarray(vis[:, mk] & ok_m[None, :])  # (T, Mk)
    p_net, loc_net, w_rot, w_jp, nvis = _priors(tree, torch.as_tensor(v_obs), prior_joints, prior_rot, cfg)
    p_net, loc_net = p_net.numpy(), np.ascontiguousarray(loc_net.numpy())
    w_rot, w_jp = np.ascontiguousarray(w_rot.numpy()), np.ascontiguousarray(w_jp.numpy())
    off_n = np.ascontiguousarray(np.where(np.arange(na)[:, None] > 0, offsets[tree.act], 0.0))
    mo_n = np.ascontiguousarray(np.nan_to_num(marker_offsets[mk]), dtype=np.float64)
    mk_node = np.ascontiguousarray(tree.mk_node, dtype=np.int64)
    npar_a = np.ascontiguousarray(npar, dtype=np.int64)
    # segments whose rotation the frame leaves under-determined (the gap fill of local rotations, full-take fit
    # only): fewer than 2 anchors besides the joint, an anchor being a visible marker of the segment or a child
    # whose subtree has a visible marker
    support = _support(tree, nvis.T.numpy())
    nominal = _support(tree, (tree.assign.T @ torch.as_tensor(v_obs.any(0)).to(_DT)).numpy()[:, None])[:, 0]
    dense = support >= np.minimum(2, nominal)[:, None]
    gap_fill = smooth and cfg.sigma_rot_gap > 0 and t_len > 2
    gap_nodes = np.flatnonzero((nominal >= 2) & ~dense.all(1)) if gap_fill else np.zeros(0, np.int64)
    dense_gap = np.ascontiguousarray(dense[gap_nodes])
    ws_full = 0.0
    if smooth and t_len > 2 and cfg.sigma_smooth > 0:
        sig = cfg.sigma_smooth * (cfg.smooth_fps / max(fps, 1e-6)) ** 2
        ws_full = 1.0 / sig ** 2
    w_sm = np.zeros(t_len)
    if ws_full:
        w_sm[1:-1] = ws_full
    seg = segment_ids(t_len, cuts)
    if cuts is not None and len(cuts):
        # the frames either side of a jump are a segment's ends: no midpoint of neighbours across it
        w_sm[np.flatnonzero(np.diff(seg)) + np.array([[0], [1]])] = 0.0
    no_sm = np.zeros(t_len)
    smooth_from = int(round(cfg.smooth_start * iterations))
    wd0 = 1.0 / cfg.sigma_marker ** 2
    if init is None:
        tr = np.array(prior_joints[:, 0], dtype=np.float64)
        rot = np.array(prior_rot[:, tree.act], dtype=np.float64)
    else:
        tr = init.tr.numpy().astype(np.float64)
        rot = init.rot.numpy().astype(np.float64)
    tr, rot = np.ascontiguousarray(tr), np.ascontiguousarray(rot)
    lam = np.full(t_len, cfg.damping)
    hist = []
    n_anneal = max(1, int(round(cfg.robust_anneal * iterations)))

    def mid(a: np.ndarray) -> np.ndarray:
        m = a.copy()
        m[1:-1] = 0.5 * (a[:-2] + a[2:])
        return m

    t0 = time.perf_counter()
    pj, x = pose_step.geometry(tr, rot, off_n, mo_n, mk_node, npar_a)
    args = (x_obs, v_obs, p_net, loc_net, w_rot, w_jp, no_sm, x, pj)
    for it in range(iterations):
        c = cfg.robust_start * (cfg.robust_final / cfg.robust_start) ** min(1.0, it / n_anneal)
        phase2 = it >= smooth_from
        ws = ws_full if phase2 else 0.0
        loc_t, w_t = loc_net, w_rot
        if phase2 and len(gap_nodes):
            tgt, use = pose_step.gap_targets(rot, npar_a, gap_nodes, dense_gap, cfg.gap_max_frames, seg)
            loc_t, w_t = loc_net.copy(), w_rot.copy()
            sub, wsub = loc_t[:, gap_nodes], w_t[:, gap_nodes]
            sub[use] = tgt[use]
            wsub[use] = 1.0 / cfg.sigma_rot_gap ** 2
            loc_t[:, gap_nodes], w_t[:, gap_nodes] = sub, wsub
        mids = (mid(x), mid(pj)) if ws else (x, pj)
        args = (x_obs, v_obs, p_net, loc_t, w_t, w_jp, w_sm if ws else no_sm) + mids
        costs = pose_step.gn_step(tr, rot, pj, x, lam, *args, c, wd0, off_n, mo_n, mk_node, npar_a)
        hist.append(float(costs.sum()))
    if iterations:
        final_c = cfg.robust_start * (cfg.robust_final / cfg.robust_start) ** min(1.0, iterations / n_anneal)
        hist.append(float(pose_step.frame_costs(rot, pj, x, *args, final_c, wd0, npar_a).sum()))
    info = {"iterations": iterations, "cost": hist, "seconds": time.perf_counter() - t0,
            "frames_damped": int((lam > 1.0).sum())}
    return _Pose(torch.as_tensor(tr), torch.as_tensor(rot)), info


def _bundle_calibrate(tree: _Tree, obs: np.ndarray, vis: np.ndarray, prior_joints: np.ndarray,
                      prior_rot: np.ndarray, pose: _Pose, offsets: np.ndarray, marker_offsets: np.ndarray,
                      off0: np.ndarray, mo0: np.ndarray, cfg: KinematicConfig, iterations: int, shape=None):
    """Levenberg-Marquardt over the calibration frames' poses *and* the bone / marker offsets together (a small
    bundle adjustment): per-frame blocks (root translation + rotation increments, dense) are eliminated by a
    Schur complement onto the global offsets. Returns (pose, offsets, marker_offsets, cost history)."""
    st = tree.dense_structure()
    t_len = len(obs)
    na, nm = len(tree.act), len(tree.mk)
    npts, nb = nm + na, na + 1
    mk = tree.mk
    x_obs = torch.as_tensor(np.nan_to_num(obs[:, mk]), dtype=_DT)
    ok_m = np.isfinite(marker_offsets[mk]).all(-1)
    v_np = vis[:, mk] & ok_m
    v_obs = torch.as_tensor(v_np)
    p_net, loc_net, w_rot, w_jp, _ = _priors(tree, v_obs, prior_joints, prior_rot, cfg)
    # globals: offsets of the non-root active joints, then offsets of markers seen in these frames
    g_m = np.flatnonzero(v_np.any(0))
    n_off, n_gm = na - 1, len(g_m)
    n_g = 3 * (n_off + n_gm)
    off = torch.as_tensor(offsets, dtype=_DT).clone()
    mo = torch.as_tensor(np.nan_to_num(marker_offsets[mk]), dtype=_DT).clone()
    act_t = torch.as_tensor(tree.act)
    off0_t = torch.as_tensor(off0, dtype=_DT)[act_t[1:]]
    mo0_t = torch.as_tensor(np.nan_to_num(mo0[mk]), dtype=_DT)[torch.as_tensor(g_m)]
    mo0_ok = torch.as_tensor(np.isfinite(mo0[mk][g_m]).all(-1))
    unm = torch.as_tensor(~tree.marked[tree.act[1:]])
    w_po = torch.where(unm, 1.0 / cfg.sigma_offset_unmarked ** 2, 1.0 / cfg.sigma_offset_prior ** 2)  # (n_off,)
    # the root's place among the pelvis markers is a gauge of the calibration: tie it to the network's root
    w_jp = w_jp.clone()
    w_jp[:, 0] = torch.maximum(w_jp[:, 0], torch.as_tensor(1.0 / cfg.sigma_root_prior ** 2, dtype=_DT))
    w_pm = torch.where(mo0_ok, 1.0 / cfg.sigma_marker_offset_prior ** 2, 0.0)
    wd0 = 1.0 / cfg.sigma_marker ** 2
    npar = tree.node_parent
    gmi = torch.as_tensor(g_m)
    s_cols = None
    if shape is not None:
        # the body-shape prior replaces the independent pulls on the offsets it covers (one dense block)
        s_rows, s_cols = _shape_rows(shape, tree.act[1:], mk[g_m])
        if len(s_cols):
            s_mu, s_prec = (torch.as_tensor(a, dtype=_DT) for a in shape.block(s_rows))
            po_cols = s_cols[s_cols < 3 * n_off] // 3
            pm_cols = (s_cols[s_cols >= 3 * n_off] - 3 * n_off) // 3
            w_po = w_po.clone()
            w_po[torch.as_tensor(np.unique(po_cols))] = 0.0
            w_pm = w_pm.clone()
            w_pm[torch.as_tensor(np.unique(pm_cols))] = 0.0
            s_cols = torch.as_tensor(s_cols)
        else:
            s_cols = None

    def globals_of(of: torch.Tensor, mof: torch.Tensor) -> torch.Tensor:
        return torch.cat([of[act_t[1:]].reshape(-1), mof[gmi].reshape(-1)])
    n_anneal = max(1, int(round(cfg.robust_anneal * iterations)))

    def cost_of(ps: _Pose, of: torch.Tensor, mof: torch.Tensor, c: float):
        pj = _fk_active(tree, ps, of)
        x = pj[:, tree.mk_node] + (ps.rot[:, tree.mk_node] @ mof[..., None])[..., 0]
        d = x - x_obs
        r2 = (d * d).sum(-1)
        e = (torch.where(v_obs, _gm_cost(r2, c), 0.0) * wd0).sum()
        dp = pj - p_net
        e = e + 0.5 * (w_jp * (dp * dp).sum(-1)).sum()
        rr = _local_residual(tree, ps.rot, loc_net)
        e = e + 0.5 * (w_rot * (rr * rr).sum(-1)).sum()
        do = of[act_t[1:]] - off0_t
        e = e + 0.5 * (w_po[:, None] * do * do).sum()
        dm = mof[gmi] - mo0_t
        e = e + 0.5 * (w_pm * (dm * dm).sum(-1)).sum()
        if s_cols is not None:
            dz = globals_of(of, mof)[s_cols] - s_mu
            e = e + 0.5 * dz @ (s_prec @ dz)
        return e, pj, x, d, r2, rr

    # the Jacobians' block structure (pose_step.bundle_normal_equations)
    ptr = np.concatenate([[0], np.cumsum(np.bincount(st["pt"], minlength=npts))]).astype(np.int64)
    blk_i, to_i, frm_i = (np.ascontiguousarray(st[k], dtype=np.int64) for k in ("blk", "to", "frm"))
    inc_np = np.ascontiguousarray(st["inc"].numpy())
    gcol = np.full(nm, -1, dtype=np.int64)
    gcol[g_m] = np.arange(n_gm)
    npar_i = np.ascontiguousarray(npar, dtype=np.int64)
    mk_node_i = np.ascontiguousarray(tree.mk_node, dtype=np.int64)
    lam = cfg.damping
    hist = []
    for it in range(iterations):
        c = cfg.robust_start * (cfg.robust_final / cfg.robust_start) ** min(1.0, it / n_anneal)
        cost, pj, x, d, r2, rr = cost_of(pose, off, mo, c)
        hist.append(float(cost))
        # point weights and residuals: markers (data) then joints (network prior)
        wpt = torch.cat([torch.where(v_obs, _gm_weight(r2, c), 0.0) * wd0, w_jp], 1)  # (T, P)
        ept = torch.cat([d, pj - p_net], 1)  # (T, P, 3)
        allp = torch.cat([pj, x], 1)
        if s_cols is not None and cfg.shape_nu > 0:
            # Student-t prior: rows whose value the rest of the subject's shape does not predict lose their pull
            dz = (globals_of(off, mo)[s_cols] - s_mu).numpy()
            s_prec = torch.as_tensor(shape.block(s_rows, shape_prior_mod.robust_inflation(s_prec.numpy(), dz,
                                                                                          cfg.shape_nu))[1],
                                     dtype=_DT)
            cost = cost_of(pose, off, mo, c)[0]
        hff, gf, hfg, hgg, gg = (torch.from_numpy(a) for a in pose_step.bundle_normal_equations(
            *(np.ascontiguousarray(a.numpy()) for a in (wpt, ept, allp, pose.rot, w_rot, rr)), npar_i, ptr, blk_i,
            to_i, frm_i, inc_np, gcol, mk_node_i))
        # priors on the globals
        pr_diag = torch.cat([w_po.repeat_interleave(3), w_pm.repeat_interleave(3)])
        hgg = hgg + torch.diag(pr_diag)
        gg = gg + torch.cat([(w_po[:, None] * (off[act_t[1:]] - off0_t)).reshape(-1),
                             (w_pm[:, None] * (mo[gmi] - mo0_t)).reshape(-1)])
        if s_cols is not None:
            hgg[s_cols[:, None], s_cols[None, :]] += s_prec
            gg[s_cols] += s_prec @ (globals_of(off, mo)[s_cols] - s_mu)
        for _ in range(6):  # damping loop: retry with more damping until the cost goes down
            hf = hff + lam * torch.diag_embed(hff.diagonal(dim1=-2, dim2=-1) + 1e-9)
            hg = hgg + lam * torch.diag(hgg.diagonal() + 1e-9)
            chol, info = torch.linalg.cholesky_ex(hf)
            if bool((info != 0).any()):
                lam *= 10.0
                continue
            # Schur complement with L^-1 [hfg gf] (one triangular solve; no inverse): hfg^T H^-1 hfg = Y^T Y
            zs = torch.linalg.solve_triangular(chol, torch.cat([hfg, gf[..., None]], -1), upper=False)
            ys = zs[..., :-1].reshape(-1, n_g)
            schur = hg - ys.T @ ys
            rhs = -gg + ys.T @ zs[..., -1].reshape(-1)
            try:
                dg = torch.linalg.solve(schur, rhs)
            except RuntimeError:
                lam *= 10.0
                continue
            df = -torch.cholesky_solve((gf + hfg @ dg)[..., None], chol)[..., 0]
            df = df.view(t_len, nb, 3)
            cand = _Pose(pose.tr + df[:, 0], _expmap(df[:, 1:]) @ pose.rot)
            of2 = off.clone()
            of2[act_t[1:]] += dg[:3 * n_off].view(n_off, 3)
            mo2 = mo.clone()
            mo2[gmi] += dg[3 * n_off:].view(n_gm, 3)
            new = cost_of(cand, of2, mo2, c)[0]
            if torch.isfinite(new) and new <= cost:
                pose, off, mo = cand, of2, mo2
                lam = max(lam / 3.0, 1e-7)
                break
            lam *= 10.0
    c = cfg.robust_final
    hist.append(float(cost_of(pose, off, mo, c)[0]))
    out_mo = marker_offsets.copy()
    out_mo[mk[g_m]] = mo[gmi].numpy()
    return pose, off.numpy(), out_mo, hist


def _complete_pose(tree: _Tree, pose: _Pose, init_rot: np.ndarray, offsets: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """All joints: passive ones keep the network's local rotation; FK with the calibrated offsets."""
    par = tree.parents
    t_len = pose.tr.shape[0]
    rot = np.empty((t_len, tree.n_joints, 3, 3))
    rot[:, tree.act] = _orthonormalise(pose.rot.numpy())
    r0 = np.asarray(init_rot, dtype=np.float64)
    for j in tree.passive:
        p = par[j]
        rot[:, j] = rot[:, p] @ (np.swapaxes(r0[:, p], -1, -2) @ r0[:, j])
    joints = forward_kinematics(pose.tr.numpy(), rot, offsets, par)
    return joints, rot


# ------------------------------------------------------------------------------------------------ calibration

def assign_bones_by_rigidity(observed, visible, joints, rotations, marker_bones=None, candidates=None,
                             max_frames: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Assign markers with bone -1 to the joint whose frame their offset is most constant in.

    The spread of marker ``m`` in joint ``j``'s frame is the median distance of ``R_j^T (x_m - p_j)`` from its
    per-coordinate median over the visible frames (at most ``max_frames`` evenly spread ones). ``candidates``: joint
    indices to choose from (default: every joint). Returns (bones (M,), spread (M, J) with NaN where not computed).
    Markers never visible stay -1.
    """
    obs, vis = _inputs(observed, visible)
    p = np.asarray(joints, dtype=np.float64)
    r = np.asarray(rotations, dtype=np.float64)
    m = vis.shape[1]
    bones = np.full(m, -1, np.int64) if marker_bones is None else np.asarray(marker_bones, np.int64).copy()
    cand = np.arange(p.shape[1]) if candidates is None else np.asarray(candidates, np.int64)
    spread = np.full((m, p.shape[1]), np.nan)
    for i in np.flatnonzero(bones < 0):
        rows = np.flatnonzero(vis[:, i])
        if len(rows) < 2:
            continue
        rows = rows[np.linspace(0, len(rows) - 1, min(max_frames, len(rows))).round().astype(int)]
        loc = np.einsum("tjki,tjk->tji", r[rows][:, cand], obs[rows, i][:, None] - p[rows][:, cand])
        med = np.median(loc, axis=0)
        s = np.median(np.linalg.norm(loc - med, axis=-1), axis=0)
        spread[i, cand] = s
        bones[i] = cand[int(np.argmin(s))]
    return bones, spread


def _marker_offsets_closed_form(obs, vis, joints, rot, bones, robust: bool = True) -> np.ndarray:
    """(M, 3) per-marker offsets in the bone frame: median (robust) or mean of R_b^T (x - p_b) over visible
    frames; NaN where never visible or unassigned."""
    out = np.full((obs.shape[1], 3), np.nan)
    for i in np.flatnonzero(bones >= 0):
        rows = np.flatnonzero(vis[:, i])
        if not len(rows):
            continue
        b = bones[i]
        loc = np.einsum("tki,tk->ti", rot[rows, b], obs[rows, i] - joints[rows, b])
        out[i] = np.median(loc, 0) if robust else loc.mean(0)
    return out


def _shape_rows(shape, joints, markers) -> tuple[np.ndarray, np.ndarray]:
    """The shape prior's rows (joints, then markers that have a prior) and their columns among the globals
    ordered (3 per joint in ``joints``, then 3 per marker in ``markers``)."""
    rows, cols = [], []
    for k, j in enumerate(joints):
        if shape.has[int(j)]:
            rows.append(int(j))
            cols.extend(3 * k + np.arange(3))
    base = 3 * len(joints)
    for k, m in enumerate(markers):
        if shape.has[shape.n_joints + int(m)]:
            rows.append(shape.n_joints + int(m))
            cols.extend(base + 3 * k + np.arange(3))
    return np.array(rows, np.int64), np.array(cols, np.int64)


def _linear_calibration(tree: _Tree, obs, vis, rot, weights, off0, mo0, cfg: KinematicConfig, shape=None
                        ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """Given rotations (T, J, 3, 3): weighted least squares of (root translations, offsets of active non-root
    joints, marker offsets) with Tikhonov priors to (off0, mo0). Returns (translations, offsets, marker_offsets);
    translations None (and the initial offsets) when no sample carries weight."""
    t_len = len(obs)
    par = tree.parents
    act_nr = tree.act[1:]
    col_off = {int(j): 3 * t_len + 3 * k for k, j in enumerate(act_nr)}
    mk = tree.mk
    base_m = 3 * t_len + 3 * len(act_nr)
    n_col = base_m + 3 * len(mk)
    rows_l, cols_l, vals_l, rhs_l, w_l = [], [], [], [], []
    n_row = 0
    paths = {}
    for i_m, m in enumerate(mk):
        b = int(tree.marker_bones[m])
        if b not in paths:
            path, k = [], b
            while k > 0:
                path.append(k)
                k = par[k]
            paths[b] = path
        fr = np.flatnonzero(vis[:, m] & (weights[:, m] > 0))
        if not len(fr):
            continue
        n = len(fr)
        rid = n_row + np.arange(3 * n).reshape(n, 3)  # (n, 3)
        # translation
        rows_l.append(rid.ravel())
        cols_l.append((3 * fr[:, None] + np.arange(3)).ravel())
        vals_l.append(np.ones(3 * n))
        # bone offsets along the path
        for k in paths[b]:
            rr = rot[fr, par[k]]  # (n, 3, 3)
            rows_l.append(np.repeat(rid, 3, axis=1).ravel())
            cols_l.append(np.broadcast_to(col_off[k] + np.tile(np.arange(3), 3), (n, 9)).ravel())
            vals_l.append(rr.reshape(n, 9).ravel())
        rows_l.append(np.repeat(rid, 3, axis=1).ravel())
        cols_l.append(np.broadcast_to(base_m + 3 * i_m + np.tile(np.arange(3), 3), (n, 9)).ravel())
        vals_l.append(rot[fr, b].reshape(n, 9).ravel())
        rhs_l.append(obs[fr, m].ravel())
        w_l.append(np.repeat(weights[fr, m], 3))
        n_row += 3 * n
    if not n_row:  # nothing visible in these frames: keep the initial values
        return None, off0.copy(), mo0.copy()
    d = sp.csr_matrix((np.concatenate(vals_l), (np.concatenate(rows_l), np.concatenate(cols_l))),
                      shape=(n_row, n_col))
    w = np.concatenate(w_l)
    y = np.concatenate(rhs_l)
    dw = d.multiply(w[:, None]).tocsr()
    a = (d.T @ dw).toarray()
    rhs = d.T @ (w * y)
    # priors (relative to the data weight scale 1 / sigma_marker^2 used in `weights`)
    po_m, po_u = 1.0 / cfg.sigma_offset_prior ** 2, 1.0 / cfg.sigma_offset_unmarked ** 2
    pm = 1.0 / cfg.sigma_marker_offset_prior ** 2
    prior = np.zeros(n_col)
    target = np.zeros(n_col)
    for j in act_nr:
        s = col_off[int(j)]
        prior[s:s + 3] = po_m if tree.marked[j] else po_u
        target[s:s + 3] = off0[j]
    mo_t = np.nan_to_num(mo0[mk])
    prior[base_m:] = np.maximum(pm * np.repeat(np.isfinite(mo0[mk]).all(-1), 3), 1e-6)  # ridge: unseen markers
    target[base_m:] = mo_t.ravel()
    prior[:3 * t_len] = 1e-9  # translations: free (keeps frames without markers regular)
    if shape is not None:
        # the body-shape prior replaces the independent pulls on the offsets it covers (one dense block)
        rows, cols = _shape_rows(shape, act_nr, mk)
        cols = cols + 3 * t_len
        prior[cols] = 0.0
        target[cols] = 0.0
    a[np.diag_indices(n_col)] += prior
    rhs = rhs + prior * target
    if shape is not None and len(cols):
        mu, prec = shape.block(rows)
        a[np.ix_(cols, cols)] += prec
        rhs[cols] += prec @ mu
    # the translations' block is diagonal (each frame's translation sees its samples with an identity):
    # eliminate it, solve the small system of the offsets, back-substitute
    nt = 3 * t_len
    att = a.diagonal()[:nt].copy()
    atg = a[:nt, nt:]
    schur = a[nt:, nt:] - atg.T @ (atg / att[:, None])
    rg = rhs[nt:] - atg.T @ (rhs[:nt] / att)
    sol_g = torch.linalg.solve(torch.as_tensor(schur), torch.as_tensor(rg)).numpy()
    sol = np.concatenate([(rhs[:nt] - atg @ sol_g) / att, sol_g])
    tr = sol[:nt].reshape(t_len, 3)
    off = off0.copy()
    for j in act_nr:
        s = col_off[int(j)]
        off[j] = sol[s:s + 3]
    mo = mo0.copy()
    mo[mk] = sol[base_m:].reshape(-1, 3)
    # a marker with no sample in these frames keeps its initial offset
    seen = np.zeros(len(mo0), bool)
    seen[mk] = (vis[:, mk] & (weights[:, mk] > 0)).any(0)
    mo[~seen] = mo0[~seen]
    return tr, off, mo


def _nanmean(a: np.ndarray) -> float:
    a = np.asarray(a, dtype=np.float64)
    ok = np.isfinite(a)
    return float(a[ok].mean()) if ok.any() else float("nan")


def _calib_frames(vis: np.ndarray, n: int) -> np.ndarray:
    """Up to n frames evenly spread over the frames that have at least half of the usual visible markers."""
    cnt = vis.sum(1)
    good = np.flatnonzero(cnt >= 0.5 * max(1, np.median(cnt)))
    if not len(good):
        good = np.arange(len(vis))
    if len(good) <= n:
        return good
    return np.unique(good[np.linspace(0, len(good) - 1, n).round().astype(int)])


def calibrate(observed, visible, marker_bones, parents, init_joints, init_rotations, *, init_markers=None,
              static: StaticTrial | None = None, config: KinematicConfig | None = None,
              frames=None, shape=None, shape_check=None, cuts=None) -> Calibration:
    """Subject calibration: bone offsets (J, 3) and marker offsets (M, 3) from the take (and ``static``).

    observed (T, M, 3) NaN where missing; visible (T, M); marker_bones (M,) joint index per marker, -1 = unknown:
    assigned by rigidity (:func:`assign_bones_by_rigidity`) in the bone frames of a first calibration and fit with
    the known markers (in the network's frames when no marker is known, which is much less reliable); parents (J,);
    init_joints (T, J, 3) and init_rotations (T, J, 3, 3): the initial pose (the network's). init_markers
    (T, M, 3), optional: the network's predicted markers, used to place markers that are never visible.
    ``frames``: explicit calibration frames of the take (default: ``config.calib_frames`` evenly spread).
    ``cuts``: frames where the take jumps (:func:`solver.capture.segments.find_cuts`; default none): the network's
    rotations are smoothed for the prior within each segment only. ``shape``: the body-shape prior
    (:func:`solver.capture.shape_prior.gaussian`); ``shape_check``: the same rows with the floor that the
    conformity check measures with (default: ``shape``).

    Returns a :class:`Calibration`; its ``info``: ``frames``, ``rounds_visible_mm`` (mean visible residual on the
    calibration frames after each stage), ``assigned_by_rigidity`` (marker indices), ``joint_cost``,
    ``frame_joints`` / ``frame_rotations`` (the fitted poses of the calibration frames, then the static ones),
    ``static_frames``, ``seconds``.
    """
    cfg = config or KinematicConfig()
    with torch_threads(cfg.threads):
        return _calibrate(observed, visible, marker_bones, parents, init_joints, init_rotations,
                          init_markers=init_markers, static=static, cfg=cfg, frames=frames, shape=shape,
                          shape_check=shape_check, cuts=cuts)


def _take_inputs(observed, visible, parents, init_joints, init_rotations, cfg: KinematicConfig, cuts=None):
    """Checked arrays of a take and its initial pose: observed, visible, parents, joints, orthonormal rotations,
    and those rotations smoothed for the prior (within each segment between ``cuts``)."""
    obs, vis = _inputs(observed, visible)
    par = _check_parents(parents)
    p0 = np.asarray(init_joints, dtype=np.float64)
    r_in = np.asarray(init_rotations, dtype=np.float64)
    if p0.shape != (len(obs), len(par), 3) or r_in.shape != (len(obs), len(par), 3, 3):
        raise ValueError("init_joints / init_rotations must be (T, J, 3) / (T, J, 3, 3) matching observed and "
                         "parents")
    return (obs, vis, par, p0) + _prior_rotations(r_in, cfg.prior_smooth_frames, cuts)


def _smoothed(r: np.ndarray, sigma: float, cuts=None) -> np.ndarray:
    """``r`` (T, J, 3, 3) smoothed over ``sigma`` frames within each segment between ``cuts``
    (:func:`solver.capture.smoothing.smooth_rotations`); ``r`` itself for ``sigma`` <= 0 or under 3 frames."""
    return smooth_rotations(r, sigma, cuts) if sigma > 0 and len(r) >= 3 else r


_PRIOR_KEEP = 2   # takes whose prior rotations are kept (the calibration and both fits of a take share them)
_prior_cache: OrderedDict = OrderedDict()
_prior_lock = threading.Lock()


def _prior_rotations(r_in: np.ndarray, sigma: float, cuts=None) -> tuple[np.ndarray, np.ndarray]:
    """(orthonormalised, orthonormalised and smoothed over ``sigma`` frames within each segment between ``cuts``)
    initial rotations, read-only; the last few results are kept, keyed by content (computed once per take, not by
    the calibration and each fit)."""
    cuts = np.zeros(0, np.int64) if cuts is None else np.asarray(cuts, dtype=np.int64)
    key = (r_in.shape, float(sigma), hashlib.sha1(np.ascontiguousarray(r_in).view(np.uint8)).hexdigest(),
           tuple(int(c) for c in cuts))
    with _prior_lock:
        hit = _prior_cache.get(key)
        if hit is not None:
            _prior_cache.move_to_end(key)
            return hit
    r_raw = _orthonormalise(r_in)
    out = (r_raw, _smoothed(r_raw, sigma, cuts))
    for a in out:
        a.setflags(write=False)
    with _prior_lock:
        _prior_cache[key] = out
        while len(_prior_cache) > _PRIOR_KEEP:
            _prior_cache.popitem(last=False)
    return out


def _calibrate(observed, visible, marker_bones, parents, init_joints, init_rotations, *, init_markers, static,
               cfg: KinematicConfig, frames, assign: bool = True, shape=None, shape_check=None,
               cuts=None) -> Calibration:
    t0 = time.perf_counter()
    obs, vis, par, p0, r_raw, r0 = _take_inputs(observed, visible, parents, init_joints, init_rotations, cfg, cuts)
    bones = np.asarray(marker_bones, dtype=np.int64).copy()
    if bones.shape != (obs.shape[1],):
        raise ValueError(f"marker_bones must be ({obs.shape[1]},), got {bones.shape}")
    if (bones >= len(par)).any():
        raise ValueError("marker_bones index beyond the skeleton")
    fr = _calib_frames(vis, cfg.calib_frames) if frames is None else np.asarray(frames, np.int64)
    assigned = []
    unknown = (bones < 0) & vis.any(0)
    if assign and unknown.any():
        # rigidity needs good bone frames: the network's rotations are too rough (on the real captures they put
        # two thirds of the markers on a neighbouring bone). So calibrate and fit with the known markers first and
        # judge rigidity in the fitted frames; only when no marker is known, judge it in the network's frames.
        known = (bones >= 0) & vis.any(0)
        if known.any():
            first = _calibrate(obs, vis, bones, par, p0, np.asarray(init_rotations, dtype=np.float64),
                               init_markers=None, static=None, cfg=cfg, frames=fr, assign=False, shape=shape,
                               cuts=cuts)
            # candidates: the bones the known markers ride (their frames are fitted; the others follow the network)
            bones, _ = assign_bones_by_rigidity(obs[fr], vis[fr], first.info["frame_joints"],
                                                first.info["frame_rotations"], bones,
                                                candidates=np.unique(bones[known]))
        else:
            bones, _ = assign_bones_by_rigidity(obs, vis, p0, r0, bones)
        assigned = [int(i) for i in np.flatnonzero(unknown & (bones >= 0))]
    c_obs, c_vis, c_p, c_r = obs[fr], vis[fr], p0[fr], r0[fr]
    if static is not None:
        s_obs, s_vis = _inputs(static.observed, static.visible)
        s_fr = _calib_frames(s_vis, max(1, cfg.calib_frames // 3))
        c_obs = np.concatenate([c_obs, s_obs[s_fr]])
        c_vis = np.concatenate([c_vis, s_vis[s_fr]])
        c_p = np.concatenate([c_p, np.asarray(static.joints, np.float64)[s_fr]])
        c_r = np.concatenate([c_r, _smoothed(_orthonormalise(static.rotations), cfg.prior_smooth_frames)[s_fr]])
    tree = _Tree(par, bones)
    # initial values: the network's bone vectors; marker offsets in the network's bone frames
    off0 = bone_offsets_from_poses(p0, r_raw, par)
    mo0 = _marker_offsets_closed_form(obs, vis, p0, r_raw, bones)
    if init_markers is not None:
        xm = np.asarray(init_markers, dtype=np.float64)
        never = (bones >= 0) & ~np.isfinite(mo0).all(-1)
        if never.any():
            mo0[never] = _marker_offsets_closed_form(xm, np.isfinite(xm).all(-1), p0, r_raw,
                                                     np.where(never, bones, -1))[never]
    off, mo = off0.copy(), mo0.copy()
    rounds = []
    wd0 = 1.0 / cfg.sigma_marker ** 2
    pose = None
    joints = rot = None
    for _ in range(cfg.calib_rounds):
        pose, _ = _pose_fit(tree, c_obs, c_vis, c_p, c_r, off, mo, cfg, iterations=cfg.calib_iterations,
                            smooth=False, fps=1.0, init=pose)
        joints, rot = _complete_pose(tree, pose, c_r, off)
        pred = marker_positions(joints, rot, bones, mo)
        res = np.linalg.norm(pred - c_obs, axis=-1)
        res = np.where(c_vis & np.isfinite(res), res, np.nan)
        rounds.append(_nanmean(res))
        w = np.where(c_vis, _gm_weight(torch.as_tensor(np.nan_to_num(res) ** 2), cfg.robust_final).numpy(), 0.0)
        tr, off, mo_new = _linear_calibration(tree, c_obs, c_vis, rot, w * wd0, off0, mo0, cfg, shape=shape)
        mo = np.where(np.isfinite(mo_new), mo_new, mo)
        # the next round starts from this round's rotations and the calibration's translations
        if tr is not None:
            pose = _Pose(torch.as_tensor(tr, dtype=_DT), pose.rot)
    joint_hist = []
    if cfg.calib_joint_iterations and c_vis[:, tree.mk].any():
        if pose is None:
            pose, _ = _pose_fit(tree, c_obs, c_vis, c_p, c_r, off, mo, cfg, iterations=cfg.calib_iterations,
                                smooth=False, fps=1.0)
        pose, off, mo, joint_hist = _bundle_calibrate(tree, c_obs, c_vis, c_p, c_r, pose, off, mo, off0, mo0, cfg,
                                                      cfg.calib_joint_iterations, shape=shape)
        joints, rot = _complete_pose(tree, pose, c_r, off)
        pred = marker_positions(joints, rot, bones, mo)
        res = np.linalg.norm(pred - c_obs, axis=-1)
        rounds.append(_nanmean(np.where(c_vis & np.isfinite(res), res, np.nan)))
    # never-visible markers: place them with the network's markers in the fitted bone frames
    if init_markers is not None:
        never = (bones >= 0) & ~vis.any(0)
        if never.any() and joints is not None:
            xm = np.asarray(init_markers, dtype=np.float64)[fr]
            jt, rt = joints[: len(fr)], rot[: len(fr)]
            mo[never] = _marker_offsets_closed_form(xm, np.isfinite(xm).all(-1), jt, rt,
                                                    np.where(never, bones, -1))[never]
    # passive joints keep the network's bone vectors, or with a shape prior take its mean given the calibration
    # (the network's vectors are in the network's bone frames, which the shape prior has moved)
    off[tree.passive] = off0[tree.passive]
    shape_u = None
    g = shape if shape_check is None else shape_check
    if g is not None:
        # what the calibration placed that the prior covers: active bones, landmarks with an offset
        known_j = [int(j) for j in tree.act[1:] if g.has[int(j)]]
        known_m = [int(m) for m in tree.mk if g.has[g.n_joints + int(m)] and np.isfinite(mo[m]).all()]
        known = known_j + [g.n_joints + m for m in known_m]
        values = np.concatenate([off[known_j], mo[known_m]])
        wanted = [int(j) for j in tree.passive if g.has[int(j)]]
        if wanted and shape is not None:
            off[wanted] = shape.conditional_mean(known, values, wanted)
        if known_m:
            # how well the subject conforms to the prior: its landmarks' median leave-one-out discrepancy (also
            # measured, with ``shape_check``, after a calibration without the prior)
            mu_s, prec_s = g.block(known)
            u = shape_prior_mod.discrepancy(prec_s, values.reshape(-1) - mu_s)
            shape_u = float(np.median(u[len(known_j):]))
    off[0] = 0.0
    mo[bones < 0] = np.nan
    if joints is None:
        joints, rot = _complete_pose(tree, _Pose(torch.as_tensor(c_p[:, 0]), torch.as_tensor(c_r[:, tree.act])),
                                     c_r, off)
    info = {"frames": fr, "rounds_visible_mm": [1000.0 * r for r in rounds], "assigned_by_rigidity": assigned,
            "shape_median_u": shape_u,
            "joint_cost": joint_hist, "frame_joints": joints[: len(fr)], "frame_rotations": rot[: len(fr)],
            "seconds": time.perf_counter() - t0, "static_frames": 0 if static is None else int(len(s_fr))}
    return Calibration(off, mo, bones, info)


# ------------------------------------------------------------------------------------------------ the full fit

def bridge_gaps(predicted, observed, visible, max_residual: float = 0.05, decay_frames: float = 120.0) -> np.ndarray:
    """Predictions for the gaps: ``predicted`` plus the residual (observed - predicted) at each gap's edges,
    linearly interpolated across an interior gap and fading (exp(-d / decay_frames)) from the one measured edge
    of a gap at the take's start or end. Skin and soft-tissue offsets from the rigid skeleton change slowly, so
    this removes most of the skeleton's own error next to measured samples. Edge residuals longer than
    ``max_residual`` (outliers) are not carried. Visible samples and markers never visible keep ``predicted``."""
    obs, vis = _inputs(observed, visible)
    pred = np.asarray(predicted, dtype=np.float64)
    t_len, m = vis.shape
    res = np.where(vis[..., None], obs - pred, 0.0)
    res = np.where((np.linalg.norm(res, axis=-1) <= max_residual)[..., None], res, 0.0)
    ar = np.arange(t_len)[:, None]
    prev = np.maximum.accumulate(np.where(vis, ar, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(vis, ar, t_len)[::-1], axis=0)[::-1]
    has_p, has_n = prev >= 0, nxt < t_len
    cols = np.arange(m)[None, :]
    rp = res[np.clip(prev, 0, t_len - 1), cols]
    rn = res[np.clip(nxt, 0, t_len - 1), cols]
    s = np.where(has_p & has_n, (ar - prev) / np.maximum(nxt - prev, 1), 0.0)[..., None]
    both = rp * (1.0 - s) + rn * s
    fade_p = np.exp(-(ar - prev) / max(decay_frames, 1e-9))[..., None]
    fade_n = np.exp(-(nxt - ar) / max(decay_frames, 1e-9))[..., None]
    corr = np.where((has_p & has_n)[..., None], both,
                    np.where(has_p[..., None], rp * fade_p, np.where(has_n[..., None], rn * fade_n, 0.0)))
    out = pred.copy()
    gap = ~vis & (has_p | has_n)
    out[gap] = pred[gap] + corr[gap]
    return out


def residual_stats(predicted, observed, visible, outlier_mm: float = 30.0) -> dict:
    """Residual |predicted - observed| on visible samples, in mm (inputs in metres): overall mean / median / p95
    and per marker (arrays of M, NaN for markers without visible samples): mean, median, p95, max, visible count
    and the fraction of samples beyond ``outlier_mm``."""
    obs, vis = _inputs(observed, visible)
    pred = np.asarray(predicted, dtype=np.float64)
    e = np.linalg.norm(pred - obs, axis=-1) * 1000.0
    vis = vis & np.isfinite(e)
    em = np.where(vis, e, np.nan)
    cnt = vis.sum(0)
    # only markers with samples: an all-NaN column would warn, and warnings.catch_warnings is not thread-safe
    # (the two fits of solve_take run side by side)
    seen = cnt > 0
    es = em[:, seen]
    per = {k: np.full(len(cnt), np.nan) for k in ("mean", "median", "p95", "max")}
    if seen.any():
        per["mean"][seen] = np.nanmean(es, 0)
        per["median"][seen] = np.nanmedian(es, 0)
        per["p95"][seen] = np.nanpercentile(es, 95, axis=0)
        per["max"][seen] = np.nanmax(es, 0)
    per["count"] = cnt
    with np.errstate(all="ignore"):
        per["outlier_fraction"] = np.where(seen, (em > outlier_mm).sum(0) / np.maximum(cnt, 1), np.nan)
    ev = e[vis]
    return {"mean_mm": float(ev.mean()) if ev.size else float("nan"),
            "median_mm": float(np.median(ev)) if ev.size else float("nan"),
            "p95_mm": float(np.percentile(ev, 95)) if ev.size else float("nan"),
            "per_marker": per}


def fit_take(observed, visible, parents, init_joints, init_rotations, calibration: Calibration, *,
             fps: float = 120.0, config: KinematicConfig | None = None,
             warm: "KinematicFit | None" = None, cuts=None) -> KinematicFit:
    """Kinematic fit of every frame at once with a fixed calibration, initialised from (init_joints,
    init_rotations) (the network's), which also serve as the soft prior. See the module docstring.

    ``warm``: a fit of the same take and calibration to fewer samples (the take with cross-validation holes) to
    start from instead: ``config.warm_iterations`` iterations, the robust scale annealed over them as in a full fit
    (the samples ``warm`` did not see may lie far from it), the smoothness term on from the start; the prior stays
    (init_joints, init_rotations).

    ``cuts``: frames where the take jumps; default: :func:`solver.capture.segments.find_cuts` of ``observed``.
    Nothing is smoothed or interpolated across one (the segments share the calibration)."""
    cfg = config or KinematicConfig()
    if cuts is None:
        cuts = find_cuts(observed, visible, fps)
    with torch_threads(cfg.threads):
        return _fit_take(observed, visible, parents, init_joints, init_rotations, calibration, fps=fps, cfg=cfg,
                         warm=warm, cuts=cuts)


def _fit_take(observed, visible, parents, init_joints, init_rotations, calibration: Calibration, *, fps: float,
              cfg: KinematicConfig, warm: "KinematicFit | None" = None, cuts=None) -> KinematicFit:
    t0 = time.perf_counter()
    obs, vis, par, p0, r_raw, r0 = _take_inputs(observed, visible, parents, init_joints, init_rotations, cfg, cuts)
    tree = _Tree(par, calibration.marker_bones)
    start, iterations, run_cfg = None, cfg.iterations, cfg
    if warm is not None:
        if warm.joints.shape != p0.shape:
            raise ValueError("warm must be a fit of the same take (frames and joints)")
        start = _Pose(torch.as_tensor(warm.joints[:, 0], dtype=_DT),
                      torch.as_tensor(np.asarray(warm.rotations, dtype=np.float64)[:, tree.act], dtype=_DT))
        iterations = cfg.warm_iterations
        run_cfg = replace(cfg, smooth_start=0.0)
    pose, info = _pose_fit(tree, obs, vis, p0, r0, calibration.offsets, calibration.marker_offsets, run_cfg,
                           iterations=iterations, smooth=True, fps=fps, init=start, cuts=cuts)
    joints, rot = _complete_pose(tree, pose, r_raw, calibration.offsets)
    markers = marker_positions(joints, rot, calibration.marker_bones, calibration.marker_offsets)
    info["frames"] = len(obs)
    info["cuts"] = [int(c) for c in (cuts if cuts is not None else [])]
    gap_markers = bridge_gaps(markers, obs, vis, cfg.bridge_max, cfg.bridge_decay_frames)
    info["fit_seconds"] = time.perf_counter() - t0
    info["frames_per_second"] = len(obs) / max(info["fit_seconds"], 1e-9)
    res = residual_stats(markers, obs, vis, cfg.outlier_mm)
    return KinematicFit(joints, rot, joints[:, 0].copy(), markers, gap_markers, calibration, res, info)


def solve_kinematic(observed, visible, marker_bones, parents, init_joints, init_rotations, *, fps: float = 120.0,
                    init_markers=None, static: StaticTrial | None = None,
                    config: KinematicConfig | None = None, cuts=None) -> KinematicFit:
    """:func:`calibrate` on the take (and ``static``), then :func:`fit_take` over every frame; ``cuts`` (default:
    :func:`solver.capture.segments.find_cuts` of ``observed``) as there.

    ``info`` gets ``calibration_seconds``, ``fit_seconds`` and ``total_seconds``.
    """
    t0 = time.perf_counter()
    if cuts is None:
        cuts = find_cuts(observed, visible, fps)
    cal = calibrate(observed, visible, marker_bones, parents, init_joints, init_rotations,
                    init_markers=init_markers, static=static, config=config, cuts=cuts)
    fit = fit_take(observed, visible, parents, init_joints, init_rotations, cal, fps=fps, config=config, cuts=cuts)
    fit.info["calibration_seconds"] = cal.info["seconds"]
    fit.info["total_seconds"] = time.perf_counter() - t0
    return fit
