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


class EmbreeVisibility(VisibilityBackend):
    """The embree backend: body and obstacle triangles in one embree scene, rebuilt every frame
    (``leaf_size`` is accepted for the common signature and unused)."""

    name = "embree"

    def __init__(self, rig: Rig, rest_vertices: np.ndarray, faces: np.ndarray, *,
                 leaf_size: int = DEFAULT_LEAF_SIZE, start_offset: float = DEFAULT_START_OFFSET):
        _embreex()  # fail here, not in the first trace
        super().__init__(rig, rest_vertices, faces, leaf_size=leaf_size, start_offset=start_offset)

    def trace(self, markers: np.ndarray, vertices: np.ndarray, progress=None) -> np.ndarray:
        return trace_frames(self.rig, markers, vertices, self.faces, self.start_offset, in_view(self.rig, markers),
                            progress)


def trace_frames(rig, markers: np.ndarray, vertices: np.ndarray, faces: np.ndarray, start_offset: float,
                 in_view: np.ndarray, progress=None) -> np.ndarray:
    """-> (T, M, C) uint8 flags. ``in_view`` (T, M, C) bool from the geometric test."""
    rtcore_scene, TriangleMesh = _embreex()

    ov, of = rig.obstacle_mesh()
    faces = np.ascontiguousarray(faces, np.int32)
    nv = vertices.shape[1]
    all_faces = np.concatenate([faces, of.astype(np.int32) + nv]) if len(of) else faces
    cam_pos = np.stack([c.position for c in rig.cameras])
    T, M, C = in_view.shape
    out = np.zeros((T, M, C), np.uint8)
    for f in range(T):
        fi, ci = np.nonzero(in_view[f])
        if fi.size == 0:
            if progress is not None:
                progress.update(1)
            continue
        verts = vertices[f].astype(np.float32)
        if len(of):
            verts = np.concatenate([verts, ov.astype(np.float32)])
        scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene, verts, all_faces)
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
