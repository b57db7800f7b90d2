"""SMPL / SMPL-H / SMPL-X body from a model file the user supplies (no SMPL file ships with this package).

Supported files
---------------
* ``.npz`` (the AMASS / ``smplx`` model format): ``v_template (V,3)``, ``shapedirs (V,3,B)``, ``posedirs (V,3,P)``,
  ``J_regressor (J,V)``, ``weights (V,J)``, ``kintree_table (2,J)``, ``f (F,3)``.
* ``.pkl`` (the original SMPL release, a Python 2 pickle), read **without chumpy**: a restricted unpickler maps every
  ``chumpy`` class to a stub whose pickled state holds the underlying array (``x``), and every ``scipy.sparse``
  matrix (``J_regressor``) to a stub that is densified from its ``data/indices/indptr`` arrays.
* A folder: the file for ``gender`` is looked up as ``<dir>/<gender>/model.npz|.pkl`` (AMASS layout) or a file in
  ``<dir>`` whose name carries the gender (``SMPL_NEUTRAL.pkl``, ``SMPLH_male.npz``, ``basicmodel_f_lbs_...pkl``).

Frame conversion (exactly what is done)
---------------------------------------
SMPL model space is Y-up, the subject faces +Z, the subject's left is +X. Our bodies are Z-up, facing -Y, left at +X
(see :mod:`occlu.body.model`). Every model-space point ``p`` becomes ``C @ p + lift`` with

    C = Rx(+90 deg) = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]      (y -> z, z -> -y)
    lift = (0, 0, -min_z)                                     (lowest rest vertex, after betas, on z = 0)

Directions (shape/pose blend-shape offsets, bone offsets) get ``C`` only. The pose blend shapes are re-expressed for
local rotations in our frame: a SMPL-frame local rotation ``R`` is ``C R C^T`` in ours, so
``R - I = C^T (L - I) C`` and ``Body.posedirs`` is the SMPL matrix with ``C`` applied on the vertex axis and the
per-joint 9x9 map ``vec(X) -> vec(C^T X C)`` on the feature axis. Thus, for a Motion on ``Body.skeleton`` with local
rotations ``L (J,3,3)``::

    feature = (L[1:] - I).reshape(-1)                   # row-major, joints 1..J-1, length 9 (J-1)
    rest_posed = rest_vertices + (posedirs @ feature).reshape(V, 3)

before linear blend skinning with ``G_j(t) @ inv(G_j(rest))`` (see :func:`pose_offsets`). The posed world vertices
then equal the textbook SMPL formula evaluated in SMPL's own frame (AMASS's root orientation already maps SMPL's Y-up
model space into AMASS's Z-up world; :mod:`occlu.formats.amass` composes that with ``C^T``).
"""
from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import numpy as np

from occlu.body.model import Body
from occlu.core.errors import InputError
from occlu.core.skeleton import Skeleton

__all__ = ["load_smpl_body", "load_smpl_model", "pose_offsets", "skin_with_pose_blend_shapes", "pose_feature",
           "joint_names_for", "SMPL_JOINT_NAMES", "SMPLH_JOINT_NAMES", "SMPLX_JOINT_NAMES", "Y_UP_TO_Z_UP", "MAX_INFLUENCES"]

#: SMPL model space (Y-up, facing +Z) -> ours (Z-up, facing -Y): +90 degrees about X.
from occlu.core.units import Y_UP_TO_Z_UP  # noqa: E402  (re-exported for the AMASS reader)

#: most bones kept per vertex (the strongest ones, renormalised)
MAX_INFLUENCES = 8

SMPL_BODY_22 = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle", "right_ankle",
    "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
]
SMPL_JOINT_NAMES = SMPL_BODY_22 + ["left_hand", "right_hand"]
_FINGERS = [f"{finger}{k}" for finger in ("index", "middle", "pinky", "ring", "thumb") for k in (1, 2, 3)]
HAND_JOINT_NAMES = [f"left_{n}" for n in _FINGERS] + [f"right_{n}" for n in _FINGERS]
SMPLH_JOINT_NAMES = SMPL_BODY_22 + HAND_JOINT_NAMES
SMPLX_JOINT_NAMES = SMPL_BODY_22 + ["jaw", "left_eye_smplhf", "right_eye_smplhf"] + HAND_JOINT_NAMES

_REQUIRED = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")


def joint_names_for(num_joints: int) -> list[str]:
    """SMPL (24), SMPL-H (52) or SMPL-X (55) joint names; ``joint_<k>`` for any other count."""
    for names in (SMPL_JOINT_NAMES, SMPLH_JOINT_NAMES, SMPLX_JOINT_NAMES):
        if len(names) == num_joints:
            return list(names)
    return [f"joint_{k}" for k in range(num_joints)]


# ----------------------------------------------------------------------------------------------- reading model files
class _ChumpyStub:
    """Stands in for any pickled chumpy object; keeps the pickled state, yields the array it wraps."""

    _state: dict = {}

    def __init__(self, *args, **kwargs):
        self._state = {}

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slots) form
            state = {**(state[0] or {}), **(state[1] or {})}
        self._state = state if isinstance(state, dict) else {"x": state}

    def array(self) -> np.ndarray:
        x = self._state.get("x")
        if isinstance(x, _ChumpyStub):
            return x.array()
        if isinstance(x, np.ndarray) or np.isscalar(x):
            return np.asarray(x)
        raise ValueError("chumpy expression without a plain array ('x') cannot be read without chumpy")


class _SparseStub:
    """Stands in for a pickled scipy.sparse matrix (any scipy version); densified on demand."""

    _state: dict = {}
    _kind = "csc"

    def __init__(self, *args, **kwargs):
        self._state = {}

    def __setstate__(self, state):
        self._state = state if isinstance(state, dict) else {}

    def array(self) -> np.ndarray:
        import scipy.sparse as sp

        s = self._state
        shape = tuple(s.get("_shape") or s.get("shape"))
        if "indptr" in s:
            cls = sp.csr_matrix if self._kind == "csr" else sp.csc_matrix
            m = cls((np.asarray(s["data"]), np.asarray(s["indices"]), np.asarray(s["indptr"])), shape=shape)
        elif "row" in s or "coords" in s:
            row, col = (s["row"], s["col"]) if "row" in s else s["coords"]
            m = sp.coo_matrix((np.asarray(s["data"]), (np.asarray(row), np.asarray(col))), shape=shape)
        else:
            raise ValueError("unsupported sparse matrix layout in pickle")
        return np.asarray(m.toarray())


#: the only names a model pickle may reference besides the chumpy / scipy.sparse stubs: numpy's array and scalar
#: reconstruction, dtypes, and plain containers. Anything else (``os.system``, ``builtins.eval``, any callable) is
#: refused before it is looked up, so loading a model file never runs code from it.
PICKLE_ALLOWED = frozenset({
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
    ("builtins", "dict"), ("builtins", "list"), ("builtins", "tuple"), ("builtins", "set"),
    ("builtins", "frozenset"), ("builtins", "object"), ("copyreg", "_reconstructor"),
    ("_codecs", "encode"),  # how protocol-2 pickles carry bytes: encode(text, "latin1")
})


#: Python 2 module names in the original SMPL pickles (the unpickler maps them to these)
_PY2_MODULES = {"__builtin__": "builtins", "copy_reg": "copyreg"}


class RefusedPickle(pickle.UnpicklingError):
    """A model pickle names a class or function outside :data:`PICKLE_ALLOWED`."""


class _ModelUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyStub
        if module.startswith("scipy.sparse"):
            kind = "csr" if name.startswith("csr") else "csc"
            return type(f"_Sparse_{name}", (_SparseStub,), {"_kind": kind})
        if (_PY2_MODULES.get(module, module), name) not in PICKLE_ALLOWED:
            raise RefusedPickle(f"refuses to load {module}.{name} (a model file holds arrays only; convert it to "
                                ".npz with `cmu-occlu convert-smpl`)")
        if module.startswith("numpy.core") and not hasattr(np, "core"):  # pragma: no cover - numpy 1 vs 2 layout
            module = "numpy._core" + module[len("numpy.core"):]
        return super().find_class(module, name)


def _as_array(value) -> np.ndarray:
    if isinstance(value, (_ChumpyStub, _SparseStub)):
        return value.array()
    if hasattr(value, "toarray"):  # a real scipy sparse matrix
        return np.asarray(value.toarray())
    return np.asarray(value)


def _resolve_model_path(model_path: str | os.PathLike, gender: str) -> Path:
    p = Path(model_path)
    if p.is_file():
        return p
    if not p.is_dir():
        raise InputError(p, None, "SMPL model file not found")
    g = gender.lower()
    for ext in (".npz", ".pkl"):
        cand = p / g / f"model{ext}"
        if cand.is_file():
            return cand
    short = {"male": "m", "female": "f", "neutral": "neutral"}.get(g, g)
    hits = []
    for f in sorted(p.iterdir()):
        if f.suffix.lower() not in (".npz", ".pkl") or not f.is_file():
            continue
        tokens = re.split(r"[^a-z0-9]+", f.stem.lower())
        if g in tokens or short in tokens:
            hits.append(f)
    if len(hits) == 1:
        return hits[0]
    if not hits:
        raise InputError(p, "gender", f"no {gender!r} SMPL model file in this folder")
    raise InputError(p, "gender", f"several {gender!r} model files: {', '.join(h.name for h in hits)}")


def load_smpl_model(model_path: str | os.PathLike, gender: str = "neutral") -> dict:
    """The raw model arrays (SMPL frame, as in the file, all dense float64 / int64) plus ``path``.

    Keys: ``v_template (V,3)``, ``shapedirs (V,3,B)``, ``posedirs (V,3,P)``, ``J_regressor (J,V)``,
    ``weights (V,J)``, ``parents (J,)`` (from ``kintree_table``; root -1), ``f (F,3)``.
    """
    path = _resolve_model_path(model_path, gender)
    raw: dict
    try:
        if path.suffix.lower() == ".pkl":
            with open(path, "rb") as fh:
                raw = _ModelUnpickler(fh, encoding="latin1").load()
            if not isinstance(raw, dict):
                raise InputError(path, None, "pickle does not hold a dict of model arrays")
        else:
            with np.load(path, allow_pickle=False) as z:
                raw = {k: z[k] for k in z.files if k in _REQUIRED}
    except InputError:
        raise
    except RefusedPickle as exc:
        raise InputError(path, "pickle", str(exc)) from None
    except (OSError, ValueError, EOFError, pickle.UnpicklingError, AttributeError, ImportError, TypeError,
            KeyError, IndexError, MemoryError) as exc:
        raise InputError(path, None, f"cannot read SMPL model file ({exc.__class__.__name__}: {exc})") from None
    for key in _REQUIRED:
        if key not in raw:
            raise InputError(path, key, "missing from SMPL model file")
    out = {}
    for key in _REQUIRED:
        try:
            out[key] = _as_array(raw[key])
        except ValueError as exc:
            raise InputError(path, key, str(exc)) from None

    v = out["v_template"].astype(np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(path, "v_template", f"expected (V, 3), got {v.shape}")
    n_v = v.shape[0]
    kt = out["kintree_table"]
    if kt.ndim != 2 or kt.shape[0] != 2:
        raise InputError(path, "kintree_table", f"expected (2, J), got {kt.shape}")
    n_j = kt.shape[1]
    ids = kt[1].astype(np.int64)
    if not np.array_equal(ids, np.arange(n_j)):
        raise InputError(path, "kintree_table", "joint ids (second row) must be 0..J-1 in order")
    par = kt[0].astype(np.int64)
    parents = np.where((par < 0) | (par >= n_j), -1, par)
    if parents[0] != -1 or np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, n_j)):
        raise InputError(path, "kintree_table", "joint 0 must be the root and every parent precede its child")

    shapedirs = out["shapedirs"].astype(np.float64)
    if shapedirs.ndim != 3 or shapedirs.shape[:2] != (n_v, 3):
        raise InputError(path, "shapedirs", f"expected ({n_v}, 3, B), got {shapedirs.shape}")
    posedirs = out["posedirs"].astype(np.float64)
    if posedirs.shape != (n_v, 3, 9 * (n_j - 1)):
        raise InputError(path, "posedirs", f"expected ({n_v}, 3, {9 * (n_j - 1)}), got {posedirs.shape}")
    jreg = out["J_regressor"].astype(np.float64)
    if jreg.shape != (n_j, n_v):
        raise InputError(path, "J_regressor", f"expected ({n_j}, {n_v}), got {jreg.shape}")
    weights = out["weights"].astype(np.float64)
    if weights.shape != (n_v, n_j):
        raise InputError(path, "weights", f"expected ({n_v}, {n_j}), got {weights.shape}")
    faces = out["f"].astype(np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.size and (faces.min() < 0 or faces.max() >= n_v):
        raise InputError(path, "f", f"expected (F, 3) vertex indices below {n_v}")
    return dict(v_template=v, shapedirs=shapedirs, posedirs=posedirs, J_regressor=jreg, weights=weights,
                parents=parents, f=faces, path=path)


# ------------------------------------------------------------------------------------------------------ the body
def _betas_vector(betas, num_betas: int, path) -> np.ndarray:
    b = np.zeros(num_betas)
    if betas is None:
        return b
    betas = np.asarray(betas, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(betas)):
        raise InputError(path, "betas", "must be finite numbers")
    n = min(num_betas, betas.size)  # extra betas beyond the model's basis are ignored
    b[:n] = betas[:n]
    return b


def shaped_model(model: dict, betas=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SMPL-frame ``(v_shaped (V,3), joints (J,3), betas used)`` for ``betas``."""
    b = _betas_vector(betas, model["shapedirs"].shape[2], model["path"])
    v_shaped = model["v_template"] + model["shapedirs"] @ b
    return v_shaped, model["J_regressor"] @ v_shaped, b


def _feature_map() -> np.ndarray:
    """9x9 K with vec(C^T X C) = K vec(X) (row-major vec)."""
    c = Y_UP_TO_Z_UP
    return np.kron(c.T, c.T)


def _top_k_weights(weights: np.ndarray, max_k: int) -> tuple[np.ndarray, np.ndarray]:
    nnz = int((weights > 0).sum(axis=1).max()) if weights.size else 1
    k = max(1, min(max_k, nnz))
    order = np.argsort(-weights, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(weights, order, axis=1)
    w = np.where(w > 0, w, 0.0)
    s = w.sum(axis=1, keepdims=True)
    w = np.where(s > 0, w / np.where(s > 0, s, 1.0), 0.0)
    w[s[:, 0] <= 0, 0] = 1.0  # a vertex with no weight follows the first-listed (root) bone
    return order.astype(np.int32), w.astype(np.float32)


def load_smpl_body(model_path: str | os.PathLike, betas=None, gender: str = "neutral",
                   max_influences: int = MAX_INFLUENCES) -> Body:
    """Build a :class:`~occlu.body.model.Body` from a user's SMPL/SMPL-H/SMPL-X model file (or folder, see module doc).

    ``betas``: shape coefficients (any length; missing ones are 0, extra ones ignored). ``gender`` selects the file
    inside a folder and is recorded on the body. The result is in our frame (Z-up, facing -Y, feet on z = 0), with SMPL
    joint names, identity rest rotations, bone offsets from the joints regressed for these betas, the strongest
    ``K <= max_influences`` skin weights per vertex (K = the most non-zero weights any vertex has) and pose blend shapes
    on ``Body.posedirs`` (see module doc for their exact use).
    """
    model = load_smpl_model(model_path, gender)
    path = model["path"]
    v_shaped, joints, b = shaped_model(model, betas)
    c = Y_UP_TO_Z_UP
    v = v_shaped @ c.T
    lift = np.array([0.0, 0.0, -v[:, 2].min()])
    v = v + lift
    j_world = joints @ c.T + lift
    parents = model["parents"]
    offsets = j_world.copy()
    offsets[1:] = j_world[1:] - j_world[parents[1:]]
    n_j = parents.size
    skeleton = Skeleton(joint_names_for(n_j), parents, offsets)

    n_v = v.shape[0]
    pd = model["posedirs"].reshape(n_v, 3, n_j - 1, 9)
    pd = np.einsum("ac,vcjk,kl->vajl", c, pd, _feature_map())  # vertex axis by C, feature axis by K
    posedirs = pd.reshape(n_v * 3, 9 * (n_j - 1)).astype(np.float32)

    idx, w = _top_k_weights(model["weights"], max_influences)
    kind = {24: "smpl", 52: "smplh", 55: "smplx"}.get(n_j, "smpl-like")
    return Body(name=f"{kind}-{gender}", skeleton=skeleton, rest_vertices=v.astype(np.float32),
                faces=model["f"].astype(np.int32), skin_indices=idx, skin_weights=w,
                shape={"betas": b.tolist(), "gender": gender, "model": kind, "lift_z": float(lift[2])},
                source=f"smpl:{path}", posedirs=posedirs)


# -------------------------------------------------------------------------------------------- pose blend shapes
def pose_feature(local_rotations: np.ndarray) -> np.ndarray:
    """``(..., J, 3, 3)`` local rotations -> ``(..., 9 (J-1))`` SMPL pose feature ``(R_j - I)`` for j >= 1."""
    r = np.asarray(local_rotations)
    f = r[..., 1:, :, :] - np.eye(3, dtype=r.dtype)
    return f.reshape(*r.shape[:-3], -1)


def pose_offsets(body: Body, local_rotations: np.ndarray) -> np.ndarray | None:
    """Per-frame pose-corrective vertex offsets ``(T, V, 3)`` float32 for local rotations ``(T, J, 3, 3)`` on
    ``body.skeleton`` (rest rotations identity), or ``None`` when the body has no ``posedirs``. Add them to
    ``body.rest_vertices`` before linear blend skinning."""
    if body.posedirs is None:
        return None
    feat = pose_feature(np.asarray(local_rotations, dtype=np.float32))
    off = feat @ body.posedirs.T
    return off.reshape(feat.shape[0], body.num_vertices, 3).astype(np.float32)


def skin_with_pose_blend_shapes(body: Body, global_transforms: np.ndarray, local_rotations: np.ndarray,
                                out: np.ndarray | None = None) -> np.ndarray:
    """Vertices (T, V, 3) float32 of a body *with* pose blend shapes, for world bone transforms (T, J, 4, 4) and the
    local rotations (T, J, 3, 3) they came from (a Motion's ``global_transforms()`` and ``rotations``).

    Adds :func:`pose_offsets` to the rest vertices frame by frame, then runs the package's numba linear blend
    skinning (:mod:`occlu.body.skinning`). :func:`occlu.body.posing.pose_body` chooses between this and plain
    skinning; here ``body.posedirs`` must be set. ``out``: a C-contiguous float32 (T, V, 3) array to write into.
    """
    from occlu.body.skinning import lbs, skinning_matrices  # lazy: numba only when posing

    if body.posedirs is None:
        raise ValueError(f"body {body.name!r} has no pose blend shapes (posedirs)")
    g = np.asarray(global_transforms, dtype=np.float64)
    if g.ndim == 3:
        g = g[None]
    mats = skinning_matrices(g, body.skeleton.rest_global())
    offsets = pose_offsets(body, local_rotations)
    t_count = g.shape[0]
    if offsets.shape[0] != t_count:
        raise ValueError(f"{offsets.shape[0]} frames of local rotations for {t_count} frames of transforms")
    if out is None:
        out = np.empty((t_count, body.num_vertices, 3), dtype=np.float32)
    for t in range(t_count):
        lbs(body.rest_vertices + offsets[t], body.skin_indices, body.skin_weights, mats[t:t + 1], out=out[t:t + 1])
    return out


def convert_smpl(src: str | os.PathLike, dst: str | os.PathLike, gender: str = "neutral") -> Path:
    """Convert a model file (a ``.pkl`` from the SMPL release, read by the restricted unpickler, or an ``.npz``) to
    a plain ``.npz`` (no pickles: ``np.load(allow_pickle=False)`` reads it) with the arrays this package uses:
    ``v_template, shapedirs, posedirs, J_regressor, weights, kintree_table, f``. Written atomically."""
    from occlu.core.atomic import atomic_path

    m = load_smpl_model(src, gender)
    parents = np.asarray(m["parents"], dtype=np.int64)
    kintree = np.stack([np.where(parents < 0, -1, parents), np.arange(len(parents))]).astype(np.int64)
    arrays = {"v_template": m["v_template"], "shapedirs": m["shapedirs"], "posedirs": m["posedirs"],
              "J_regressor": m["J_regressor"], "weights": m["weights"], "kintree_table": kintree, "f": m["f"]}
    dst = Path(dst)
    with atomic_path(dst, ".tmp.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return dst
