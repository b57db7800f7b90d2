"""anny's posing convention, its mapping to our Motion, and (optional) a live anny body of any shape.

anny's pose convention (its default ``pose_parameterization="local-ref"``; rig ``cmu_mb`` has no reference
orientations and an identity root orientation). With the rest frames ``P_c = [R_c | h_c]`` and the pose input
``[D_c | d_c]`` per bone:

* each bone's input ``D_c`` is a rotation **in world-aligned axes about the bone's head**; the posed world frame is
  ``W_c = W_p · [R_p^T D_c R_c | R_p^T (h_c - h_p + d_c)]`` (global = parent global × own);
* the root's input is the Hips' **absolute** world pose: ``W_0 = [D_0 | d_0]`` (identity puts the Hips at the
  origin, not at their rest height);
* vertices are skinned by ``T_c = W_c P_c^-1``.

Our Motion on a bank body's skeleton (``rest_rotations[c] = R_p^T R_c``, ``offsets[c] = R_p^T (h_c - h_p)``)
composes ``G_c = G_p [rest_rotations[c] R_local | offsets[c]]``. Hence, per frame:

* non-root bones: ``R_local = R_c^T D_c R_c`` (the world-axes rotation seen in the bone's rest frame); a nonzero
  ``d_c`` becomes a local translation ``offsets[c] + R_p^T d_c``;
* root: ``R_local = R_0^T D_0`` (``R_0 = I`` here), ``root_translation = d_0 + (0, 0, floor_shift)``, because the
  bank lifts every body by ``floor_shift`` so that its soles touch z = 0.

Only :func:`live_body` needs anny (and torch); the conversions are plain numpy.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from occlu.body.model import Body
from occlu.core.skeleton import Motion, Skeleton


def _rest_rotations_world(skeleton: Skeleton) -> np.ndarray:
    return skeleton.rest_global()[:, :3, :3]


def motion_from_anny_pose(skeleton: Skeleton, pose_parameters: np.ndarray, floor_shift: float = 0.0,
                          fps: float = 30.0, name: str = "anny-pose") -> Motion:
    """Our Motion for anny pose parameters (T,J,4,4) (or (J,4,4)) on a bank/live body's skeleton."""
    d = np.asarray(pose_parameters, dtype=np.float64)
    if d.ndim == 3:
        d = d[None]
    j = skeleton.num_joints
    if d.shape[1:] != (j, 4, 4):
        raise ValueError(f"pose_parameters must be (T, {j}, 4, 4), got {d.shape}")
    r = _rest_rotations_world(skeleton)  # (J,3,3) = R_c
    rot = np.einsum("jba,tjbc,jcd->tjad", r, d[:, :, :3, :3], r)  # R_c^T D_c R_c
    rot[:, 0] = np.einsum("ba,tbc->tac", r[0], d[:, 0, :3, :3])  # root: R_0^T D_0
    root_t = d[:, 0, :3, 3] + np.array([0.0, 0.0, floor_shift])
    local_t = None
    if np.any(d[:, 1:, :3, 3] != 0.0):
        parents = skeleton.parents
        rp = r[np.maximum(parents, 0)]
        local_t = skeleton.offsets[None] + np.einsum("jba,tjb->tja", rp, d[:, :, :3, 3])
        local_t[:, 0] = skeleton.offsets[0]
    return Motion(skeleton, rot, root_t, fps, local_translations=local_t, name=name, source="anny")


def anny_pose_from_motion(motion: Motion, floor_shift: float = 0.0) -> np.ndarray:
    """The inverse of :func:`motion_from_anny_pose` (rotations only; local translations are not mapped)."""
    r = _rest_rotations_world(motion.skeleton)
    t = motion.num_frames
    out = np.tile(np.eye(4), (t, motion.skeleton.num_joints, 1, 1))
    out[:, :, :3, :3] = np.einsum("jab,tjbc,jdc->tjad", r, motion.rotations, r)
    out[:, 0, :3, :3] = np.einsum("ab,tbc->tac", r[0], motion.rotations[:, 0])
    out[:, 0, :3, 3] = motion.root_translation - np.array([0.0, 0.0, floor_shift])
    return out


def available() -> bool:
    """Whether anny (and torch) can be imported here."""
    try:
        import anny  # noqa: F401
        import torch  # noqa: F401
    except Exception:
        return False
    return True


@lru_cache(maxsize=2)
def _model(topology: str):
    import anny
    import torch

    return anny.Anny(rig="cmu_mb", topology=topology).to(dtype=torch.float64)


PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")


def live_body(phenotype: dict | None = None, name: str = "anny-live", topology: str = "anny-noeyes-notongue") -> Body:
    """A Body of any anny shape, built with anny now (first build of a topology: about a minute, ~2 GB RAM).

    ``phenotype``: sliders in [0, 1] for gender, age, muscle, weight, height, proportions (missing ones 0.5).
    Same conventions as the bank: lifted to the floor, cmu_mb rig with CMU BVH bone names.
    """
    import torch

    from occlu.body.bank import body_from_arrays

    phenotype = dict(phenotype or {})
    unknown = set(phenotype) - set(PHENOTYPES)
    if unknown:
        raise ValueError(f"unknown phenotype sliders {sorted(unknown)}; known: {PHENOTYPES}")
    m = _model(topology)
    kw = {k: torch.tensor([float(phenotype.get(k, 0.5))], dtype=torch.float64) for k in PHENOTYPES}
    with torch.no_grad():
        out = m(phenotype_kwargs=kw)
    rv = out["rest_vertices"][0].numpy()
    shift = float(-rv[:, 2].min())
    lift = np.array([0.0, 0.0, shift])
    frames = out["rest_bone_poses"][0].numpy().copy()
    frames[:, :3, 3] += lift
    names = [{"LeftHandFinger1": "LeftHandIndex1", "RightHandFinger1": "RightHandIndex1"}.get(b, b)
             for b in m.bone_labels]
    shape = {k: float(kw[k][0]) for k in PHENOTYPES}
    shape.update(model="anny", floor_shift=shift, topology=topology)
    return body_from_arrays(name, names, np.asarray(m.bone_parents), frames, rv + lift, m.faces.numpy(),
                            m.vertex_bone_indices.numpy(), m.vertex_bone_weights.numpy(),
                            tails=out["rest_bone_tails"][0].numpy() + lift, shape=shape, source="anny-live")
