"""The data model: a skeleton and a motion on it, array-first.

Conventions (see docs/conventions.md): metres, world Z-up, right-handed, seconds.

* ``Skeleton`` holds joint names, parents (``-1`` for the root, every parent index smaller than its
  child's), rest offsets of each joint in its parent's frame (metres) and rest local rotations
  (identity for BVH/ASF-style skeletons whose rest pose is encoded in the offsets alone).
* ``Motion`` holds per-frame *local* rotations ``(T, J, 3, 3)`` applied after the rest rotation,
  the root translation ``(T, 3)`` in metres (world position of the root joint), the frame rate, and
  optionally per-frame local translations of non-root joints (BVH position channels).

Forward kinematics composes, for every joint ``j`` with parent ``p``::

    G_j = G_p @ [ rest_rotation_j @ R_j(t) | offset_j ]

and for the root ``G_root = [ rest_rotation_root @ R_root(t) | root_translation(t) ]``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numba as nb
import numpy as np


@dataclass
class Skeleton:
    names: list[str]
    parents: np.ndarray  # (J,) int64, -1 for root
    offsets: np.ndarray  # (J, 3) float64, metres, in parent frame
    rest_rotations: np.ndarray | None = None  # (J, 3, 3) local rest rotations; None = identity
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)  # joint index -> (3,) offset of its End Site

    def __post_init__(self) -> None:
        self.names = list(self.names)
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        n = len(self.names)
        if self.parents.shape != (n,) or self.offsets.shape != (n, 3):
            raise ValueError("names, parents and offsets disagree on the joint count")
        if len(set(self.names)) != n:
            raise ValueError("joint names must be unique")
        if n == 0 or self.parents[0] != -1 or np.any(self.parents[1:] < 0):
            raise ValueError("a skeleton has exactly one root, at index 0")
        for j, p in enumerate(self.parents):
            if not (p < j):
                raise ValueError(f"joint {self.names[j]!r}: parent index {p} must be -1 or smaller than {j}")
        if self.rest_rotations is not None:
            self.rest_rotations = np.asarray(self.rest_rotations, dtype=np.float64).reshape(n, 3, 3)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(name) from None

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.nonzero(self.parents == j)[0]]

    def rest_rotations_or_identity(self) -> np.ndarray:
        if self.rest_rotations is None:
            return np.broadcast_to(np.eye(3), (self.num_joints, 3, 3)).copy()
        return self.rest_rotations

    def rest_global(self) -> np.ndarray:
        """Global rest transforms (J, 4, 4) with the root at ``offsets[root]``."""
        n = self.num_joints
        rot = self.rest_rotations_or_identity()[None]
        trans = self.offsets[None].copy()
        g = forward_kinematics(self.parents, self.offsets, rot, np.eye(3)[None, None].repeat(n, 1), trans[:, 0])
        return g[0]

    def subset(self, keep: list[int]) -> "Skeleton":
        """A skeleton of the joints ``keep`` (must be closed under parent, in order)."""
        remap = {old: new for new, old in enumerate(keep)}
        parents = [remap[int(self.parents[j])] if self.parents[j] >= 0 else -1 for j in keep]
        rr = None if self.rest_rotations is None else self.rest_rotations[keep]
        ends = {remap[j]: v for j, v in self.end_sites.items() if j in remap}
        return Skeleton([self.names[j] for j in keep], np.array(parents), self.offsets[keep], rr, ends)


@dataclass
class Motion:
    skeleton: Skeleton
    rotations: np.ndarray  # (T, J, 3, 3) local rotations (after rest rotation)
    root_translation: np.ndarray  # (T, 3) metres, world position of the root joint
    fps: float
    local_translations: np.ndarray | None = None  # (T, J, 3) per-frame offsets for joints with position channels
    name: str = ""
    source: str = ""
    meta: dict = field(default_factory=dict)  # reader facts, e.g. {"scale": 0.0564, "bvh_channels": {...}}

    def __post_init__(self) -> None:
        self.rotations = np.asarray(self.rotations, dtype=np.float64)
        self.root_translation = np.asarray(self.root_translation, dtype=np.float64)
        t, j = self.rotations.shape[:2]
        if self.rotations.shape != (t, j, 3, 3) or j != self.skeleton.num_joints:
            raise ValueError(f"rotations must be (T, {self.skeleton.num_joints}, 3, 3), got {self.rotations.shape}")
        if self.root_translation.shape != (t, 3):
            raise ValueError(f"root_translation must be ({t}, 3), got {self.root_translation.shape}")
        if not self.fps > 0:
            raise ValueError("fps must be positive")
        if self.local_translations is not None:
            self.local_translations = np.asarray(self.local_translations, dtype=np.float64).reshape(t, j, 3)

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]

    def global_transforms(self) -> np.ndarray:
        """(T, J, 4, 4) world transforms of every joint."""
        sk = self.skeleton
        return forward_kinematics(sk.parents, sk.offsets, self.rotations, sk.rest_rotations_or_identity(),
                                  self.root_translation, self.local_translations)

    def joint_positions(self) -> np.ndarray:
        return self.global_transforms()[..., :3, 3]

    def slice(self, start: int, stop: int, step: int = 1) -> "Motion":
        lt = None if self.local_translations is None else self.local_translations[start:stop:step]
        return replace(self, rotations=self.rotations[start:stop:step],
                       root_translation=self.root_translation[start:stop:step],
                       fps=self.fps / step, local_translations=lt)


def forward_kinematics(parents: np.ndarray, offsets: np.ndarray, rotations: np.ndarray,
                       rest_rotations: np.ndarray, root_translation: np.ndarray,
                       local_translations: np.ndarray | None = None) -> np.ndarray:
    """Vectorised over frames: returns (T, J, 4, 4) global transforms.

    ``rotations`` (T,J,3,3) local, ``rest_rotations`` (J,3,3) or (1|T,J,3,3), ``offsets`` (J,3),
    ``root_translation`` (T,3), ``local_translations`` optional (T,J,3) overriding offsets.
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    t, j = rotations.shape[:2]
    local_r = np.matmul(rest_rotations, rotations) if rest_rotations is not None else rotations
    local_r = np.ascontiguousarray(np.broadcast_to(local_r, (t, j, 3, 3)), dtype=np.float64)
    if local_translations is not None:
        offs = np.ascontiguousarray(local_translations, dtype=np.float64).reshape(t, j, 3)
    else:
        offs = np.ascontiguousarray(np.broadcast_to(np.asarray(offsets, np.float64), (t, j, 3)))
    out = np.zeros((t, j, 4, 4))
    _fk(np.ascontiguousarray(parents, dtype=np.int64), local_r, offs,
        np.ascontiguousarray(np.broadcast_to(np.asarray(root_translation, np.float64), (t, 3))), out)
    return out


@nb.njit(cache=True, nogil=True)
def _fk(parents, local_r, offs, root, out):
    """:func:`forward_kinematics` per frame and joint (parents before children; the root's position is ``root``)."""
    t_len, j = local_r.shape[0], local_r.shape[1]
    for t in range(t_len):
        for k in range(j):
            p = parents[k]
            o = out[t, k]
            o[3, 3] = 1.0
            if p < 0:  # the single root (index 0): its world position is the root translation
                for a in range(3):
                    for b in range(3):
                        o[a, b] = local_r[t, k, a, b]
                    o[a, 3] = root[t, a]
            else:
                g = out[t, p]
                for a in range(3):
                    for b in range(3):
                        o[a, b] = g[a, 0] * local_r[t, k, 0, b] + g[a, 1] * local_r[t, k, 1, b] \
                            + g[a, 2] * local_r[t, k, 2, b]
                    o[a, 3] = g[a, 0] * offs[t, k, 0] + g[a, 1] * offs[t, k, 1] + g[a, 2] * offs[t, k, 2] + g[a, 3]
