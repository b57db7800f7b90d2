"""Embree visibility backend (embreex): the scene is rebuilt every frame from the posed vertices.

Same inputs and output as the numba backend. Candidate rays (marker in frustum, range and pixel size) are
found with numpy; each candidate segment is an OCCLUDED query from the marker (plus the start offset)
towards the camera with ``tfar`` = the remaining distance. embreex answers -1 for "not occluded".
"""
from __future__ import annotations

import numpy as np


def trace_frames(rig, markers: np.ndarray, vertices: np.ndarray, faces: np.ndarray, start_offset: float,
                 in_view: np.ndarray, progress=None) -> np.ndarray:
    """-> (T, M, C) uint8 flags. ``in_view`` (T, M, C) bool from the geometric test."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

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
