"""Fast marker placement on posed meshes (numba, float32): the kernel behind ``occlu.markers.layout.place_markers``.

A marker is the barycentric point of its triangle plus ``offset`` along the interpolated, area-weighted vertex
normal. Only the normals of the markers' triangle corners are needed, so per frame the kernel sums the face
normals of the few hundred faces that touch those corners (not the whole mesh), normalises them, interpolates
and offsets. The normals are :mod:`occlu.body.normals`' (the topology, which faces touch which corner, is
computed once per (marker triangles, mesh) and cached there; the accumulation is inlined here).
"""
from __future__ import annotations

import numba
import numpy as np

from occlu.body.normals import EPS, accumulate_corner_normals, corner_topology


@numba.njit(parallel=True, fastmath=False, cache=True)
def _place_kernel(verts, corner_local, used, sub_faces, sub_local, bary, offsets, eps, out):  # pragma: no cover
    t_count = verts.shape[0]
    n_used = used.shape[0]
    m_count = corner_local.shape[0]
    for t in numba.prange(t_count):
        acc = np.zeros((n_used, 3), dtype=np.float32)
        accumulate_corner_normals(verts, t, sub_faces, sub_local, acc, eps)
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
            n = max(np.sqrt(qx * qx + qy * qy + qz * qz), eps)
            s = offsets[m] / n
            out[t, m, 0] = px + qx * s
            out[t, m, 1] = py + qy * s
            out[t, m, 2] = pz + qz * s


def place_markers_fast(triangles: np.ndarray, barycentric: np.ndarray, offsets: np.ndarray, vertices: np.ndarray,
                       faces: np.ndarray) -> np.ndarray:
    """(T, M, 3) float32 marker centres for vertices (T, V, 3); normals from the markers' corners only."""
    corner_local, used, sub, sub_local = corner_topology(triangles, faces)
    v = np.ascontiguousarray(vertices, np.float32)
    out = np.empty((v.shape[0], len(corner_local), 3), np.float32)
    _place_kernel(v, corner_local, used, sub, sub_local, np.ascontiguousarray(barycentric, np.float32),
                  np.ascontiguousarray(offsets, np.float32), np.float32(EPS), out)
    return out


# ------------------------------------------------------------------------------------ screens for the rest mesh
# Both give a (points or rays, triangles) mask of the triangles an exact test (numpy, in occlu.markers.layout) has
# to look at: conservative screens whose rounding never decides an answer (hence fastmath, which lets the loops
# vectorise), called with finite inputs only.
@numba.njit(fastmath=True, cache=True)
def sphere_screen(points, centroids, radius, slack):  # pragma: no cover
    """Per point, every triangle whose bounding sphere (``centroids``, ``radius``) comes within ``slack`` of the
    nearest far side of any sphere: no other triangle can hold the closest point."""
    n, f = points.shape[0], centroids.shape[0]
    dist = np.empty(f)
    mask = np.empty((n, f), np.bool_)
    for i in range(n):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        reach = np.inf
        for j in range(f):
            dx = centroids[j, 0] - px
            dy = centroids[j, 1] - py
            dz = centroids[j, 2] - pz
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            dist[j] = d
            reach = min(reach, d + radius[j])
        for j in range(f):
            mask[i, j] = dist[j] - radius[j] <= reach + slack
    return mask


@numba.njit(fastmath=True, cache=True)
def ray_sphere_screen(origins, dirs, centroids, radius):  # pragma: no cover
    """Per ray (unit ``dirs``), every triangle whose bounding sphere of ``radius`` the ray (from just behind its
    origin) passes through."""
    n, f = origins.shape[0], centroids.shape[0]
    mask = np.empty((n, f), np.bool_)
    for i in range(n):
        ox, oy, oz = origins[i, 0], origins[i, 1], origins[i, 2]
        ux, uy, uz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        for j in range(f):
            rx = centroids[j, 0] - ox
            ry = centroids[j, 1] - oy
            rz = centroids[j, 2] - oz
            along = rx * ux + ry * uy + rz * uz
            perp2 = rx * rx + ry * ry + rz * rz - along * along
            mask[i, j] = (along > -radius[j]) & (perp2 < radius[j] * radius[j])
    return mask
