"""Test helper: a tiny synthetic model in the SMPL file format (npz and chumpy-style pkl), the textbook SMPL formula
on it, and AMASS-style pose files. Nothing here comes from a real SMPL file: joints are a rough human layout made up
for the tests, the mesh is a tube per bone, blend shapes are random smooth fields."""
from __future__ import annotations

import pickle
import sys
import types
from pathlib import Path

import numpy as np
import scipy.sparse as sp

BODY_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
# a made-up standing layout in SMPL model space (Y-up, facing +Z, left at +X), metres
BODY_JOINTS = np.array([
    [0.00, -0.20, 0.02], [0.08, -0.30, 0.01], [-0.08, -0.30, 0.01], [0.00, -0.08, -0.01], [0.10, -0.68, 0.02],
    [-0.10, -0.68, 0.02], [0.00, 0.05, 0.02], [0.09, -1.06, -0.04], [-0.09, -1.06, -0.04], [0.00, 0.10, 0.01],
    [0.11, -1.12, 0.09], [-0.11, -1.12, 0.09], [0.00, 0.30, -0.02], [0.07, 0.21, 0.00], [-0.07, 0.21, 0.00],
    [0.00, 0.38, 0.04], [0.18, 0.24, -0.02], [-0.18, 0.24, -0.02], [0.43, 0.22, -0.03], [-0.43, 0.22, -0.03],
    [0.66, 0.22, -0.04], [-0.66, 0.22, -0.04], [0.75, 0.21, -0.05], [-0.75, 0.21, -0.05],
])


def synthetic_layout(hands: bool = False) -> tuple[np.ndarray, list[int]]:
    """Joint positions (J,3) and parents: 24 SMPL joints, or 52 SMPL-H joints (22 body + 2 x 15 finger joints)."""
    if not hands:
        return BODY_JOINTS.copy(), list(BODY_PARENTS)
    joints = list(BODY_JOINTS[:22])
    parents = list(BODY_PARENTS[:22])
    for side, wrist in ((1.0, 20), (-1.0, 21)):
        for f in range(5):  # index, middle, pinky, ring, thumb
            base = BODY_JOINTS[wrist] + np.array([side * 0.08, 0.0, 0.04 - 0.02 * f])
            prev = wrist
            for k in range(3):
                joints.append(base + np.array([side * 0.025 * k, 0.0, 0.0]))
                parents.append(prev)
                prev = len(joints) - 1
    return np.array(joints), parents


def make_model(seed: int = 0, hands: bool = False, num_betas: int = 10) -> dict:
    """Model arrays in the SMPL file layout (SMPL frame)."""
    rng = np.random.default_rng(seed)
    joints, parents = synthetic_layout(hands)
    n_j = len(parents)
    verts, faces = [], []
    for j in range(1, n_j):
        a, b = joints[parents[j]], joints[j]
        d = b - a
        length = np.linalg.norm(d)
        d = d / length
        u = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(d, u)
        radius = 0.01 if n_j > 24 and j >= 22 else 0.03
        start = len(verts)
        for t in (0.2, 0.8):
            for ang in np.arange(4) * np.pi / 2:
                verts.append(a + t * length * d + radius * (np.cos(ang) * u + np.sin(ang) * w))
        for q in range(4):  # side quads
            i0, i1, i2, i3 = start + q, start + (q + 1) % 4, start + 4 + (q + 1) % 4, start + 4 + q
            faces += [[i0, i1, i2], [i0, i2, i3]]
        faces += [[start, start + 2, start + 1], [start, start + 3, start + 2],
                  [start + 4, start + 5, start + 6], [start + 4, start + 6, start + 7]]
    v = np.array(verts)
    n_v = len(v)
    basis = np.concatenate([np.ones((n_v, 1)), v, v ** 2], axis=1)  # smooth fields of position
    shapedirs = np.einsum("vf,fcb->vcb", basis, rng.normal(scale=0.01, size=(basis.shape[1], 3, num_betas)))
    posedirs = np.einsum("vf,fcp->vcp", basis, rng.normal(scale=0.01, size=(basis.shape[1], 3, 9 * (n_j - 1))))
    dist = np.linalg.norm(v[:, None] - joints[None], axis=2)  # (V, J)
    jreg = np.zeros((n_j, n_v))
    for j in range(n_j):
        near = np.argsort(dist[:, j])[:6]
        w = rng.uniform(0.5, 1.5, size=6)
        jreg[j, near] = w / w.sum()
    weights = np.zeros((n_v, n_j))
    for i in range(n_v):
        near = np.argsort(dist[i])[:3]
        w = 1.0 / (dist[i, near] + 1e-3)
        weights[i, near] = w / w.sum()
    kintree = np.array([[np.iinfo(np.uint32).max if p < 0 else p for p in parents], list(range(n_j))],
                       dtype=np.int64)
    return dict(v_template=v, shapedirs=shapedirs, posedirs=posedirs, J_regressor=jreg, weights=weights,
                kintree_table=kintree, f=np.array(faces, dtype=np.int64))


def write_npz(path: Path, model: dict) -> Path:
    np.savez(path, **model)
    return Path(path)


def write_chumpy_pkl(path: Path, model: dict, expression_key: str | None = None) -> Path:
    """Write the model as the SMPL release does: Python pickle, protocol 2, shapedirs/weights as chumpy ``Ch`` objects
    (from a fake ``chumpy`` module registered only while pickling) and J_regressor as a scipy.sparse csc matrix.
    ``expression_key``: store that key as a chumpy expression (operands ``a``, ``b``, no plain ``x``) instead."""
    ch_mod = types.ModuleType("chumpy.ch")
    pkg = types.ModuleType("chumpy")

    class Ch:  # mimics chumpy.ch.Ch's pickled state: the wrapped array lives in attribute ``x``
        def __init__(self, x):
            self.x = x
            self._dirty_vars = set()
            self._itr = None

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    ch_mod.Ch = Ch
    pkg.ch = ch_mod
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = pkg, ch_mod
    try:
        d = dict(model)
        d["shapedirs"] = Ch(model["shapedirs"])
        d["weights"] = Ch(model["weights"])
        d["J_regressor"] = sp.csc_matrix(model["J_regressor"])
        d["bs_style"] = "lbs"
        if expression_key is not None:
            expr = Ch(None)
            del expr.x
            expr.a, expr.b = Ch(model[expression_key]), 0.0
            d[expression_key] = expr
        with open(path, "wb") as fh:
            pickle.dump(d, fh, protocol=2)
    finally:
        for k, m in saved.items():
            if m is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = m
    return Path(path)


def write_amass(path: Path, poses: np.ndarray, trans: np.ndarray, betas: np.ndarray, gender: str = "neutral",
                fps: float = 120.0, rate_key: str = "mocap_framerate", **extra) -> Path:
    np.savez(path, poses=poses, trans=trans, betas=betas, gender=np.array(gender), **{rate_key: np.array(fps)},
             **extra)
    return Path(path)


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 3, 3), written out (independent of scipy)."""
    theta = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    axis = rotvec / np.where(theta > 1e-12, theta, 1.0)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(*rotvec.shape[:-1], 3, 3)
    s, c = np.sin(theta)[..., None], np.cos(theta)[..., None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def smpl_reference(model: dict, betas: np.ndarray, poses: np.ndarray, trans: np.ndarray):
    """The textbook SMPL formula in SMPL's frame: returns (vertices (T,V,3), joints (T,J,3), world rotations)."""
    parents = [-1 if p >= len(model["kintree_table"][0]) else int(p) for p in model["kintree_table"][0]]
    n_j = len(parents)
    b = np.zeros(model["shapedirs"].shape[2])
    b[:min(len(b), len(betas))] = betas[:len(b)]
    v_shaped = model["v_template"] + np.einsum("vcb,b->vc", model["shapedirs"], b)
    joints = model["J_regressor"] @ v_shaped
    t_count = poses.shape[0]
    r = rodrigues(poses.reshape(t_count, n_j, 3))
    feat = (r[:, 1:] - np.eye(3)).reshape(t_count, -1)
    v_posed = v_shaped[None] + np.einsum("vcp,tp->tvc", model["posedirs"], feat)
    g = np.zeros((t_count, n_j, 4, 4))
    for j in range(n_j):
        local = np.zeros((t_count, 4, 4))
        local[:, :3, :3] = r[:, j]
        local[:, :3, 3] = joints[j] - (joints[parents[j]] if parents[j] >= 0 else 0.0)
        local[:, 3, 3] = 1.0
        g[:, j] = local if parents[j] < 0 else g[:, parents[j]] @ local
    a = g.copy()
    a[:, :, :3, 3] -= np.einsum("tjab,jb->tja", g[:, :, :3, :3], joints)
    t_mat = np.einsum("vj,tjab->tvab", model["weights"], a)
    verts = np.einsum("tvab,tvb->tva", t_mat[:, :, :3, :3], v_posed) + t_mat[:, :, :3, 3] + trans[:, None]
    return verts, g[:, :, :3, 3] + trans[:, None], g[:, :, :3, :3]


def lbs_reference(body, motion) -> np.ndarray:
    """A small numpy LBS on our side: pose blend shapes from the Motion's local rotations, then G_j inv(G_j rest)."""
    from occlu.body.smpl import pose_offsets

    g = motion.global_transforms()
    rest = body.skeleton.rest_global()
    a = g @ np.linalg.inv(rest)[None]
    v = body.rest_vertices.astype(np.float64)[None].repeat(motion.num_frames, 0)
    off = pose_offsets(body, motion.rotations)
    if off is not None:
        v = v + off
    vh = np.concatenate([v, np.ones(v.shape[:2] + (1,))], axis=2)
    out = np.zeros(v.shape)
    for k in range(body.skin_indices.shape[1]):
        ak = a[:, body.skin_indices[:, k]]  # (T, V, 4, 4)
        out += body.skin_weights[None, :, k, None] * np.einsum("tvab,tvb->tva", ak, vh)[..., :3]
    return out
