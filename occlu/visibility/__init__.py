"""Ray-traced marker visibility: which cameras of a rig see each marker in each frame.

One interface, two backends (the trimesh ``ray/`` pattern):

* ``"numba"`` (default): BVH built once on the rest mesh, refit every frame, parallel any-hit
  Möller–Trumbore (:mod:`occlu.visibility.numba_bvh`);
* ``"embree"``: embreex, scene rebuilt every frame (:mod:`occlu.visibility.embree`).

A camera sees a marker iff the marker is inside its frustum and depth range, its projected diameter
``fx * D / z_cam`` is at least the camera's ``min_marker_px``, and the segment from the marker (moved
``start_offset`` towards the camera) to the camera crosses no body triangle and no obstacle triangle.
A marker is reconstructable iff at least ``rig.min_cameras`` cameras see it.

Usage::

    vis = Visibility(rig, body.rest_vertices, body.faces)       # builds the BVH once
    counts = vis(markers, vertices)                              # (T, M) uint8
    counts, flags = vis(markers, vertices, per_camera=True)      # flags (T, M, C) bool
    counts = visibility(rig, markers, vertices, faces)           # one-shot convenience
"""
from __future__ import annotations

import numpy as np

from occlu.cameras.rig import Rig
from occlu.visibility import numba_bvh

BACKENDS = ("numba", "embree")
DEFAULT_START_OFFSET = 0.002  # metres from the marker towards the camera before the segment starts


def in_view(rig: Rig, markers: np.ndarray) -> np.ndarray:
    """Geometric part of the test (frustum, depth range, pixel size): (T, M, C) bool, False for NaN markers."""
    markers = np.asarray(markers, np.float64)
    return np.stack([c.in_view(markers, rig.marker_diameter) for c in rig.cameras], axis=-1)


class Visibility:
    """Visibility for one rig and one body mesh topology (the BVH is built once, on ``rest_vertices``)."""

    def __init__(self, rig: Rig, rest_vertices: np.ndarray, faces: np.ndarray, backend: str = "numba",
                 leaf_size: int = 8, start_offset: float = DEFAULT_START_OFFSET):
        if backend not in BACKENDS:
            raise ValueError(f"unknown visibility backend {backend!r} (choose from {', '.join(BACKENDS)})")
        if backend == "embree":
            try:
                import embreex  # noqa: F401
            except ImportError as e:  # pragma: no cover - embreex is a dependency
                raise ImportError("the embree backend needs the embreex package") from e
        self.rig = rig
        self.backend = backend
        self.start_offset = float(start_offset)
        self.faces = np.ascontiguousarray(faces, np.int32)
        self.num_vertices = int(np.asarray(rest_vertices).shape[0])
        if backend == "numba":
            self.bvh = numba_bvh.build_bvh(rest_vertices, self.faces, leaf_size)
            ov, of = rig.obstacle_mesh()
            self.static_bvh = numba_bvh.build_bvh(ov, of, leaf_size)
            self.static_verts = np.ascontiguousarray(ov, np.float32).reshape(-1, 3)
            self.static_bounds = self.static_bvh.bounds(self.static_verts) if len(of) else np.zeros((0, 6), np.float32)
            self.cams = {k: np.ascontiguousarray(v) for k, v in rig.packed().items()}

    def flags(self, markers: np.ndarray, vertices: np.ndarray, progress=None, chunk: int = 512) -> np.ndarray:
        """(T, M, C) uint8: 1 where camera c sees marker m in frame t."""
        markers = np.asarray(markers)
        vertices = np.asarray(vertices)
        if markers.ndim == 2:
            markers = markers[None]
        if vertices.ndim == 2:
            vertices = np.broadcast_to(vertices, (markers.shape[0],) + vertices.shape)
        if markers.shape[-1] != 3 or vertices.shape[-1] != 3 or markers.shape[0] != vertices.shape[0]:
            raise ValueError(f"markers (T,M,3) and vertices (T,V,3) disagree: {markers.shape} vs {vertices.shape}")
        if vertices.shape[1] != self.num_vertices:
            raise ValueError(f"vertices have {vertices.shape[1]} points, the mesh has {self.num_vertices}")
        T, M = markers.shape[:2]
        C = self.rig.num_cameras
        if self.backend == "embree":
            from occlu.visibility import embree

            return embree.trace_frames(self.rig, markers, vertices, self.faces, self.start_offset,
                                       in_view(self.rig, markers), progress)
        out = np.zeros((T, M, C), np.uint8)
        b, s, c = self.bvh, self.static_bvh, self.cams
        for lo in range(0, T, chunk):
            hi = min(T, lo + chunk)
            numba_bvh.trace_frames(
                np.ascontiguousarray(markers[lo:hi], np.float32), np.ascontiguousarray(vertices[lo:hi], np.float32),
                b.faces, b.right, b.start, b.count, b.vptr, b.vidx,
                self.static_bounds, s.faces, self.static_verts, s.right, s.start, s.count,
                c["R"], c["t"], c["pos"], c["intr"], c["size"], c["range"],
                float(self.rig.marker_diameter), self.start_offset, out[lo:hi])
            if progress is not None:
                progress.update(hi - lo)
        return out

    def __call__(self, markers: np.ndarray, vertices: np.ndarray, per_camera: bool = False, progress=None,
                 merge_px: float | None = None):
        f = self.flags(markers, vertices, progress)
        if merge_px:
            from occlu.cameras.triangulation import merge_2d

            f = merge_2d(self.rig, np.asarray(markers).reshape(f.shape[0], f.shape[1], 3), f, merge_px)
        counts = f.sum(axis=-1, dtype=np.uint8)
        return (counts, f.astype(bool)) if per_camera else counts


def visibility(rig: Rig, markers: np.ndarray, vertices: np.ndarray, faces: np.ndarray, backend: str = "numba",
               per_camera: bool = False, rest_vertices: np.ndarray | None = None,
               start_offset: float = DEFAULT_START_OFFSET, leaf_size: int = 8, merge_px: float | None = None,
               progress=None):
    """Camera count per marker per frame ``(T, M)`` uint8 (and per-camera flags ``(T, M, C)`` if asked).

    ``markers`` (T, M, 3) with NaN for missing, ``vertices`` (T, V, 3) posed body, ``faces`` (F, 3). The numba
    BVH is built on ``rest_vertices`` (default: the first frame). Reuse :class:`Visibility` to build it once
    for many takes of one body. ``merge_px``: drop a marker from a camera when another marker projects within
    that many pixels of it there (unresolvable blobs).
    """
    vertices = np.asarray(vertices)
    rest = vertices[0] if rest_vertices is None and vertices.ndim == 3 else (
        vertices if rest_vertices is None else rest_vertices)
    vis = Visibility(rig, rest, faces, backend=backend, leaf_size=leaf_size, start_offset=start_offset)
    return vis(markers, vertices, per_camera=per_camera, progress=progress, merge_px=merge_px)


def reconstructable(rig: Rig, camera_count: np.ndarray) -> np.ndarray:
    """(T, M) bool: seen by at least ``rig.min_cameras`` cameras."""
    return np.asarray(camera_count) >= rig.min_cameras


__all__ = ["Visibility", "visibility", "in_view", "reconstructable", "BACKENDS", "DEFAULT_START_OFFSET"]
