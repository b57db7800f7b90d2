"""How rigidly each generated marker rides a bone: the check behind a marker layout's bone binding.

``cmu-occlu generate`` places a marker on the skinned body mesh, so it moves with the skin, which the body model
blends between the bones near it. The solver's subject calibration and kinematic fit assume the opposite: a marker
is a fixed point in the frame of the one bone its layout rule names (``bone``). How far apart the two are, marker
by marker, is measured here on a generated file's clean marker positions and ground-truth skeleton:

* **wobble** on a bone: the mean distance of the marker's position in that bone's frame,
  ``o_t = R_b(t)^T (x_t - p_b(t))``, from its mean over the take, averaged over takes. Zero for a marker rigidly
  on the bone; large for one that the skin carries with a neighbouring bone.
* **drift** from rest: the take's mean ``o_t`` minus the marker's offset with the body at rest -- how far the
  effective point the calibration sees lies from where the rest pose (and the solver's body-shape prior) puts it.

Pure arrays: no file format, no body model (the benchmark that reads the files is
``benchmarks/marker_rigidity.py``).
"""
from __future__ import annotations

import numpy as np

__all__ = ["bone_frame_offsets", "wobble", "candidate_bones"]


def bone_frame_offsets(markers: np.ndarray, joints: np.ndarray, rotations: np.ndarray, bone: int) -> np.ndarray:
    """(T, M, 3): every marker of ``markers`` (T, M, 3) in the frame of joint ``bone``, from ``joints`` (T, J, 3) and
    global ``rotations`` (T, J, 3, 3) (relative to the rest pose: the frame is world-aligned at rest)."""
    return np.einsum("tba,tmb->tma", rotations[:, bone], markers - joints[:, bone, None])


def wobble(markers: np.ndarray, joints: np.ndarray, rotations: np.ndarray, bones) -> np.ndarray:
    """(M,) per marker ``m`` of ``markers`` (T, M, 3): the mean distance (the input's unit) of its offset in the
    frame of ``bones[m]`` from the offset's mean over the frames (NaN frames skipped; NaN where fewer than 2)."""
    bones = np.asarray(bones, dtype=np.int64)
    if bones.shape != (markers.shape[1],):
        raise ValueError(f"bones: {bones.shape} for {markers.shape[1]} markers")
    out = np.full(len(bones), np.nan)
    for m, b in enumerate(bones):
        o = bone_frame_offsets(markers[:, m:m + 1], joints, rotations, int(b))[:, 0]
        ok = np.isfinite(o).all(-1)
        if ok.sum() >= 2:
            o = o[ok]
            out[m] = float(np.linalg.norm(o - o.mean(0), axis=-1).mean())
    return out


def candidate_bones(parents, bone: int) -> list[int]:
    """``bone``, its parent (if any) and its children: the bones a marker bound to ``bone`` could ride instead."""
    parents = np.asarray(parents)
    out = [int(bone)]
    if parents[bone] >= 0:
        out.append(int(parents[bone]))
    out += [int(c) for c in np.flatnonzero(parents == bone)]
    return out
