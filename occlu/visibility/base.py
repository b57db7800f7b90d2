"""The one shape every visibility backend has (the way trimesh's ``ray/`` intersectors share one class shape).

A backend is built once for one camera rig and one body mesh *topology* (its faces, plus rest vertices to build
any acceleration structure on) and then answers, for many takes of bodies with those faces::

    tracer = SomeBackend(rig, rest_vertices, faces, leaf_size=8, start_offset=0.002)
    flags = tracer.flags(markers, vertices)                    # (T, M, C) uint8, 1 = camera c sees marker m
    counts = tracer(markers, vertices)                         # (T, M) uint8 camera counts
    counts, seen = tracer(markers, vertices, per_camera=True)  # + (T, M, C) bool

With a physical model (``model=``, :class:`occlu.visibility.physical.MarkerModel`: the marker as a sphere seen by
several rays, a maximum angle to the skin normal, the floor) the calls also take the skin ``normals`` (T, M, 3) at
the markers; without one (or with its centre-ray setting) a backend traces the one centre ray of the original model.

The rig is bound at construction because its obstacles are static geometry the backend prepares once (the numba
backend builds a second BVH for them) and its cameras are packed once (:meth:`occlu.cameras.rig.Rig.packed`).
The deforming body is not: ``vertices`` come with every call, so a backend never holds per-take state and one
instance serves every body of the topology. A subclass implements :meth:`VisibilityBackend.trace` only;
:meth:`~VisibilityBackend.flags` checks the shapes first and :meth:`~VisibilityBackend.__call__` adds the counts
and the optional 2D blob merge.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from occlu.cameras.rig import Rig

DEFAULT_START_OFFSET = 0.002  # metres from the marker towards the camera before the segment starts
DEFAULT_LEAF_SIZE = 4  # triangles per BVH leaf (backends without a BVH ignore it)


def in_view(rig: Rig, markers: np.ndarray) -> np.ndarray:
    """Geometric part of the test (frustum, depth range, pixel size): (T, M, C) bool, False for NaN markers."""
    markers = np.asarray(markers, np.float64)
    return np.stack([c.in_view(markers, rig.marker_diameter) for c in rig.cameras], axis=-1)


class VisibilityBackend(ABC):
    """Ray-traced visibility of markers for one rig and one body mesh topology (see the module docstring)."""

    #: the name the backend is chosen by (``--backend``, :func:`occlu.visibility.make_visibility`)
    name: ClassVar[str] = ""

    def __init__(self, rig: Rig, rest_vertices: np.ndarray, faces: np.ndarray, *,
                 leaf_size: int = DEFAULT_LEAF_SIZE, start_offset: float = DEFAULT_START_OFFSET, model=None):
        self.rig = rig
        #: the physical model (None: the original centre ray)
        self.model = None if model is None or model.is_centre_ray else model
        self.start_offset = float(start_offset)
        self.leaf_size = int(leaf_size)
        self.faces = np.ascontiguousarray(faces, np.int32)
        self.num_vertices = int(np.asarray(rest_vertices).shape[0])

    @property
    def backend(self) -> str:
        """The backend's name (kept for callers that read ``vis.backend``)."""
        return self.name

    @abstractmethod
    def trace(self, markers: np.ndarray, vertices: np.ndarray, progress=None, normals=None) -> np.ndarray:
        """(T, M, C) uint8 flags for markers (T, M, 3) and posed vertices (T, V, 3) whose shapes
        :meth:`flags` has checked (``normals`` (T, M, 3) too when :attr:`model` is set). ``progress``
        (optional, tqdm-like) is advanced by frames done."""

    def flags(self, markers: np.ndarray, vertices: np.ndarray, progress=None, normals=None) -> np.ndarray:
        """(T, M, C) uint8: 1 where camera c sees marker m in frame t.

        ``markers`` (T, M, 3) or (M, 3), NaN for a missing marker; ``vertices`` (T, V, 3) or one mesh (V, 3)
        for every frame; ``normals`` (shaped like ``markers``): unit skin normals at the markers, needed by a
        physical :attr:`model` (ignored without one).
        """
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
        if self.model is None:
            return self.trace(markers, vertices, progress)
        if normals is None:
            raise ValueError("the physical model needs the skin normals at the markers (normals=)")
        normals = np.asarray(normals)
        if normals.ndim == 2:
            normals = normals[None]
        if normals.shape != markers.shape:
            raise ValueError(f"normals {normals.shape} and markers {markers.shape} disagree")
        return self.trace(markers, vertices, progress, normals)

    def __call__(self, markers: np.ndarray, vertices: np.ndarray, per_camera: bool = False, progress=None,
                 merge_px: float | None = None, normals=None):
        """Camera count per marker per frame (T, M) uint8, and the (T, M, C) bool flags with ``per_camera``.

        ``merge_px``: drop a marker from a camera when another marker it sees projects within that many pixels
        of it there (unresolvable blobs, :func:`occlu.cameras.triangulation.merge_2d`).
        """
        f = self.flags(markers, vertices, progress, normals)
        if merge_px:
            from occlu.visibility.merge import merge_blobs

            f = merge_blobs(self.rig, np.asarray(markers).reshape(f.shape[0], f.shape[1], 3), f, merge_px)
        counts = f.sum(axis=-1, dtype=np.uint8)
        return (counts, f.astype(bool)) if per_camera else counts


__all__ = ["VisibilityBackend", "in_view", "DEFAULT_START_OFFSET", "DEFAULT_LEAF_SIZE"]
