"""Ray-traced marker visibility: which cameras of a rig see each marker in each frame.

One class shape, two backends (the trimesh ``ray/`` pattern; the shape is
:class:`~occlu.visibility.base.VisibilityBackend`):

* ``"numba"`` (default): BVH built once on the rest mesh, refit every frame, parallel any-hit
  Möller–Trumbore (:class:`occlu.visibility.numba_bvh.NumbaVisibility`);
* ``"embree"``: embreex, scene rebuilt every frame (:class:`occlu.visibility.embree.EmbreeVisibility`; embreex
  is imported only when one is made).

:data:`BACKENDS` names each backend's module and class, imported when a tracer is first made (the way
:mod:`occlu.formats` lists its readers), so importing this package needs neither numba nor embreex.

A camera sees a marker iff the marker is inside its frustum and depth range, its projected diameter
``fx * D / z_cam`` is at least the camera's ``min_marker_px``, and the segment from the marker (moved
``start_offset`` towards the camera) to the camera crosses no body triangle and no obstacle triangle.
A marker is reconstructable iff at least ``rig.min_cameras`` cameras see it. The physical model
(:mod:`occlu.visibility.physical`: the marker as a sphere seen by several rays, a maximum angle to the skin
normal, the floor) is the ``model=`` argument; it needs the skin normals at the markers (``normals=``).

Usage::

    vis = make_visibility("numba", rig, body.rest_vertices, body.faces)  # builds the BVH once
    counts = vis(markers, vertices)                                      # (T, M) uint8
    counts, flags = vis(markers, vertices, per_camera=True)              # flags (T, M, C) bool
    counts = visibility(rig, markers, vertices, faces)                   # one-shot convenience

``Visibility(rig, rest_vertices, faces, backend="numba")`` is the same as :func:`make_visibility`.
"""
from __future__ import annotations

import importlib

import numpy as np

from occlu.cameras.rig import Rig
from occlu.visibility.base import DEFAULT_LEAF_SIZE, DEFAULT_START_OFFSET, VisibilityBackend, in_view

#: backend name -> (module, class) of its :class:`VisibilityBackend`; the first is the default
BACKENDS: dict[str, tuple[str, str]] = {
    "numba": ("occlu.visibility.numba_bvh", "NumbaVisibility"),
    "embree": ("occlu.visibility.embree", "EmbreeVisibility"),
}


def backend_class(backend: str) -> type[VisibilityBackend]:
    """The class of a backend by name (ValueError naming the choices for an unknown one)."""
    try:
        module, name = BACKENDS[backend]
    except (KeyError, TypeError):
        raise ValueError(f"unknown visibility backend {backend!r} (choose from {', '.join(BACKENDS)})") from None
    return getattr(importlib.import_module(module), name)


def make_visibility(backend: str, rig: Rig, rest_vertices: np.ndarray, faces: np.ndarray, *,
                    leaf_size: int = DEFAULT_LEAF_SIZE,
                    start_offset: float = DEFAULT_START_OFFSET, model=None) -> VisibilityBackend:
    """The ``backend`` tracer for one rig and one body mesh topology (ValueError for an unknown name).
    ``model``: a :class:`occlu.visibility.physical.MarkerModel` (None: the original centre ray)."""
    return backend_class(backend)(rig, rest_vertices, faces, leaf_size=leaf_size, start_offset=start_offset,
                                  model=model)


def Visibility(rig: Rig, rest_vertices: np.ndarray, faces: np.ndarray, backend: str = "numba",
               leaf_size: int = DEFAULT_LEAF_SIZE, start_offset: float = DEFAULT_START_OFFSET) -> VisibilityBackend:
    """:func:`make_visibility` with the argument order callers have always used (backend as a keyword)."""
    return make_visibility(backend, rig, rest_vertices, faces, leaf_size=leaf_size, start_offset=start_offset)


def visibility(rig: Rig, markers: np.ndarray, vertices: np.ndarray, faces: np.ndarray, backend: str = "numba",
               per_camera: bool = False, rest_vertices: np.ndarray | None = None,
               start_offset: float = DEFAULT_START_OFFSET, leaf_size: int = DEFAULT_LEAF_SIZE,
               merge_px: float | None = None,
               progress=None, model=None, normals=None):
    """Camera count per marker per frame ``(T, M)`` uint8 (and per-camera flags ``(T, M, C)`` if asked).

    ``markers`` (T, M, 3) with NaN for missing, ``vertices`` (T, V, 3) posed body, ``faces`` (F, 3). The numba
    BVH is built on ``rest_vertices`` (default: the first frame). Reuse :func:`make_visibility` to build it once
    for many takes of one body. ``merge_px``: drop a marker from a camera when another marker projects within
    that many pixels of it there (unresolvable blobs).
    """
    vertices = np.asarray(vertices)
    rest = vertices[0] if rest_vertices is None and vertices.ndim == 3 else (
        vertices if rest_vertices is None else rest_vertices)
    vis = make_visibility(backend, rig, rest, faces, leaf_size=leaf_size, start_offset=start_offset, model=model)
    return vis(markers, vertices, per_camera=per_camera, progress=progress, merge_px=merge_px, normals=normals)


def reconstructable(rig: Rig, camera_count: np.ndarray) -> np.ndarray:
    """(T, M) bool: seen by at least ``rig.min_cameras`` cameras."""
    return np.asarray(camera_count) >= rig.min_cameras


__all__ = ["make_visibility", "backend_class", "Visibility", "VisibilityBackend", "visibility", "in_view",
           "reconstructable", "BACKENDS", "DEFAULT_START_OFFSET", "DEFAULT_LEAF_SIZE"]
