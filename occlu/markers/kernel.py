"""Fast marker placement on posed meshes (numba, float32): the kernel behind ``occlu.markers.layout.place_markers``.

A marker is the barycentric point of its triangle plus ``offset`` along the interpolated, area-weighted vertex
normal. Only the normals of the markers' triangle corners are needed, so per frame the kernel sums the face
normals of the few hundred faces that touch those corners (not the whole mesh), normalises them, interpolates
and offsets. The topology part (which faces touch which corner) depends only on the triangles and the faces and
is computed once per (marker triangles, mesh) and cached.
"""
from __future__ import annotations

import hashlib

import numba
import numpy as np

from occlu.body.skinning import face_normal


@numba.njit(parallel=True, fastmath=False, cache=True)
def _place_kernel(verts, corner_local, used, sub_faces, sub_local, bary, offsets, out):  # pragma: no cover
    t_count = verts.shape[0]
    n_used = used.shape[0]
    m_count = corner_local.shape[0]
    for t in numba.prange(t_count):
        acc = np.zeros((n_used, 3), dtype=np.float32)
        for f in range(sub_faces.shape[0]):
            i0, i1, i2 = sub_faces[f, 0], sub_faces[f, 1], sub_faces[f, 2]
            nx, ny, nz = face_normal(verts, t, i0, i1, i2)
            for k in range(3):
                u = sub_local[f, k]
                if u >= 0:
                    acc[u, 0] += nx
                    acc[u, 1] += ny
                    acc[u, 2] += nz
        for u in range(n_used):
            n = np.sqrt(acc[u, 0] ** 2 + acc[u, 1] ** 2 + acc[u, 2] ** 2)
            n = max(n, np.float32(1e-20))
            acc[u, 0] /= n
            acc[u, 1] /= n
            acc[u, 2] /= n
        for m in range(m_count):
            px = py = pz = np.float32(0.0)
            qx = qy = qz = np.float32(0.0)
            for k in range(3):
                w = bary[m, k]
                u = corner_local[m, k]
                v = used[u]
                px += w * verts[t, v, 0]
                py += w * verts[t, v, 1]
                pz += w * verts[t, v, 2]
                qx += w * acc[u, 0]
                qy += w * acc[u, 1]
                qz += w * acc[u, 2]
            n = max(np.sqrt(qx * qx + qy * qy + qz * qz), np.float32(1e-20))
            s = offsets[m] / n
            out[t, m, 0] = px + qx * s
            out[t, m, 1] = py + qy * s
            out[t, m, 2] = pz + qz * s


_TOPOLOGY: dict[tuple, tuple] = {}


def _topology(triangles: np.ndarray, faces: np.ndarray) -> tuple:
    h = hashlib.sha1(np.ascontiguousarray(faces, np.int64).tobytes())
    h.update(np.ascontiguousarray(triangles, np.int64).tobytes())
    key = (faces.shape, h.hexdigest())
    hit = _TOPOLOGY.get(key)
    if hit is not None:
        return hit
    faces = np.asarray(faces, np.int64)
    corner = faces[np.asarray(triangles, np.int64)]  # (M,3)
    used = np.unique(corner)
    vmap = np.full(int(faces.max()) + 1, -1, dtype=np.int64)
    vmap[used] = np.arange(len(used))
    touching = np.nonzero(np.any(vmap[faces] >= 0, axis=1))[0]
    sub = faces[touching]
    topo = (np.ascontiguousarray(vmap[corner], np.int64), np.ascontiguousarray(used, np.int64),
            np.ascontiguousarray(sub, np.int64), np.ascontiguousarray(vmap[sub], np.int64))
    if len(_TOPOLOGY) > 256:
        _TOPOLOGY.clear()
    _TOPOLOGY[key] = topo
    return topo


def place_markers_fast(triangles: np.ndarray, barycentric: np.ndarray, offsets: np.ndarray, vertices: np.ndarray,
                       faces: np.ndarray) -> np.ndarray:
    """(T, M, 3) float32 marker centres for vertices (T, V, 3); normals from the markers' corners only."""
    corner_local, used, sub, sub_local = _topology(triangles, faces)
    v = np.ascontiguousarray(vertices, np.float32)
    out = np.empty((v.shape[0], len(corner_local), 3), np.float32)
    _place_kernel(v, corner_local, used, sub, sub_local, np.ascontiguousarray(barycentric, np.float32),
                  np.ascontiguousarray(offsets, np.float32), out)
    return out
