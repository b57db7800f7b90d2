"""The embedded body bank: anny bodies exported once by ``scripts/export_body.py`` (see occlu/assets/NOTICE).

Every body shares one mesh topology (anny ``anny-noeyes-notongue``: 13,348 vertices, 26,692 triangles), one set
of skin weights (anny's weights do not depend on the shape) and the CMU ``cmu_mb`` rig (31 bones, CMU BVH names).
Per body the bank holds its rest vertices, rest bone frames (world transforms of the bones in the rest pose: the
MakeHuman A-pose), phenotype sliders, height and mass. Units metres, Z-up, facing -Y, the subject's left at +X,
soles on the floor (the lowest rest vertex at z = 0; anny's own frame has them at z ≈ -0.82, the shift is kept in
``body.shape["floor_shift"]``).

The body's skeleton is built so that ``skeleton.rest_global()`` equals the exported rest bone frames: for bone ``c``
with parent ``p`` and rest frames ``[R_c | h_c]``, ``offsets[c] = R_p^T (h_c - h_p)`` and
``rest_rotations[c] = R_p^T R_c``; the root's offset is its head and its rest rotation its frame (identity in anny).
Leaf bones get an End Site at their tail.

An optional low-resolution occluder mesh (anny ``notoes_collapse10pc``: 1,229 vertices) of the same bodies, on the
same skeleton, is loaded with ``lowres=True``.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from occlu.body.model import Body
from occlu.core.errors import InputError
from occlu.core.skeleton import Skeleton

ASSETS = Path(__file__).resolve().parents[1] / "assets"
BANK_FILE = ASSETS / "anny_bank.npz"
LOWRES_FILE = ASSETS / "anny_bank_lowres.npz"


@lru_cache(maxsize=4)
def _load(path: str) -> dict[str, np.ndarray]:
    p = Path(path)
    if not p.is_file():
        raise InputError(p, None, "body bank file missing (re-run scripts/export_body.py or reinstall the package)")
    with np.load(p, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    for v in data.values():
        v.flags.writeable = False
    return data


def _bank(lowres: bool = False) -> dict[str, np.ndarray]:
    return _load(str(LOWRES_FILE if lowres else BANK_FILE))


def list_bodies() -> list[str]:
    """Names of the bank's bodies, in bank order (index 0, ``neutral_m``, is the default)."""
    return [str(n) for n in _bank()["body_names"]]


def body_info() -> list[dict]:
    """One record per bank body: name, category, phenotype sliders, height (m), mass (kg)."""
    b = _bank()
    labels = [str(x) for x in b["phenotype_labels"]]
    return [dict(name=str(b["body_names"][i]), category=str(b["categories"][i]),
                 phenotype={k: float(b["phenotypes"][i, j]) for j, k in enumerate(labels)},
                 height_m=float(b["height_m"][i]), mass_kg=float(b["mass_kg"][i]))
            for i in range(len(b["body_names"]))]


def skeleton_from_frames(names: list[str], parents: np.ndarray, frames: np.ndarray,
                         tails: np.ndarray | None = None) -> Skeleton:
    """A Skeleton whose ``rest_global()`` is ``frames`` (J,4,4 rigid world transforms of the rest pose)."""
    parents = np.asarray(parents, dtype=np.int64)
    f = np.asarray(frames, dtype=np.float64)
    rot, head = f[:, :3, :3], f[:, :3, 3]
    n = len(names)
    offsets = np.empty((n, 3))
    rest_rot = np.empty((n, 3, 3))
    for c in range(n):
        p = parents[c]
        if p < 0:
            offsets[c], rest_rot[c] = head[c], rot[c]
        else:
            offsets[c] = rot[p].T @ (head[c] - head[p])
            rest_rot[c] = rot[p].T @ rot[c]
    ends = {}
    if tails is not None:
        tails = np.asarray(tails, dtype=np.float64)
        for c in range(n):
            if not np.any(parents == c):
                ends[c] = rot[c].T @ (tails[c] - head[c])
    return Skeleton(list(names), parents, offsets, rest_rot, ends)


def body_from_arrays(name: str, bone_names, parents, frames, rest_vertices, faces, skin_indices, skin_weights,
                     tails=None, shape: dict | None = None, source: str = "anny-bank") -> Body:
    """Assemble a Body from exported (or live anny) arrays, already lifted to the floor."""
    return Body(name=name, skeleton=skeleton_from_frames([str(b) for b in bone_names], parents, frames, tails),
                rest_vertices=np.asarray(rest_vertices, dtype=np.float32),
                faces=np.asarray(faces, dtype=np.int32),
                skin_indices=np.asarray(skin_indices, dtype=np.int32),
                skin_weights=np.asarray(skin_weights, dtype=np.float32),
                shape=dict(shape or {}), source=source)


def _index(name_or_index: str | int) -> int:
    names = list_bodies()
    if isinstance(name_or_index, (int, np.integer)):
        i = int(name_or_index)
        if not -len(names) <= i < len(names):
            raise InputError(None, "body", f"body index {i} out of range (the bank has {len(names)} bodies)")
        return i % len(names)
    if name_or_index in names:
        return names.index(name_or_index)
    raise InputError(None, "body", f"unknown body {name_or_index!r}; choose one of {', '.join(names)}")


@lru_cache(maxsize=128)
def _cached_body(i: int, lowres: bool) -> Body:
    b = _bank()
    mesh = _bank(lowres=True) if lowres else b
    labels = [str(x) for x in b["phenotype_labels"]]
    shape = {k: float(b["phenotypes"][i, j]) for j, k in enumerate(labels)}
    shape.update(model="anny", bank_name=str(b["body_names"][i]), category=str(b["categories"][i]),
                 height_m=float(b["height_m"][i]), mass_kg=float(b["mass_kg"][i]),
                 floor_shift=float(b["floor_shift"][i]))
    body = body_from_arrays(str(b["body_names"][i]), b["bone_names"], b["parents"], b["rest_bone_frames"][i],
                            mesh["rest_vertices"][i], mesh["faces"], mesh["skin_indices"], mesh["skin_weights"],
                            tails=b["rest_bone_tails"][i], shape=shape,
                            source="anny-bank-lowres" if lowres else "anny-bank")
    for arr in (body.rest_vertices, body.faces, body.skin_indices, body.skin_weights,
                body.skeleton.offsets, body.skeleton.rest_rotations, body.skeleton.parents):
        arr.flags.writeable = False  # shared between callers: never modify in place
    return body


def load_body(name_or_index: str | int = 0, lowres: bool = False) -> Body:
    """A bank body by name or index (cached; its arrays are read-only, copy before modifying)."""
    return _cached_body(_index(name_or_index), bool(lowres))


def sample_body(rng: np.random.Generator, categories: list[str] | None = None, lowres: bool = False) -> Body:
    """A bank body drawn uniformly with ``rng`` (optionally only from ``categories``: adult, child, elderly,
    heavy, athletic)."""
    cats = [str(c) for c in _bank()["categories"]]
    pool = [i for i, c in enumerate(cats) if categories is None or c in categories]
    if not pool:
        raise InputError(None, "body categories", f"no bank body in {categories}; known: {sorted(set(cats))}")
    return load_body(pool[int(rng.integers(len(pool)))], lowres=lowres)
