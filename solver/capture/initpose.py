"""A first skeleton pose from labelled markers alone: the start of the kinematic fit for marker sets the network was
not trained on (Plug-in Gait, CMU 41, HDM05, anything the packaged marker layouts name).

What it knows: the packaged layouts (:mod:`occlu.markers.layout`) place every landmark they name on the default bank
body at rest, bound to a bone. A capture label that a layout names gets that bone and that rest position.

Per frame (:func:`initial_pose`):

1. the root gets the rigid motion (weighted Kabsch) that carries its markers' rest positions onto the visible
   measured ones (3 or more visible);
2. down the tree, each joint sits where its parent bone puts it (forward kinematics with the rest body's bone
   vectors), and that joint is one more point of a bone with 2 visible markers of its own: the bone gets the rigid
   motion of {joint, markers} from rest onto {placed joint, measured markers}; a bone with 3 or more visible gets
   that of its markers alone, which also places its joint (one bone's error stops there). Using the joint, not the
   parent's markers, keeps one bone's error out of the next: real marker placement differs from the layouts' (on
   the pycgm Plug-in Gait trial the back waist markers sit 10 cm above the front ones, 3 cm below at rest, a pelvis
   tilted 30 degrees), and a thigh that borrowed the pelvis's markers would carry that tilt;
3. rotations are kept as *local* rotations (relative to the parent bone): a frame without an estimate takes the
   nearest frame's local rotation that had one; a bone that never has one (fingers, unmarked toes) keeps its
   parent's orientation.

The result is rough (rest bone lengths, rest marker positions of one body): it only has to put the fit in the right
basin. :func:`solver.capture.kinematic.calibrate` then measures the subject's bone lengths and marker offsets and
:func:`solver.capture.kinematic.fit_take` fits every frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["InitialPose", "labels_give_a_skeleton", "initial_pose", "MIN_ROOT_MARKERS", "MIN_BONES"]

#: the root (Hips) needs this many markers of its own, and the take's markers this many bones, for a pose
MIN_ROOT_MARKERS = 3
MIN_BONES = 5
ROOT = "Hips"  #: the root bone of the layouts' skeleton (the CMU joint names)


@dataclass
class InitialPose:
    """``joints`` (T, J, 3), ``rotations`` (T, J, 3, 3) global relative to the rest pose, ``marker_bones`` (M,) joint
    index per marker (-1: a label no layout names), the skeleton (``joint_names``, ``parents``), and ``info``
    (bones estimated, share of frames with an estimate)."""

    joints: np.ndarray
    rotations: np.ndarray
    marker_bones: np.ndarray
    joint_names: list[str]
    parents: np.ndarray
    info: dict = field(default_factory=dict)


def _enough(bones: list) -> bool:
    """The rule of :func:`labels_give_a_skeleton` on per-marker bone names (None: unknown)."""
    root = sum(b == ROOT for b in bones)
    return root >= MIN_ROOT_MARKERS and len({b for b in bones if b is not None}) >= MIN_BONES


def labels_give_a_skeleton(names: list[str]) -> bool:
    """Whether the labels name enough layout landmarks for :func:`initial_pose`: :data:`MIN_ROOT_MARKERS` on the
    root and markers on :data:`MIN_BONES` bones (from the names alone; no body is bound)."""
    from occlu.markers.layout import landmark_bones

    return _enough(landmark_bones(names))


def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, R (T, 3, 3) and t (T, 3) minimising sum_k w_tk |R src_k + t - dst_tk|^2; src (K, 3), dst (T, K, 3)
    with NaN where w is 0."""
    ws = w.sum(1)[:, None]
    cs = (w @ src) / ws                                               # (T, 3)
    d = np.nan_to_num(dst)
    cd = (w[..., None] * d).sum(1) / ws
    a = src[None] - cs[:, None]
    b = d - cd[:, None]
    h = np.einsum("tk,tki,tkj->tij", w, a, b)
    u, _, vt = np.linalg.svd(h)
    flip = np.linalg.det(np.einsum("tji,tkj->tik", vt, u)) < 0
    vt[flip, 2] *= -1.0
    r = np.einsum("tji,tkj->tik", vt, u)                               # V U^T
    return r, cd - np.einsum("tij,tj->ti", r, cs)


def _nearest_fill(valid: np.ndarray) -> np.ndarray:
    """(T,) index of the nearest frame where ``valid`` (ties: the earlier); -1 when none is."""
    t = valid.size
    if not valid.any():
        return np.full(t, -1)
    idx = np.arange(t)
    last = np.maximum.accumulate(np.where(valid, idx, -1))
    nxt = np.minimum.accumulate(np.where(valid, idx, t)[::-1])[::-1]
    use_next = (last < 0) | ((nxt < t) & (nxt - idx < idx - last))
    return np.where(use_next, nxt, last)


def _pose_pass(obs, vis, rest, rest_g, own, par, jn, min_spread, max_rms):
    """One pass of :func:`initial_pose` with marker rest positions ``rest``: (joints, rotations, bones estimated,
    share of frames per bone) or None when the root has no estimate in any frame."""
    t = obs.shape[0]
    nj = len(jn)
    glob = np.broadcast_to(np.eye(3), (t, nj, 3, 3)).copy()
    joints = np.zeros((t, nj, 3))
    estimated = 0
    shares = {}
    for j in range(nj):
        p = par[j]
        if p >= 0:  # the joint sits where the parent bone puts it (forward kinematics)
            joints[:, j] = joints[:, p] + np.einsum("tij,j->ti", glob[:, p], rest_g[j] - rest_g[p])
        pts = rest[own[j]]
        w = vis[:, own[j]].astype(np.float64)
        dst = obs[:, own[j]]
        n_own = vis[:, own[j]].sum(1)
        if p >= 0:  # ... and is one more point of a bone with 2 visible markers: they then fix its rotation
            pts = np.concatenate([pts, rest_g[j][None]])
            w = np.concatenate([w, (n_own == 2).astype(np.float64)[:, None]], axis=1)
            dst = np.concatenate([dst, joints[:, j][:, None]], axis=1)
        ok = (w.sum(1) >= 3) & (n_own >= (3 if p < 0 else 2))
        if own[j].size and np.sqrt(((pts - pts.mean(0)) ** 2).sum(1).mean()) < min_spread:
            ok[:] = False
        r = np.broadcast_to(np.eye(3), (t, 3, 3)).copy()
        tr = np.zeros((t, 3))
        if ok.any():
            r[ok], tr[ok] = _kabsch(pts, dst[ok], w[ok])
            # a fit that leaves its points far off is no estimate (a placed joint that is off makes a triangle
            # with two markers that fits best upside down: 150 degrees on the pycgm static trial)
            moved = np.einsum("tij,kj->tki", r[ok], pts) + tr[ok][:, None]
            rms = np.sqrt((w[ok] * ((moved - np.nan_to_num(dst[ok])) ** 2).sum(-1)).sum(1) / w[ok].sum(1))
            limit = max_rms[0] if p < 0 else max_rms[1]
            ok[np.flatnonzero(ok)[rms > limit]] = False
        if p < 0:
            src = _nearest_fill(ok)
            if (src < 0).all():
                return None
            glob[:, j] = r[src]
            joints[:, j] = tr[src] + np.einsum("tij,j->ti", r[src], rest_g[j])
        else:
            three = ok & (n_own >= 3)  # its own markers place the joint too: the parent's error stops here
            joints[three, j] = tr[three] + np.einsum("tij,j->ti", r[three], rest_g[j])
            if ok.any():  # local rotations (relative to the parent) carried into frames without an estimate
                loc = np.einsum("tji,tjk->tik", glob[:, p], r)
                local = loc[_nearest_fill(ok)]
                estimated += 1
            else:
                local = np.broadcast_to(np.eye(3), (t, 3, 3))
            glob[:, j] = np.einsum("tij,tjk->tik", glob[:, p], local)
        shares[jn[j]] = float(ok.mean())
    return joints, glob, estimated, shares


def initial_pose(observed: np.ndarray, visible: np.ndarray, names: list[str], body=None,
                 min_spread: float = 0.01, max_rms: float = 0.03, passes: int = 2) -> InitialPose | None:
    """The first pose of the kinematic fit from the labelled markers (see the module docstring); None when the
    labels give too little to go on (the root has fewer than :data:`MIN_ROOT_MARKERS` known markers or the take
    fewer than :data:`MIN_BONES` bones with markers). ``min_spread``: a frame whose visible markers of a bone lie
    within this distance (m, RMS about their centre) of one another gives no rotation."""
    from occlu.markers.layout import rest_landmarks

    obs = np.asarray(observed, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool) & np.isfinite(obs).all(-1)
    t, m = vis.shape
    lm = rest_landmarks(list(names), body)
    jn, par, rest = lm.joint_names, lm.parents, lm.positions
    bone_names = lm.bones
    index = {n: j for j, n in enumerate(jn)}
    mb = np.array([index.get(b, -1) if b is not None else -1 for b in bone_names], dtype=np.int64)
    if not _enough(bone_names):
        return None
    own = [np.flatnonzero(mb == j) for j in range(len(jn))]
    rest_g = lm.joint_positions
    res = None
    for step in range(passes):
        # the first pass has only the layouts' rest positions (one body, one placement convention: a few cm off),
        # so it takes any root fit and looser limb fits
        limits = (np.inf, 2.0 * max_rms) if step == 0 else (max_rms, max_rms)
        res = _pose_pass(obs, vis, rest, rest_g, own, par, jn, min_spread, limits)
        if res is None:
            return None
        joints, glob, estimated, shares = res
        if step == passes - 1:
            break
        # the markers' own offsets on their bones, measured on this pose: the layouts' rest positions are one
        # body's and one placement convention's; with offsets that agree with each other, a bone's rotation does
        # not jump when one of its markers drops out (on the pycgm static trial, a 90-frame gap of CLAV threw the
        # fit of the head off by 40 cm in those frames before this)
        for k in np.flatnonzero(mb >= 0):
            b = mb[k]
            v = vis[:, k]
            if v.sum() >= 3:
                loc = np.einsum("tji,tj->ti", glob[v, b], obs[v, k] - joints[v, b])
                rest[k] = rest_g[b] + np.median(loc, axis=0)
    info = {"bones_estimated": estimated + 1, "frames_with_estimate": shares,
            "markers_known": int((mb >= 0).sum()), "markers": m}
    return InitialPose(joints, glob, mb, jn, par, info)
