"""Mesh normals, once (numba): face normals, whole-mesh vertex normals, and normals at a few triangles' corners.

Every normal in the package is area-weighted: a vertex normal is the normalised sum of the cross products
``(v1 - v0) x (v2 - v0)`` of the faces around it (:func:`face_normal`: twice the face area times its unit normal),
outward for counter-clockwise faces.

* :func:`vertex_normals` – every vertex of one or many meshes (float64 sums, float32 out);
* :func:`corner_topology` + :func:`accumulate_corner_normals` – only the corners of some triangles (the markers'
  triangles): per frame the faces touching those corners are summed, not the whole mesh. The marker placement
  kernel (:mod:`occlu.markers.kernel`) inlines the accumulation; :func:`interpolated_normals` is the same
  normals interpolated at barycentric points, in the dtype of the vertices (float64 for the rest pose).
"""
from __future__ import annotations

import hashlib

import numba
import numpy as np

#: a normal shorter than this is not divided by its length (degenerate or unused corner)
EPS = 1e-20


@numba.njit(cache=True, inline="always")
def face_normal(verts, t, i0, i1, i2):  # pragma: no cover - compiled
    """Cross product of two edges of triangle (i0, i1, i2) in frame t: twice the face area times its unit
    normal, so summing these over a vertex's faces gives the area-weighted vertex normal."""
    ax = verts[t, i1, 0] - verts[t, i0, 0]
    ay = verts[t, i1, 1] - verts[t, i0, 1]
    az = verts[t, i1, 2] - verts[t, i0, 2]
    bx = verts[t, i2, 0] - verts[t, i0, 0]
    by = verts[t, i2, 1] - verts[t, i0, 1]
    bz = verts[t, i2, 2] - verts[t, i0, 2]
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


# ------------------------------------------------------------------------------------------------ whole mesh
@numba.njit(parallel=True, fastmath=True, cache=True)
def _vertex_normals_kernel(verts, faces, out):  # pragma: no cover - compiled
    t_count, v_count = verts.shape[0], verts.shape[1]
    for t in numba.prange(t_count):
        acc = np.zeros((v_count, 3), dtype=np.float64)
        for f in range(faces.shape[0]):
            i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
            nx, ny, nz = face_normal(verts, t, i0, i1, i2)
            for i in (i0, i1, i2):
                acc[i, 0] += nx
                acc[i, 1] += ny
                acc[i, 2] += nz
        for v in range(v_count):
            n = np.sqrt(acc[v, 0] ** 2 + acc[v, 1] ** 2 + acc[v, 2] ** 2)
            if n > 0.0:
                out[t, v, 0] = acc[v, 0] / n
                out[t, v, 1] = acc[v, 1] / n
                out[t, v, 2] = acc[v, 2] / n
            else:
                out[t, v, 0] = 0.0
                out[t, v, 1] = 0.0
                out[t, v, 2] = 0.0


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (outward for counter-clockwise faces) of (V,3) or (T,V,3) vertices.

    Returns float32 of the same shape; a vertex used by no face gets a zero normal.
    """
    v = np.asarray(vertices, dtype=np.float32)
    single = v.ndim == 2
    if single:
        v = v[None]
    if v.ndim != 3 or v.shape[-1] != 3:
        raise ValueError(f"vertices must be (V,3) or (T,V,3), got {np.shape(vertices)}")
    f = np.ascontiguousarray(faces, dtype=np.int64)
    out = np.empty(v.shape, dtype=np.float32)
    _vertex_normals_kernel(np.ascontiguousarray(v), f, out)
    return out[0] if single else out


# ------------------------------------------------------------------------------------- corners of some triangles
_TOPOLOGY: dict[tuple, tuple] = {}


def corner_topology(triangles: np.ndarray, faces: np.ndarray) -> tuple:
    """Which faces touch the corners of ``triangles`` (indices into ``faces``), cached per (triangles, faces).

    Returns ``(corner_local (M,3), used (U,), sub_faces (Fs,3), sub_local (Fs,3))``, all int64: ``used`` the
    distinct corner vertices, ``corner_local`` each triangle's corners as indices into ``used``, ``sub_faces``
    the faces touching a used vertex (in face order) and ``sub_local`` their corners in ``used`` (-1: not used).
    """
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


@numba.njit(cache=True, inline="always")
def accumulate_corner_normals(verts, t, sub_faces, sub_local, acc, eps):  # pragma: no cover - compiled
    """Unit area-weighted normals of the used corner vertices in frame ``t``, written into ``acc`` (U,3), which
    must come in zeroed (:func:`corner_topology` gives ``sub_faces``/``sub_local``); a normal shorter than
    ``eps`` is divided by ``eps``."""
    for f in range(sub_faces.shape[0]):
        i0, i1, i2 = sub_faces[f, 0], sub_faces[f, 1], sub_faces[f, 2]
        nx, ny, nz = face_normal(verts, t, i0, i1, i2)
        for k in range(3):
            u = sub_local[f, k]
            if u >= 0:
                acc[u, 0] += nx
                acc[u, 1] += ny
                acc[u, 2] += nz
    for u in range(acc.shape[0]):
        n = np.sqrt(acc[u, 0] ** 2 + acc[u, 1] ** 2 + acc[u, 2] ** 2)
        n = max(n, eps)
        acc[u, 0] /= n
        acc[u, 1] /= n
        acc[u, 2] /= n


@numba.njit(parallel=True, fastmath=False, cache=True)
def _interpolated_normals_kernel(verts, corner_local, n_used, sub_faces, sub_local, bary, eps, out):  # pragma: no cover
    for t in numba.prange(verts.shape[0]):
        acc = np.zeros((n_used, 3), dtype=out.dtype)
        accumulate_corner_normals(verts, t, sub_faces, sub_local, acc, eps)
        for m in range(corner_local.shape[0]):
            qx = qy = qz = 0.0
            for k in range(3):
                w = bary[m, k]
                u = corner_local[m, k]
                qx += w * acc[u, 0]
                qy += w * acc[u, 1]
                qz += w * acc[u, 2]
            n = max(np.sqrt(qx * qx + qy * qy + qz * qz), eps)
            out[t, m, 0] = qx / n
            out[t, m, 1] = qy / n
            out[t, m, 2] = qz / n


def interpolated_normals(triangles: np.ndarray, barycentric: np.ndarray, vertices: np.ndarray,
                         faces: np.ndarray) -> np.ndarray:
    """Unit normals (T, M, 3) at barycentric points of ``triangles`` for vertices (T, V, 3): the corners'
    area-weighted vertex normals, interpolated and renormalised, computed in the vertices' float dtype."""
    v = np.asarray(vertices)
    if v.ndim != 3 or v.shape[-1] != 3:
        raise ValueError(f"vertices must be (T,V,3), got {v.shape}")
    dtype = np.float32 if v.dtype == np.float32 else np.float64
    v = np.ascontiguousarray(v, dtype)
    corner_local, used, sub, sub_local = corner_topology(triangles, faces)
    out = np.empty((v.shape[0], len(corner_local), 3), dtype)
    _interpolated_normals_kernel(v, corner_local, len(used), sub, sub_local,
                                 np.ascontiguousarray(barycentric, dtype), dtype(EPS), out)
    return out
