"""Numba visibility backend: a BVH built once on the rest mesh, refit every frame, any-hit Möller–Trumbore.

Layout (all flat arrays so the kernels stay in nopython mode):

* nodes in depth-first pre-order, so a node's left child is ``i + 1`` and its right child ``right[i] > i``;
  a leaf has ``count[i] > 0`` triangles ``faces[start[i] : start[i] + count[i]]`` (faces are re-ordered);
* ``vptr``/``vidx`` (CSR): the distinct vertices each leaf touches, so a refit reads every vertex of a leaf
  once (a vertex shared by the leaf's triangles is read once, not up to six times);
* bounds per frame ``(N, 6)`` float32 ``[lo xyz, hi xyz]``; refit walks the nodes from last to first (children
  before parents).

:func:`trace_frames` runs in parallel over frames (``prange``): each frame refits its own copy of the bounds
and then traces every marker->camera segment of that frame. The segment starts ``start_offset`` metres from
the marker towards the camera (so the marker's own skin patch does not block it) and ends at the camera.
The frustum/range/pixel-size test runs first, so only rays to cameras that could see the marker are traced.

:class:`NumbaVisibility` is the backend (:class:`occlu.visibility.base.VisibilityBackend`) built on these
kernels; the cameras come packed as :class:`occlu.cameras.rig.RigArrays`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from occlu.cameras.rig import Rig
from occlu.visibility.base import DEFAULT_LEAF_SIZE, DEFAULT_START_OFFSET, VisibilityBackend

STACK = 64


@dataclass
class BVH:
    faces: np.ndarray  # (F, 3) int32, re-ordered so each leaf's triangles are contiguous
    order: np.ndarray  # (F,) int64, faces[k] = original_faces[order[k]]
    right: np.ndarray  # (N,) int32 right child (left child is i + 1); -1 for leaves
    start: np.ndarray  # (N,) int32 first triangle of a leaf
    count: np.ndarray  # (N,) int32 triangles in a leaf (0 for inner nodes)
    vptr: np.ndarray  # (N + 1,) int32 CSR into vidx (empty for inner nodes)
    vidx: np.ndarray  # (K,) int32 distinct vertex indices per leaf
    leaf_size: int

    @property
    def num_nodes(self) -> int:
        return self.right.shape[0]

    def bounds(self, vertices: np.ndarray) -> np.ndarray:
        """Bounds (N, 6) float32 for one frame of vertices (V, 3)."""
        out = np.empty((self.num_nodes, 6), np.float32)
        _refit(np.ascontiguousarray(vertices, np.float32), self.right, self.count, self.vptr, self.vidx, out)
        return out


def _box_area(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    d = np.maximum(hi - lo, 0.0)
    return 2.0 * (d[..., 0] * d[..., 1] + d[..., 1] * d[..., 2] + d[..., 2] * d[..., 0])


def build_bvh(vertices: np.ndarray, faces: np.ndarray, leaf_size: int = 4) -> BVH:
    """BVH over the triangles of one (rest) mesh, split by the surface-area heuristic: each node's triangles,
    sorted by centroid along each axis in turn, are cut where (box area x triangles) of the two sides is least,
    until a node holds at most ``leaf_size`` triangles. On the low-resolution body occluder (rig8, 56 markers)
    the traced rays ran 1.4-1.6x faster with leaves of 4 than with the earlier median split of the longest axis
    and leaves of 8 (docs/generate.md); the answers do not depend on the tree's shape."""
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    nf = faces.shape[0]
    if nf == 0:
        z = np.zeros(0, np.int32)
        return BVH(np.zeros((0, 3), np.int32), np.zeros(0, np.int64), z, z, z, np.zeros(1, np.int32), z, leaf_size)
    tri = vertices[faces]
    tlo, thi, cent = tri.min(axis=1), tri.max(axis=1), tri.mean(axis=1)
    order = np.arange(nf)
    right, start, count = [], [], []
    # explicit stack of (lo, hi) ranges into `order`, pre-order numbering
    stack = [(0, nf, -1)]  # (lo, hi, parent-slot to patch with this node's index as right child)
    while stack:
        lo, hi, patch = stack.pop()
        i = len(right)
        if patch >= 0:
            right[patch] = i
        n = hi - lo
        if n <= leaf_size:
            right.append(-1)
            start.append(lo)
            count.append(n)
            continue
        idx = order[lo:hi]
        k = np.arange(1, n)
        best_cost, best_mid, best_order = np.inf, n // 2, idx
        for axis in range(3):
            srt = idx[np.argsort(cent[idx, axis], kind="stable")]
            a, b = tlo[srt], thi[srt]
            left = _box_area(np.minimum.accumulate(a)[:-1], np.maximum.accumulate(b)[:-1])
            rite = _box_area(np.minimum.accumulate(a[::-1])[::-1][1:], np.maximum.accumulate(b[::-1])[::-1][1:])
            cost = left * k + rite * (n - k)
            j = int(np.argmin(cost))
            if cost[j] < best_cost:
                best_cost, best_mid, best_order = cost[j], j + 1, srt
        order[lo:hi] = best_order
        right.append(0)  # patched when the right child is created
        start.append(lo)
        count.append(0)
        # push right first so the left child is numbered i + 1
        stack.append((lo + best_mid, hi, i))
        stack.append((lo, lo + best_mid, -1))
    right = np.asarray(right, np.int32)
    start = np.asarray(start, np.int32)
    count = np.asarray(count, np.int32)
    sf = faces[order].astype(np.int32)
    vptr = np.zeros(len(right) + 1, np.int32)
    chunks = []
    for i in range(len(right)):
        if count[i] > 0:
            u = np.unique(sf[start[i]:start[i] + count[i]].ravel())
            chunks.append(u)
            vptr[i + 1] = u.size
    vptr = np.cumsum(vptr).astype(np.int32)
    vidx = np.concatenate(chunks).astype(np.int32)
    return BVH(sf, order, right, start, count, vptr, vidx, leaf_size)


@nb.njit(cache=True, fastmath=True, nogil=True)
def _refit(verts, right, count, vptr, vidx, out):
    n = right.shape[0]
    for i in range(n - 1, -1, -1):
        if count[i] > 0:
            lx = ly = lz = np.float32(np.inf)
            hx = hy = hz = np.float32(-np.inf)
            for k in range(vptr[i], vptr[i + 1]):
                v = vidx[k]
                x = verts[v, 0]
                y = verts[v, 1]
                z = verts[v, 2]
                lx = min(lx, x)
                ly = min(ly, y)
                lz = min(lz, z)
                hx = max(hx, x)
                hy = max(hy, y)
                hz = max(hz, z)
            out[i, 0] = lx
            out[i, 1] = ly
            out[i, 2] = lz
            out[i, 3] = hx
            out[i, 4] = hy
            out[i, 5] = hz
        else:
            a = i + 1
            b = right[i]
            for d in range(3):
                out[i, d] = min(out[a, d], out[b, d])
                out[i, d + 3] = max(out[a, d + 3], out[b, d + 3])


@nb.njit(cache=True, fastmath=False, nogil=True, inline="always")
def _segment_hits_triangle(ox, oy, oz, dx, dy, dz, tmax, verts, f0, f1, f2):
    # Möller–Trumbore; a hit anywhere on the closed triangle with 0 < t < tmax counts
    ax = verts[f0, 0]
    ay = verts[f0, 1]
    az = verts[f0, 2]
    e1x = verts[f1, 0] - ax
    e1y = verts[f1, 1] - ay
    e1z = verts[f1, 2] - az
    e2x = verts[f2, 0] - ax
    e2y = verts[f2, 1] - ay
    e2z = verts[f2, 2] - az
    px = dy * e2z - dz * e2y
    py = dz * e2x - dx * e2z
    pz = dx * e2y - dy * e2x
    det = e1x * px + e1y * py + e1z * pz
    if abs(det) < 1e-14:
        return False
    inv = 1.0 / det
    sx = ox - ax
    sy = oy - ay
    sz = oz - az
    u = (sx * px + sy * py + sz * pz) * inv
    if u < 0.0 or u > 1.0:
        return False
    qx = sy * e1z - sz * e1y
    qy = sz * e1x - sx * e1z
    qz = sx * e1y - sy * e1x
    v = (dx * qx + dy * qy + dz * qz) * inv
    if v < 0.0 or u + v > 1.0:
        return False
    t = (e2x * qx + e2y * qy + e2z * qz) * inv
    return t > 0.0 and t < tmax


@nb.njit(cache=True, fastmath=False, nogil=True)
def _occluded(ox, oy, oz, dx, dy, dz, tmax, bounds, right, start, count, faces, verts):
    if right.shape[0] == 0:
        return False
    ix = 1.0 / dx if dx != 0.0 else 1e30
    iy = 1.0 / dy if dy != 0.0 else 1e30
    iz = 1.0 / dz if dz != 0.0 else 1e30
    stack = np.empty(STACK, np.int32)
    sp = 0
    stack[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        i = stack[sp]
        # slab test against the node box
        t0 = (bounds[i, 0] - ox) * ix
        t1 = (bounds[i, 3] - ox) * ix
        tn = min(t0, t1)
        tf = max(t0, t1)
        t0 = (bounds[i, 1] - oy) * iy
        t1 = (bounds[i, 4] - oy) * iy
        tn = max(tn, min(t0, t1))
        tf = min(tf, max(t0, t1))
        t0 = (bounds[i, 2] - oz) * iz
        t1 = (bounds[i, 5] - oz) * iz
        tn = max(tn, min(t0, t1))
        tf = min(tf, max(t0, t1))
        if tf < max(tn, 0.0) or tn > tmax:
            continue
        c = count[i]
        if c > 0:
            s = start[i]
            for k in range(s, s + c):
                if _segment_hits_triangle(ox, oy, oz, dx, dy, dz, tmax, verts, faces[k, 0], faces[k, 1], faces[k, 2]):
                    return True
        else:
            stack[sp] = right[i]
            stack[sp + 1] = i + 1
            sp += 2
    return False


@nb.njit(cache=True, nogil=True, inline="always")
def _in_view(mx, my, mz, c, R, t, intr, size, near, far, min_px, diam):
    xc = R[c, 0, 0] * mx + R[c, 0, 1] * my + R[c, 0, 2] * mz + t[c, 0]
    yc = R[c, 1, 0] * mx + R[c, 1, 1] * my + R[c, 1, 2] * mz + t[c, 1]
    zc = R[c, 2, 0] * mx + R[c, 2, 1] * my + R[c, 2, 2] * mz + t[c, 2]
    if not (zc >= near[c] and zc <= far[c]) or zc <= 0.0:
        return False
    u = intr[c, 0] * xc / zc + intr[c, 2]
    v = intr[c, 1] * yc / zc + intr[c, 3]
    if not (u >= 0.0 and u < size[c, 0] and v >= 0.0 and v < size[c, 1]):
        return False
    return intr[c, 0] * diam / zc >= min_px[c]


@nb.njit(parallel=True, cache=True, nogil=True)
def trace_frames(markers, verts, faces, right, start, count, vptr, vidx,
                 s_bounds, s_faces, s_verts, s_right, s_start, s_count,
                 R, t, pos, intr, size, near, far, min_px, diam, start_offset, out):
    """markers (T, M, 3) f32, verts (T, V, 3) f32 -> out (T, M, C) uint8 (1 = this camera sees it).

    Cameras as in :class:`occlu.cameras.rig.RigArrays`: ``R`` (C,3,3), ``t`` and ``pos`` (C,3), ``intr`` (C,4)
    fx fy cx cy, ``size`` (C,2) width height, ``near``/``far``/``min_px`` (C,)."""
    nt = markers.shape[0]
    nm = markers.shape[1]
    nc = R.shape[0]
    nn = right.shape[0]
    for f in nb.prange(nt):
        vf = verts[f]
        bounds = np.empty((nn, 6), np.float32)
        _refit(vf, right, count, vptr, vidx, bounds)
        for m in range(nm):
            mx = np.float64(markers[f, m, 0])
            my = np.float64(markers[f, m, 1])
            mz = np.float64(markers[f, m, 2])
            for c in range(nc):
                out[f, m, c] = 0
                if not (np.isfinite(mx) and np.isfinite(my) and np.isfinite(mz)):
                    continue
                if not _in_view(mx, my, mz, c, R, t, intr, size, near, far, min_px, diam):
                    continue
                dx = pos[c, 0] - mx
                dy = pos[c, 1] - my
                dz = pos[c, 2] - mz
                dist = np.sqrt(dx * dx + dy * dy + dz * dz)
                if dist <= start_offset:
                    continue
                dx /= dist
                dy /= dist
                dz /= dist
                ox = mx + start_offset * dx
                oy = my + start_offset * dy
                oz = mz + start_offset * dz
                tmax = dist - start_offset
                if _occluded(ox, oy, oz, dx, dy, dz, tmax, bounds, right, start, count, faces, vf):
                    continue
                if _occluded(ox, oy, oz, dx, dy, dz, tmax, s_bounds, s_right, s_start, s_count, s_faces, s_verts):
                    continue
                out[f, m, c] = 1


@nb.njit(parallel=True, cache=True, nogil=True)
def refit_frames(verts, right, count, vptr, vidx, out):
    """Refit only (for benchmarks): verts (T, V, 3) -> out (T, N, 6)."""
    for f in nb.prange(verts.shape[0]):
        _refit(verts[f], right, count, vptr, vidx, out[f])


@nb.njit(parallel=True, cache=True, nogil=True)
def segment_hits(origins, dirs, tmax, bounds, right, start, count, faces, verts, out):
    """Any-hit for explicit rays against one frame (used by tests): out (R,) uint8."""
    for r in nb.prange(origins.shape[0]):
        out[r] = _occluded(origins[r, 0], origins[r, 1], origins[r, 2], dirs[r, 0], dirs[r, 1], dirs[r, 2], tmax[r],
                           bounds, right, start, count, faces, verts)


class NumbaVisibility(VisibilityBackend):
    """The numba backend: body BVH built once on ``rest_vertices``, refit per frame; obstacles in a static BVH.

    An any-hit answer does not depend on the tree's shape, so the tree built on one body's rest pose serves every
    body with the same faces. Frames are traced ``chunk`` at a time (the float32 copies of markers and vertices
    stay bounded).
    """

    name = "numba"
    chunk = 512

    def __init__(self, rig: Rig, rest_vertices: np.ndarray, faces: np.ndarray, *,
                 leaf_size: int = DEFAULT_LEAF_SIZE, start_offset: float = DEFAULT_START_OFFSET, model=None):
        super().__init__(rig, rest_vertices, faces, leaf_size=leaf_size, start_offset=start_offset, model=model)
        self.bvh = build_bvh(rest_vertices, self.faces, self.leaf_size)
        ov, of = rig.obstacle_mesh()
        self.static_bvh = build_bvh(ov, of, self.leaf_size)
        self.static_verts = np.ascontiguousarray(ov, np.float32).reshape(-1, 3)
        self.static_bounds = self.static_bvh.bounds(self.static_verts) if len(of) else np.zeros((0, 6), np.float32)
        self.cameras = rig.packed()

    def trace(self, markers: np.ndarray, vertices: np.ndarray, progress=None, normals=None) -> np.ndarray:
        T, M = markers.shape[:2]
        out = np.zeros((T, M, self.rig.num_cameras), np.uint8)
        b, s, c = self.bvh, self.static_bvh, self.cameras
        mod = self.model
        for lo in range(0, T, self.chunk):
            hi = min(T, lo + self.chunk)
            if mod is not None:
                trace_frames_model(
                    np.ascontiguousarray(markers[lo:hi], np.float32), np.ascontiguousarray(normals[lo:hi], np.float32),
                    np.ascontiguousarray(vertices[lo:hi], np.float32),
                    b.faces, b.right, b.start, b.count, b.vptr, b.vidx,
                    self.static_bounds, s.faces, self.static_verts, s.right, s.start, s.count,
                    c.R, c.t, c.position, c.intrinsics, c.size, c.near, c.far, c.min_marker_px,
                    float(self.rig.marker_diameter), np.ascontiguousarray(mod.disc_samples(), np.float64),
                    mod.sphere_radius(self.rig), mod.need, mod.cos_max, bool(mod.floor), float(mod.floor_height),
                    out[lo:hi])
                if progress is not None:
                    progress.update(hi - lo)
                continue
            trace_frames(
                np.ascontiguousarray(markers[lo:hi], np.float32), np.ascontiguousarray(vertices[lo:hi], np.float32),
                b.faces, b.right, b.start, b.count, b.vptr, b.vidx,
                self.static_bounds, s.faces, self.static_verts, s.right, s.start, s.count,
                c.R, c.t, c.position, c.intrinsics, c.size, c.near, c.far, c.min_marker_px,
                float(self.rig.marker_diameter), self.start_offset, out[lo:hi])
            if progress is not None:
                progress.update(hi - lo)
        return out


@nb.njit(parallel=True, cache=True, nogil=True)
def trace_frames_model(markers, normals, verts, faces, right, start, count, vptr, vidx,
                       s_bounds, s_faces, s_verts, s_right, s_start, s_count,
                       R, t, pos, intr, size, near, far, min_px, diam,
                       disc, radius, need, cos_max, floor, floor_h, out):
    """The physical model (:class:`occlu.visibility.physical.MarkerModel`): like :func:`trace_frames`, plus

    * ``normals`` (T, M, 3) f32 unit skin normals at the markers: a camera more than the angle with
      ``cos_max`` away from the normal does not see the marker (no ray traced);
    * ``disc`` (K, 2) unit-disc points (centre first): K rays, each from the camera-facing side of the sphere of
      ``radius`` at that disc point towards the camera; the camera sees the marker when ``need`` get through
      (stops as soon as that is decided);
    * ``floor``: a ray starting below ``floor_h`` (z) is blocked."""
    nt = markers.shape[0]
    nm = markers.shape[1]
    nc = R.shape[0]
    nn = right.shape[0]
    nk = disc.shape[0]
    eps = 1e-4
    for f in nb.prange(nt):
        vf = verts[f]
        bounds = np.empty((nn, 6), np.float32)
        _refit(vf, right, count, vptr, vidx, bounds)
        for m in range(nm):
            mx = np.float64(markers[f, m, 0])
            my = np.float64(markers[f, m, 1])
            mz = np.float64(markers[f, m, 2])
            nx = np.float64(normals[f, m, 0])
            ny = np.float64(normals[f, m, 1])
            nz = np.float64(normals[f, m, 2])
            for c in range(nc):
                out[f, m, c] = 0
                if not (np.isfinite(mx) and np.isfinite(my) and np.isfinite(mz)):
                    continue
                if not _in_view(mx, my, mz, c, R, t, intr, size, near, far, min_px, diam):
                    continue
                dx = pos[c, 0] - mx
                dy = pos[c, 1] - my
                dz = pos[c, 2] - mz
                dist = np.sqrt(dx * dx + dy * dy + dz * dz)
                if dist <= radius + eps:
                    continue
                dx /= dist
                dy /= dist
                dz /= dist
                cn = nx * dx + ny * dy + nz * dz
                if cn < cos_max:
                    continue
                # disc frame: e1 = the normal's part across the view direction (the skin side is -e1)
                ax = nx - cn * dx
                ay = ny - cn * dy
                az = nz - cn * dz
                an = np.sqrt(ax * ax + ay * ay + az * az)
                if an < 1e-9:  # looking along the normal (or no normal): any axis across the view
                    if abs(dz) < 0.9:
                        ax, ay, az = -dy, dx, 0.0
                    else:
                        ax, ay, az = 0.0, -dz, dy
                    an = np.sqrt(ax * ax + ay * ay + az * az)
                ax /= an
                ay /= an
                az /= an
                bx = dy * az - dz * ay
                by = dz * ax - dx * az
                bz = dx * ay - dy * ax
                ok = 0
                bad = 0
                for k in range(nk):
                    u = disc[k, 0]
                    v = disc[k, 1]
                    w = np.sqrt(max(0.0, 1.0 - u * u - v * v))
                    px = mx + radius * (u * ax + v * bx + w * dx) + eps * dx
                    py = my + radius * (u * ay + v * by + w * dy) + eps * dy
                    pz = mz + radius * (u * az + v * bz + w * dz) + eps * dz
                    blocked = floor and pz < floor_h
                    if not blocked:
                        ex = pos[c, 0] - px
                        ey = pos[c, 1] - py
                        ez = pos[c, 2] - pz
                        L = np.sqrt(ex * ex + ey * ey + ez * ez)
                        ex /= L
                        ey /= L
                        ez /= L
                        blocked = _occluded(px, py, pz, ex, ey, ez, L, bounds, right, start, count, faces, vf)
                        if not blocked:
                            blocked = _occluded(px, py, pz, ex, ey, ez, L, s_bounds, s_right, s_start, s_count,
                                                s_faces, s_verts)
                    if blocked:
                        bad += 1
                        if nk - bad < need:
                            break
                    else:
                        ok += 1
                        if ok >= need:
                            break
                if ok >= need:
                    out[f, m, c] = 1

