"""A skinned human body: rest mesh, skin weights and the skeleton that drives it.

Every body source (the embedded anny bank, a user's SMPL/SMPL-H model file, a live anny model) produces this
one type. Units metres, Z-up, feet on the floor (z = 0) in the rest pose, facing -Y, subject's left at +X.

The skeleton's rest transforms (``skeleton.rest_global()``) are the bones' rest frames; a Motion on this
skeleton with identity local rotations reproduces ``rest_vertices`` exactly. Skinning (linear blend) uses
``G_j(t) @ inv(G_j(rest))`` per bone.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from occlu.core.skeleton import Skeleton


@dataclass
class Body:
    name: str
    skeleton: Skeleton
    rest_vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int32
    skin_indices: np.ndarray  # (V, K) int32 bone indices into skeleton
    skin_weights: np.ndarray  # (V, K) float32, rows sum to 1
    shape: dict = field(default_factory=dict)  # phenotype / betas, for the record (HDF5 `body` field)
    source: str = ""  # "anny-bank", "smpl:<file>", ...
    # optional SMPL-style pose corrective blend shapes: (V*3, P) applied to rest verts from pose features
    posedirs: np.ndarray | None = None

    @property
    def num_vertices(self) -> int:
        return self.rest_vertices.shape[0]

    @property
    def num_faces(self) -> int:
        return self.faces.shape[0]
