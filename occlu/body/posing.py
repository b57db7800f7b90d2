"""Posing a body: the one place that decides how a :class:`~occlu.body.model.Body` is skinned.

* a bank (anny) body: linear blend skinning of the rest mesh (:func:`occlu.body.skinning.skin`);
* an SMPL-family body (``body.posedirs`` set): pose blend shapes from the local rotations, then the same
  skinning (:func:`occlu.body.smpl.skin_with_pose_blend_shapes`).

:func:`pose_body` takes a Motion; :func:`pose_vertices` takes world transforms (and local rotations) already
computed, for callers that have them (the generator computes them once per sequence and skins chunk by chunk).
``skinning`` and ``smpl`` do not import this module or each other's posing.
"""
from __future__ import annotations

import numpy as np

from occlu.body.model import Body
from occlu.body.skinning import skin
from occlu.body.smpl import skin_with_pose_blend_shapes
from occlu.core.skeleton import Motion


def pose_vertices(body: Body, global_transforms: np.ndarray, local_rotations: np.ndarray | None = None,
                  out: np.ndarray | None = None) -> np.ndarray:
    """Posed vertices (T, V, 3) float32 for world bone transforms (T, J, 4, 4) on ``body.skeleton``.

    ``local_rotations`` (T, J, 3, 3) are needed (and only used) for a body with pose blend shapes. ``out``: a
    C-contiguous float32 (T, V, 3) array to write into.
    """
    if body.posedirs is None:
        return skin(body, global_transforms, out=out)
    if local_rotations is None:
        raise ValueError(f"body {body.name!r} has pose blend shapes: its local rotations are needed to pose it")
    return skin_with_pose_blend_shapes(body, global_transforms, local_rotations, out=out)


def pose_body(body: Body, motion: Motion, out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pose ``body`` with ``motion`` (a Motion on ``body.skeleton``, same joint names and order).

    Returns ``(vertices (T,V,3) float32, global_transforms (T,J,4,4) float64)``.
    """
    if list(motion.skeleton.names) != list(body.skeleton.names):
        raise ValueError(f"motion {motion.name!r} is not on the skeleton of body {body.name!r}: retarget it first")
    g = motion.global_transforms()
    return pose_vertices(body, g, motion.rotations, out=out), g


__all__ = ["pose_body", "pose_vertices"]
