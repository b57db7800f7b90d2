"""Embree visibility backend (embreex): the scene is rebuilt every frame from the posed vertices.

Same inputs and output as the numba backend (:class:`~occlu.visibility.base.VisibilityBackend`). Candidate rays
(marker in frustum, range and pixel size) are found with numpy; each candidate segment is an OCCLUDED query from
the marker (plus the start offset) towards the camera with ``tfar`` = the remaining distance. embreex answers -1
for "not occluded". embreex is imported only when an :class:`EmbreeVisibility` is made, so the package imports
without it.
"""
from __future__ import annotations

import numpy as np

from occlu.cameras.rig import Rig
from occlu.visibility.base import DEFAULT_LEAF_SIZE, DEFAULT_START_OFFSET, VisibilityBackend, in_view


def _embreex():
    """The embreex modules (``rtcore_scene``, ``TriangleMesh``), or ImportError saying what is missing."""
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError as e:  # pragma: no cover - embreex is a dependency
        raise ImportError("the embree backend needs the embreex package") from e
    return rtcore_scene, TriangleMesh


def _frame_scenes(rig, faces: np.ndarray, n_vertices: int):
    """A function: one frame's posed body vertices (V, 3) -> an embree scene of the body and the rig's obstacles."""
    rtcore_scene, TriangleMesh = _embreex()
    ov, of = rig.obstacle_mesh()
    faces = np.ascontiguousarray(faces, np.int32)
    all_faces = np.concatenate([faces, of.astype(np.int32) + n_vertices]) if len(of) else faces
    obstacles = ov.astype(np.float32) if len(of) else None

    def scene(vertices: np.ndarray):
        verts = vertices.astype(np.float32)
        if obstacles is not None:
            verts = np.concatenate([verts, obstacles])
        sc = rtcore_scene.EmbreeScene()
        TriangleMesh(sc, verts, all_faces)
        return sc

    return scene


class EmbreeVisibility(VisibilityBackend):
    """The embree backend: body and obstacle triangles in one embree scene, rebuilt every frame
    (``leaf_size`` is accepted for the common signature and unused)."""

    name = "embree"

    def __init__(self, rig: Rig, rest_vertices: np.ndarray, faces: np.ndarray, *,
                 leaf_size: int = DEFAULT_LEAF_SIZE, start_offset: float = DEFAULT_START_OFFSET, model=None):
        _embreex()  # fail here, not in the first trace
        super().__init__(rig, rest_vertices, faces, leaf_size=leaf_size, start_offset=start_offset, model=model)

    def trace(self, markers: np.ndarray, vertices: np.ndarray, progress=None, normals=None) -> np.ndarray:
        if self.model is not None:
            return trace_frames_model(self.rig, markers, normals, vertices, self.faces, self.model,
                                      in_view(self.rig, markers), progress)
        return trace_frames(self.rig, markers, vertices, self.faces, self.start_offset, in_view(self.rig, markers),
                            progress)


def trace_frames(rig, markers: np.ndarray, vertices: np.ndarray, faces: np.ndarray, start_offset: float,
                 in_view: np.ndarray, progress=None) -> np.ndarray:
    """-> (T, M, C) uint8 flags. ``in_view`` (T, M, C) bool from the geometric test."""
    frame_scene = _frame_scenes(rig, faces, vertices.shape[1])
    cam_pos = np.stack([c.position for c in rig.cameras])
    T, M, C = in_view.shape
    out = np.zeros((T, M, C), np.uint8)
    for f in range(T):
        fi, ci = np.nonzero(in_view[f])
        if fi.size == 0:
            if progress is not None:
                progress.update(1)
            continue
        scene = frame_scene(vertices[f])
        m = markers[f, fi].astype(np.float64)
        d = cam_pos[ci] - m
        dist = np.linalg.norm(d, axis=1)
        keep = dist > start_offset
        d = d / np.where(keep, dist, 1.0)[:, None]
        o = m + start_offset * d
        tfar = (dist - start_offset).astype(np.float32)
        hit = scene.run(o.astype(np.float32), d.astype(np.float32), dists=tfar, query="OCCLUDED")
        seen = (np.asarray(hit) == -1) & keep
        out[f, fi[seen], ci[seen]] = 1
        if progress is not None:
            progress.update(1)
    return out


def sample_rays(markers: np.ndarray, normals: np.ndarray, cam_pos: np.ndarray, model, radius: float):
    """The physical model's rays for candidate pairs: ``markers``/``normals``/``cam_pos`` (P, 3) ->
    (origins (P, K, 3), unit directions (P, K, 3), lengths (P, K), floor-blocked (P, K) bool, facing (P,) bool).
    The same construction as :func:`occlu.visibility.numba_bvh.trace_frames_model`."""
    eps = 1e-4
    d = cam_pos - markers
    dist = np.linalg.norm(d, axis=1)
    d = d / np.maximum(dist, 1e-300)[:, None]
    cn = np.einsum("pi,pi->p", normals, d)
    facing = (cn >= model.cos_max) & (dist > radius + eps)
    a = normals - cn[:, None] * d
    an = np.linalg.norm(a, axis=1)
    low = an < 1e-9
    if low.any():
        alt = np.where((np.abs(d[:, 2]) < 0.9)[:, None],
                       np.stack([-d[:, 1], d[:, 0], np.zeros(len(d))], 1),
                       np.stack([np.zeros(len(d)), -d[:, 2], d[:, 1]], 1))
        a = np.where(low[:, None], alt, a)
        an = np.linalg.norm(a, axis=1)
    a = a / np.maximum(an, 1e-300)[:, None]
    b = np.cross(d, a)
    disc = model.disc_samples()
    w = np.sqrt(np.maximum(0.0, 1.0 - (disc ** 2).sum(1)))
    o = (markers[:, None] + radius * (disc[None, :, 0, None] * a[:, None] + disc[None, :, 1, None] * b[:, None]
                                      + w[None, :, None] * d[:, None]) + eps * d[:, None])
    e = cam_pos[:, None] - o
    L = np.linalg.norm(e, axis=2)
    e = e / np.maximum(L, 1e-300)[..., None]
    floor = (o[..., 2] < model.floor_height) if model.floor else np.zeros(L.shape, bool)
    return o, e, L, floor, facing


def trace_frames_model(rig, markers, normals, vertices, faces, model, in_view, progress=None) -> np.ndarray:
    """The physical model with embree: every ray of every candidate pair (no early stop; the decision is the same
    as the numba kernel's). -> (T, M, C) uint8."""
    frame_scene = _frame_scenes(rig, faces, vertices.shape[1])
    cam_pos = np.stack([c.position for c in rig.cameras])
    radius = model.sphere_radius(rig)
    T, M, C = in_view.shape
    out = np.zeros((T, M, C), np.uint8)
    for f in range(T):
        fi, ci = np.nonzero(in_view[f])
        if fi.size:
            # the numba kernel reads float32 markers and normals: the same values here
            m = markers[f, fi].astype(np.float32).astype(np.float64)
            n = normals[f, fi].astype(np.float32).astype(np.float64)
            o, e, L, floor, facing = sample_rays(m, n, cam_pos[ci], model, radius)
            scene = frame_scene(vertices[f])
            K = o.shape[1]
            hit = scene.run(o.reshape(-1, 3).astype(np.float32), e.reshape(-1, 3).astype(np.float32),
                            dists=L.reshape(-1).astype(np.float32), query="OCCLUDED")
            through = (np.asarray(hit).reshape(-1, K) == -1) & ~floor
            seen = facing & (through.sum(1) >= model.need)
            out[f, fi[seen], ci[seen]] = 1
        if progress is not None:
            progress.update(1)
    return out
