"""Occluder level of detail: the mesh visibility rays are traced against, coarser than the one markers sit on.

The bank's low-resolution mesh of a body (1,229 vertices instead of 13,348) traces 10x fewer triangles, but it
has no toes: its foot is a smooth shoe-like shell whose front passes outside the full foot, so markers on the toes
and the forefoot (TOE, MT5) sit inside it and the coarse mesh hides them from cameras that see them. The hybrid
occluder keeps the full mesh's shape there: the full-mesh faces with a vertex skinned mostly to a foot or toe
joint replace the low mesh's faces skinned wholly to them (the two overlap in a band above the ankle, so no ray
slips through a seam). So that this costs about what the low mesh does, the full feet are decimated (quadric
decimation, fast-simplification) and every vertex of the result is moved onto its nearest full-mesh vertex, which
also skins it; the decimation is done once on a reference body (the bank's first, whose topology every bank body
shares) and reused, so every body gets the same triangles (one visibility tracer) at its own vertex positions.
The low part is pushed out along its normals before tracing (it lies inside the full surface in creases); the feet
are not: :func:`hybrid_occluder` says which vertices are which.
"""
from __future__ import annotations

import hashlib
import threading
from dataclasses import replace

import numpy as np

from occlu.body.model import Body

__all__ = ["FOOT_JOINTS", "FOOT_REDUCTION", "FOOT_INFLATE", "hybrid_occluder"]

#: joints whose skin comes from the full mesh in the hybrid occluder
FOOT_JOINTS = ("LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase")
#: share of the full feet's triangles that decimation removes (0.85: ~650 of their ~4,300 kept; identical
#: visibility flags against the full mesh on the 53 CMU takes 99.576 %, 99.593 % without decimation)
FOOT_REDUCTION = 0.85
#: the feet's push-out, relative to the low mesh's (pushed out like it, they hid toe markers again: 99.317 %)
FOOT_INFLATE = 0.0

_feet: dict = {}
_feet_lock = threading.Lock()


def _joint_weight(body: Body, joints: np.ndarray) -> np.ndarray:
    """(V,) each vertex's summed skin weight on ``joints``."""
    return np.where(np.isin(body.skin_indices, joints), body.skin_weights, 0.0).sum(axis=1)


def _decimated_feet(full: Body, on_feet: np.ndarray, reduction: float) -> tuple[np.ndarray, np.ndarray]:
    """(src (K,) full-mesh vertex of each foot vertex, faces (F, 3) into them) for the faces touching ``on_feet``,
    decimated by ``reduction`` on the reference body of ``full``'s topology (kept per topology)."""
    take = on_feet[full.faces].any(axis=1)
    key = (hashlib.sha1(np.ascontiguousarray(full.faces).tobytes()).hexdigest(),
           hashlib.sha1(np.packbits(on_feet).tobytes()).hexdigest(), float(reduction))
    with _feet_lock:
        if key in _feet:
            return _feet[key]
    fv = np.unique(full.faces[take])
    remap = np.full(full.num_vertices, -1, dtype=np.int64)
    remap[fv] = np.arange(fv.size)
    faces = remap[full.faces[take]]
    src = fv
    if reduction > 0:
        import fast_simplification
        from scipy.spatial import cKDTree

        from occlu.body.bank import list_bodies, load_body

        ref = full
        if full.source == "anny-bank" and list_bodies():
            first = load_body(list_bodies()[0])
            if first.faces.shape == full.faces.shape and np.array_equal(first.faces, full.faces):
                ref = first
        pts, faces = fast_simplification.simplify(np.asarray(ref.rest_vertices[fv], np.float32),
                                                  faces.astype(np.int32), target_reduction=reduction)
        src = fv[cKDTree(ref.rest_vertices[fv]).query(pts)[1]]
        faces = np.asarray(faces, np.int64)
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
        faces = faces[(src[faces[:, 0]] != src[faces[:, 1]]) & (src[faces[:, 1]] != src[faces[:, 2]])
                      & (src[faces[:, 0]] != src[faces[:, 2]])]           # none collapsed onto one vertex
    with _feet_lock:
        _feet[key] = (src, faces)
    return src, faces


def hybrid_occluder(full: Body, low: Body, joints=FOOT_JOINTS, share: float = 0.5, reduction: float | None = None,
                    foot_inflate: float | None = None) -> tuple[Body, np.ndarray]:
    """The low mesh with its feet from the full mesh (see the module docstring), on the same skeleton, and a (V,)
    float32 array: 1 for the low mesh's vertices (to be pushed out), ``foot_inflate`` (default
    :data:`FOOT_INFLATE`) for the feet's. A vertex belongs to the feet when at least ``share`` of its skin weight
    is on ``joints`` (names the skeleton lacks are ignored; with none of them, the low mesh is returned as it is).
    ``reduction`` (default :data:`FOOT_REDUCTION`): the share of the feet's triangles decimation removes (0: none).
    Deterministic."""
    reduction = FOOT_REDUCTION if reduction is None else reduction
    foot_inflate = FOOT_INFLATE if foot_inflate is None else foot_inflate
    ids = np.array([full.skeleton.index(j) for j in joints if j in full.skeleton.names], dtype=np.int64)
    if ids.size == 0:
        return low, np.ones(low.num_vertices, np.float32)
    keep_low = ~(_joint_weight(low, ids) >= share)[low.faces].all(axis=1)     # drop low faces wholly on the feet
    src, ffaces = _decimated_feet(full, _joint_weight(full, ids) >= share, reduction)
    faces = np.concatenate([low.faces[keep_low], low.num_vertices + ffaces]).astype(low.faces.dtype)
    body = replace(low, name=f"{low.name}+feet",
                   rest_vertices=np.concatenate([low.rest_vertices, full.rest_vertices[src]]).astype(np.float32),
                   faces=faces, skin_indices=np.concatenate([low.skin_indices, full.skin_indices[src]]),
                   skin_weights=np.concatenate([low.skin_weights, full.skin_weights[src]]))
    inflate = np.concatenate([np.ones(low.num_vertices, np.float32), np.full(src.size, foot_inflate, np.float32)])
    return body, inflate
