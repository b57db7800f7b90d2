"""Marker layouts on the body surface: landmark rules, binding to a body, per-subject jitter, posing.

A layout (``MarkerLayout``) is a list of named markers, each given by a landmark RULE that works on any body whose
skeleton maps onto the canonical CMU joint names (the anny bank, SMPL/SMPL-H bodies, ...):

* a point on a bone: ``bone`` (canonical name) and ``t``, the fraction of the way from the bone's joint to its chain
  child (``occlu.motion.retarget_maps.CHAIN_CHILD``; the hand's is its knuckles, ``LeftHandIndex1``; a bone without
  one – Head, toes, fingers – ends at its End Site or at the farthest rest vertex it drives), optionally ``shift``-ed by a vector in the bone frame (units: bone lengths);
* a direction ``dir = [along, front, out]`` in the bone's rest frame:

  - ``along``: the bone axis, joint → chain child;
  - ``front``: for the root bone of every chain (Hips, spine, neck, head, clavicles, thighs) the body's facing
    direction (−Y at rest) orthogonalised to the axis; every other limb bone carries its parent's frame over the
    joint by the smallest rotation taking the parent's axis onto its own (parallel transport), so a bent elbow or a
    foot pointing forward keeps the anatomical meaning of "front" of a straight limb and nothing depends on whether
    the rest pose is an A-pose or a T-pose;
  - ``out``: for a left or right bone, away from the body's midline in the straight limb (lateral); for a midline
    bone, toward the subject's left (+X).

A ray is cast from the point along the direction; its first crossing with the skin is the marker's base (when it
misses, e.g. on a non-watertight mesh, the surface point closest to the ray is used). The base is stored per body
as triangle index + barycentric coordinates (:class:`PlacedMarkers`), so the marker follows the skinned mesh, and the
marker centre sits ``offset`` (default 9.5 mm: marker radius + base) off the skin along the interpolated normal.

Rules for left markers (``L*``) are written once; ``mirror`` makes the right one (bone ``Left*`` → ``Right*``, the
same numbers since ``out`` is lateral on both sides). Built-in landmarks live in
``occlu/assets/marker_layouts/landmarks.yaml``; presets (``production56``, ``production53``, ``plugin-gait39``,
``cmu41``) and custom YAML layouts list markers by landmark name or with their own rule. See docs/markers.md.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial import cKDTree

from occlu.body.model import Body
from occlu.core.errors import InputError
from occlu.motion.retarget_maps import CANONICAL, CHAIN_CHILD, resolve_map

__all__ = ["MarkerRule", "MarkerLayout", "PlacedMarkers", "load_layout", "list_marker_layouts", "landmark_rules",
           "bind_layout", "rule_rays", "jitter_layout", "mirror_name", "place_markers", "bone_frames", "Surface",
           "DEFAULT_OFFSET", "DEFAULT_SIGMA", "MARKER_LAYOUT_DIR", "landmark_bones", "RestLandmarks", "rest_landmarks",
           "canonical_indices"]

MARKER_LAYOUT_DIR = Path(__file__).resolve().parents[1] / "assets" / "marker_layouts"
DEFAULT_OFFSET = 0.0095  # m, marker centre above the skin (marker radius 7 mm + base 2.5 mm)
DEFAULT_SIGMA = 0.01  # m, per-subject placement jitter (tangential, per axis)
FACING = np.array([0.0, -1.0, 0.0])  # bodies face -Y at rest (occlu.body.model)
_ALIASES = {"plug-in-gait39": "plugin-gait39", "pig39": "plugin-gait39", "production": "production56"}
# bones whose frame starts a chain (front = facing orthogonalised); every other bone is transported from its parent
_CHAIN_ROOTS = {"Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LHipJoint", "RHipJoint",
                "LeftShoulder", "RightShoulder", "LeftUpLeg", "RightUpLeg"}
_CHAIN = dict(CHAIN_CHILD, Hips="LowerBack")
#: the hand spans wrist -> knuckles (LeftHandIndex1) for placing markers, past a finger-base joint where the body has
#: one: anny's LeftHand -> LeftFingerBase is a 3.5 cm carpal bone, a CMU skeleton's has length 0 and SMPL has none,
#: so "t along the hand" means the same on every body
_PLACE_CHILD = {"LeftHand": "LeftHandIndex1", "RightHand": "RightHandIndex1"}
_PARENT = {}
for _p, _c in _CHAIN.items():
    _PARENT.setdefault(_c, _p)
_PARENT.update({"LeftUpLeg": "LHipJoint", "RightUpLeg": "RHipJoint", "LeftArm": "LeftShoulder",
                "RightArm": "RightShoulder", "LeftFingerBase": "LeftHand", "RightFingerBase": "RightHand",
                "LThumb": "LeftHand", "RThumb": "RightHand", "LeftHandIndex1": "LeftHand",
                "RightHandIndex1": "RightHand"})


# --------------------------------------------------------------------------------------------------- data types
@dataclass(frozen=True)
class MarkerRule:
    """Where one marker goes, independent of any particular body (see the module docstring)."""

    name: str
    bone: str  # canonical (CMU) bone name
    t: float = 0.5
    dir: tuple[float, float, float] = (0.0, 1.0, 0.0)  # (along, front, out) in the bone's rest frame
    shift: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ray-origin shift in the bone frame, in bone lengths
    offset: float = DEFAULT_OFFSET  # m off the skin along the normal
    sigma: float = DEFAULT_SIGMA  # m, jitter standard deviation
    landmark: str = ""  # built-in landmark it came from, for the record

    def mirrored(self, name: str | None = None) -> "MarkerRule":
        """The same rule on the other side (a midline bone's ``out`` points to the subject's left: negate it)."""
        d, sh = self.dir, self.shift
        if _side(self.bone) == 0:
            d, sh = (d[0], d[1], -d[2]), (sh[0], sh[1], -sh[2])
        return replace(self, name=name or mirror_name(self.name), bone=_mirror_bone(self.bone), dir=d, shift=sh,
                       landmark=mirror_name(self.landmark) if self.landmark else "")

    @property
    def has_mirror(self) -> bool:
        """A left marker with a right twin: on a left bone, or left of the midline on a midline bone."""
        if not self.name.startswith("L"):
            return False
        side = _side(self.bone)
        return side == 1 or (side == 0 and (self.dir[2] > 0 or self.shift[2] > 0))


@dataclass(frozen=True)
class MarkerLayout:
    name: str
    rules: tuple[MarkerRule, ...]
    source: str = ""  # file it was read from

    @property
    def names(self) -> list[str]:
        return [r.name for r in self.rules]

    @property
    def offsets(self) -> np.ndarray:
        return np.array([r.offset for r in self.rules])

    @property
    def sigmas(self) -> np.ndarray:
        return np.array([r.sigma for r in self.rules])

    @property
    def num_markers(self) -> int:
        return len(self.rules)

    def key(self) -> str:
        """A digest of the rules (what a placement depends on), for caches and the dataset record."""
        text = repr([(r.name, r.bone, r.t, r.dir, r.shift, r.offset) for r in self.rules])
        return hashlib.sha1(text.encode()).hexdigest()[:16]


@dataclass
class PlacedMarkers:
    """A layout bound to one body: every marker as a point of a triangle of the body's mesh."""

    names: list[str]
    triangles: np.ndarray  # (M,) int64 triangle index into body.faces
    barycentric: np.ndarray  # (M, 3) float64, rows sum to 1, all >= 0
    offsets: np.ndarray  # (M,) m off the skin along the interpolated normal
    sigmas: np.ndarray  # (M,) m, jitter scale of each marker
    layout: str = ""
    body: str = ""
    bones: list[str] = field(default_factory=list)  # canonical bone of each marker's rule

    @property
    def num_markers(self) -> int:
        return len(self.names)

    def vertex_ids(self, faces: np.ndarray) -> np.ndarray:
        """(M, 3) vertex indices of the markers' triangles."""
        return np.asarray(faces)[self.triangles]

    def surface_points(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Marker bases on the skin (no offset): (..., M, 3) for vertices (..., V, 3)."""
        v = np.asarray(vertices, dtype=np.float64)
        return np.einsum("...mkc,mk->...mc", v[..., self.vertex_ids(faces), :], self.barycentric)

    def normals(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Unit skin normals at the marker bases, (T, M, 3) for vertices (T, V, 3): the area-weighted vertex
        normals of each triangle's corners, interpolated (:func:`occlu.body.normals.interpolated_normals`, in
        the vertices' precision)."""
        from occlu.body.normals import interpolated_normals  # lazy: numba only when posing

        return interpolated_normals(self.triangles, self.barycentric, vertices, faces)

    def rest_positions(self, body: Body) -> np.ndarray:
        """(M, 3) marker centres on the body at rest."""
        return place_markers(self, body.rest_vertices, body.faces)


# --------------------------------------------------------------------------------------------------- name helpers
def mirror_name(name: str) -> str:
    """The marker name of the other side: ``L*`` <-> ``R*`` (any other name is its own)."""
    if name.startswith("L"):
        return "R" + name[1:]
    if name.startswith("R"):
        return "L" + name[1:]
    return name


def _mirror_bone(bone: str) -> str:
    for a, b in (("Left", "Right"), ("Right", "Left")):
        if bone.startswith(a):
            return b + bone[len(a):]
    if bone in ("LHipJoint", "RHipJoint", "LThumb", "RThumb"):
        return {"L": "R", "R": "L"}[bone[0]] + bone[1:]
    return bone


def _side(bone: str) -> int:
    if bone.startswith("Left") or bone in ("LHipJoint", "LThumb"):
        return 1
    if bone.startswith("Right") or bone in ("RHipJoint", "RThumb"):
        return -1
    return 0


# --------------------------------------------------------------------------------------------------- YAML reading
def _vec3(value, path, field_name) -> tuple[float, float, float]:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(path, field_name, f"expected 3 numbers, got {value!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(path, field_name, f"expected 3 finite numbers, got {value!r}")
    return tuple(float(x) for x in arr)


def _number(value, path, field_name, lo=None, hi=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise InputError(path, field_name, f"expected a number, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise InputError(path, field_name, f"must be in [{lo}, {hi}], got {value!r}")
    return float(value)


_RULE_KEYS = {"name", "landmark", "bone", "t", "dir", "shift", "offset", "sigma", "mirror"}


def _parse_rule(entry: dict, path, where: str, defaults: dict, landmarks: dict | None) -> MarkerRule:
    unknown = set(entry) - _RULE_KEYS
    if unknown:
        raise InputError(path, f"{where}.{sorted(unknown)[0]}",
                         f"unknown field; allowed: {', '.join(sorted(_RULE_KEYS))}")
    name = entry.get("name")
    if not isinstance(name, str) or not name:
        raise InputError(path, f"{where}.name", "every marker needs a non-empty name")
    base = None
    lm = entry.get("landmark")
    if lm is not None or "bone" not in entry:
        lm = name if lm is None else lm
        if landmarks is None or lm not in landmarks:
            known = "" if landmarks is None else f"; known landmarks: {', '.join(sorted(landmarks))}"
            raise InputError(path, f"{where}.landmark", f"unknown landmark {lm!r} (give bone/t/dir instead){known}")
        base = landmarks[lm]
    bone = entry.get("bone", base.bone if base else None)
    if bone not in CANONICAL:
        raise InputError(path, f"{where}.bone", f"unknown bone {bone!r}; bones are the CMU BVH joint names: "
                         f"{', '.join(CANONICAL)}")
    t = _number(entry["t"], path, f"{where}.t", -1.0, 2.0) if "t" in entry else (base.t if base else 0.5)
    d = _vec3(entry["dir"], path, f"{where}.dir") if "dir" in entry else (base.dir if base else None)
    if d is None:
        raise InputError(path, f"{where}.dir", "missing: the direction [along, front, out] in the bone frame")
    if np.linalg.norm(d) < 1e-9:
        raise InputError(path, f"{where}.dir", "must not be the zero vector")
    shift = _vec3(entry["shift"], path, f"{where}.shift") if "shift" in entry else (base.shift if base else (0, 0, 0))
    offset = _number(entry.get("offset", defaults["offset"]), path, f"{where}.offset", 0.0, 0.1)
    sigma = _number(entry.get("sigma", defaults["sigma"]), path, f"{where}.sigma", 0.0, 0.1)
    return MarkerRule(name=name, bone=bone, t=t, dir=d, shift=tuple(shift), offset=offset, sigma=sigma,
                      landmark=base.name if base else "")


def _read_yaml(path: Path) -> dict:
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as err:
        raise InputError(path, "file", f"cannot read ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise InputError(path, "file", "not a text file (invalid UTF-8)") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(path, "yaml", f"not valid YAML{where}") from None
    if not isinstance(doc, dict):
        raise InputError(path, "yaml", "expected a mapping at the top level")
    return doc


def _parse_doc(doc: dict, path, landmarks: dict | None, expand_mirror: bool = True) -> tuple[str, list[MarkerRule]]:
    allowed = {"version", "name", "description", "defaults", "markers", "mirror", "base", "drop", "order",
               "landmarks"}
    unknown = set(doc) - allowed
    if unknown:
        raise InputError(path, sorted(unknown)[0], f"unknown field; allowed: {', '.join(sorted(allowed))}")
    if doc.get("version", 1) != 1:
        raise InputError(path, "version", f"unsupported version {doc.get('version')!r} (this reader knows 1)")
    defaults = {"offset": DEFAULT_OFFSET, "sigma": DEFAULT_SIGMA}
    dflt = doc.get("defaults", {}) or {}
    if not isinstance(dflt, dict) or set(dflt) - set(defaults):
        raise InputError(path, "defaults", "expected a mapping with 'offset' and/or 'sigma'")
    for k, v in dflt.items():
        defaults[k] = _number(v, path, f"defaults.{k}", 0.0, 0.1)
    mirror = doc.get("mirror", True)
    if not isinstance(mirror, bool):
        raise InputError(path, "mirror", f"expected true or false, got {mirror!r}")
    rules: list[MarkerRule] = []
    if "base" in doc:
        base_layout = load_layout(doc["base"])
        rules = [replace(r, offset=defaults["offset"] if "offset" in dflt else r.offset,
                         sigma=defaults["sigma"] if "sigma" in dflt else r.sigma) for r in base_layout.rules]
    entries = doc.get("markers", [] if "base" in doc else None)
    if not isinstance(entries, list):
        raise InputError(path, "markers", "expected a list of markers (names of landmarks or mappings with a rule)")
    for i, entry in enumerate(entries):
        if isinstance(entry, str):
            entry = {"name": entry}
        if not isinstance(entry, dict):
            raise InputError(path, f"markers[{i}]", f"expected a name or a mapping, got {entry!r}")
        where = f"markers[{i}]" + (f" ({entry['name']})" if isinstance(entry.get("name"), str) else "")
        rule = _parse_rule(entry, path, where, defaults, landmarks)
        rules.append(rule)
        do_mirror = entry.get("mirror", mirror)
        if expand_mirror and do_mirror and rule.has_mirror:
            rules.append(rule.mirrored())
    drop = doc.get("drop", [])
    if not isinstance(drop, list) or any(d not in [r.name for r in rules] for d in drop):
        raise InputError(path, "drop", f"expected a list of marker names of this layout, got {drop!r}")
    rules = [r for r in rules if r.name not in drop]
    names = [r.name for r in rules]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(path, "markers", f"marker name(s) defined twice: {', '.join(dup)}")
    if "order" in doc:
        order = doc["order"]
        if not isinstance(order, list) or sorted(map(str, order)) != sorted(names):
            missing = sorted(set(names) - set(map(str, order or [])))
            extra = sorted(set(map(str, order or [])) - set(names))
            raise InputError(path, "order", f"must list every marker exactly once (missing: {missing}, "
                             f"unknown: {extra})")
        by_name = {r.name: r for r in rules}
        rules = [by_name[str(n)] for n in order]
    if not rules:
        raise InputError(path, "markers", "a layout needs at least one marker")
    name = doc.get("name", Path(str(path)).stem)
    return str(name), rules


_LANDMARKS: dict[str, MarkerRule] | None = None


def landmark_rules() -> dict[str, MarkerRule]:
    """The built-in anatomical landmarks (both sides), by name."""
    global _LANDMARKS
    if _LANDMARKS is None:
        path = MARKER_LAYOUT_DIR / "landmarks.yaml"
        doc = _read_yaml(path)
        _, rules = _parse_doc(doc, path, landmarks=None)
        _LANDMARKS = {r.name: r for r in rules}
    return _LANDMARKS


def list_marker_layouts() -> list[str]:
    """Names of the preset layouts shipped with the package."""
    return sorted(p.stem for p in MARKER_LAYOUT_DIR.glob("*.yaml") if p.stem != "landmarks")


def load_layout(name_or_path: str | os.PathLike) -> MarkerLayout:
    """A preset by name (``list_marker_layouts()``) or a YAML layout file; bad input raises InputError (file, field)."""
    text = os.fspath(name_or_path)
    preset = _ALIASES.get(text, text)
    if preset in list_marker_layouts():
        path = MARKER_LAYOUT_DIR / f"{preset}.yaml"
    else:
        path = Path(text)
        if not path.is_file():
            raise InputError(text, "layout", f"no such layout file or preset; presets: {', '.join(list_marker_layouts())}")
    doc = _read_yaml(path)
    name, rules = _parse_doc(doc, path, landmark_rules())
    return MarkerLayout(name=name, rules=tuple(rules), source=str(path))


# --------------------------------------------------------------------------------------------------- bone frames
def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from occlu.motion.retarget import rotation_between

    return rotation_between(a, b)


def canonical_indices(body: Body) -> dict[str, int]:
    """Canonical bone name -> joint index of the body's skeleton."""
    names = body.skeleton.names
    if all(n in names for n in ("Hips", "LeftUpLeg", "LeftArm", "Head")):
        return {c: names.index(c) for c in CANONICAL if c in names}
    _, mapping, _ = resolve_map(names, path=body.source or body.name)
    return {c: names.index(src) for c, src in mapping.items()}


def bone_frames(body: Body) -> dict[str, dict]:
    """Rest frame of every canonical bone of ``body``.

    Returns ``{bone: {"joint": (3,), "tail": (3,), "axes": (3,3) columns along/front/out, "index": j}}``.
    """
    idx = canonical_indices(body)
    g = body.skeleton.rest_global()
    pos = g[:, :3, 3]
    verts = np.asarray(body.rest_vertices, dtype=np.float64)
    dominant = body.skin_indices[np.arange(body.num_vertices), np.argmax(body.skin_weights, axis=1)]
    frames: dict[str, dict] = {}

    def chain_child(bone: str) -> str | None:
        c = _PLACE_CHILD.get(bone, _CHAIN.get(bone))
        while c is not None and c not in idx:
            c = _CHAIN.get(c)
        return c

    def parent_bone(bone: str) -> str | None:
        p = _PARENT.get(bone)
        while p is not None and p not in idx:
            p = _PARENT.get(p)
        return p

    for bone in CANONICAL:  # parents come before children in CANONICAL's order
        if bone not in idx:
            continue
        j = idx[bone]
        head = pos[j]
        child = chain_child(bone)
        par = parent_bone(bone)
        if child is not None:
            tail = pos[idx[child]]
            axis = tail - head
        else:  # leaf: End Site, else the farthest vertex it drives, along the parent's axis
            if j in body.skeleton.end_sites:
                tail = g[j, :3, :3] @ body.skeleton.end_sites[j] + head
                axis = tail - head
            else:
                axis = frames[par]["axes"][:, 0] if par in frames else np.array([0.0, 0.0, 1.0])
                mine = verts[dominant == j]
                extent = float(np.max((mine - head) @ axis)) if len(mine) else 0.0
                if extent < 1e-3 and par in frames:
                    extent = 0.5 * np.linalg.norm(frames[par]["tail"] - frames[par]["joint"])
                tail = head + axis * max(extent, 1e-3)
        length = np.linalg.norm(axis)
        a = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
        if bone in _CHAIN_ROOTS or par not in frames:
            ref = FACING
        else:  # parallel transport of the parent's front over the joint
            pa = frames[par]["axes"]
            ref = _rotation_between(pa[:, 0], a) @ pa[:, 1]
        f = ref - np.dot(ref, a) * a
        if np.linalg.norm(f) < 1e-3:  # axis along the facing direction: fall back to up
            f = np.array([0.0, 0.0, 1.0]) - a[2] * a
        f /= np.linalg.norm(f)
        side = _side(bone)
        s = np.cross(f, a)
        if side == 0:
            s = s if s[0] >= 0 else -s
        else:
            s = side * s
        frames[bone] = {"joint": head, "tail": tail, "axes": np.stack([a, f, s], axis=1), "index": j}
    return frames


# --------------------------------------------------------------------------------------------------- geometry
_EDGE_EPS = 1e-9


def _hit_distances(o: np.ndarray, d: np.ndarray, v0: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Möller–Trumbore, element by element: the forward distance at which ray (o, d) hits the triangle with corner
    v0 and edges e1, e2 (inf: no hit), all arrays (..., 3) of one shape."""
    p = np.cross(d, e2)
    det = np.einsum("...c,...c->...", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o - v0
    u = np.einsum("...c,...c->...", tv, p) * inv
    q = np.cross(tv, e1)
    v = np.einsum("...c,...c->...", d, q) * inv
    tt = np.einsum("...c,...c->...", q, e2) * inv
    # barycentric bounds widened by _EDGE_EPS: a ray through an edge shared by two triangles (the midline of a
    # mirror-symmetric mesh) would otherwise miss both by rounding
    hit = ok & (u >= -_EDGE_EPS) & (v >= -_EDGE_EPS) & (u + v <= 1 + _EDGE_EPS) & (tt > 1e-9)
    return np.where(hit, tt, np.inf)


def _ray_first_hits(origins: np.ndarray, dirs: np.ndarray, tri: np.ndarray, chunk: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Nearest forward hit (Möller–Trumbore) of each ray against triangles (F,3,3): (face or -1, distance)."""
    v0 = tri[:, 0]
    e1 = tri[:, 1] - v0
    e2 = tri[:, 2] - v0
    n = len(origins)
    face = np.full(n, -1, dtype=np.int64)
    dist = np.full(n, np.inf)
    for s in range(0, n, chunk):
        o = origins[s:s + chunk, None]
        d = dirs[s:s + chunk, None]
        shape = (len(o), len(v0), 3)
        tt = _hit_distances(*(np.broadcast_to(a, shape) for a in (o, d, v0[None], e1[None], e2[None])))
        best = np.argmin(tt, axis=1)
        bd = tt[np.arange(len(best)), best]
        face[s:s + chunk] = np.where(np.isfinite(bd), best, -1)
        dist[s:s + chunk] = bd
    return face, dist


def _cast(origins: np.ndarray, dirs: np.ndarray, tri: np.ndarray,
          surface: "Surface | None" = None) -> tuple[np.ndarray, np.ndarray]:
    """First hits, testing each ray only against triangles whose bounding sphere the ray passes through.

    The spheres are screened by a compiled loop (:func:`occlu.markers.kernel.ray_sphere_screen`, the radii
    widened by :data:`_CAST_SLACK`: a superset of the spheres each ray crosses); the Möller–Trumbore test of
    :func:`_ray_first_hits` (:func:`_hit_distances`) then runs on every (ray, candidate) pair at once, with each ray's candidates in
    ascending triangle order. A triangle the ray hits lies inside its sphere, so every candidate set holds all
    hit triangles in the same order, and the nearest hit (the first one on a tie) is the same whatever the
    superset. ``surface``: the :class:`Surface` of ``tri`` (its centroids and radii), when there is one."""
    from occlu.markers.kernel import ray_sphere_screen  # lazy: numba only when binding

    if surface is None:
        surface = Surface.from_triangles(tri)
    face = np.full(len(origins), -1, dtype=np.int64)
    dist = np.full(len(origins), np.inf)
    if len(origins) == 0 or len(tri) == 0:
        return face, dist
    origins = np.ascontiguousarray(origins, np.float64)
    dirs = np.ascontiguousarray(dirs, np.float64)
    rows, cols = np.nonzero(ray_sphere_screen(origins, dirs, surface.centroids, surface.radius + (1e-6 + _CAST_SLACK)))
    if len(rows) == 0:
        return face, dist
    t = tri[cols]
    v0 = t[:, 0]
    tt = _hit_distances(origins[rows], dirs[rows], v0, t[:, 1] - v0, t[:, 2] - v0)
    starts = np.searchsorted(rows, np.arange(len(origins)))
    has = np.bincount(rows, minlength=len(origins)) > 0
    best = np.minimum.reduceat(tt, starts[has])  # per ray with candidates: the nearest hit (inf: none)
    at = np.flatnonzero(tt == _expand(best, has)[rows])
    first = at[np.unique(rows[at], return_index=True)[1]]
    found = np.isfinite(tt[first])
    face[rows[first[found]]] = cols[first[found]]
    dist[rows[first[found]]] = tt[first[found]]
    return face, dist


def _expand(values: np.ndarray, where: np.ndarray) -> np.ndarray:
    out = np.full(len(where), np.inf)
    out[where] = values
    return out


def _closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Closest point to each p (N,3) on its triangle tri (N,3,3) (region tests on the triangle's plane)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    nn = np.einsum("ij,ij->i", n, n)
    nn = np.where(nn > 0, nn, 1.0)
    # projection onto the plane, barycentric of the projection
    q = p - (np.einsum("ij,ij->i", p - a, n) / nn)[:, None] * n
    w_b = np.einsum("ij,ij->i", np.cross(q - a, ac), n) / nn
    w_c = np.einsum("ij,ij->i", np.cross(ab, q - a), n) / nn
    w_a = 1 - w_b - w_c
    inside = (w_a >= 0) & (w_b >= 0) & (w_c >= 0)
    best = np.where(inside[:, None], q, np.nan)
    if not inside.all():  # closest points on the three edges
        cands = []
        for s, e in ((a, b), (b, c), (c, a)):
            d = e - s
            dd = np.einsum("ij,ij->i", d, d)
            t = np.clip(np.einsum("ij,ij->i", p - s, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
            cands.append(s + t[:, None] * d)
        cands = np.stack(cands, axis=1)
        k = np.argmin(np.linalg.norm(cands - p[:, None], axis=2), axis=1)
        edge = cands[np.arange(len(p)), k]
        best = np.where(inside[:, None], q, edge)
    return best


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (N,3) of points p (N,3) lying on triangles (N,3,3), clipped into the triangle."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)
    nn = np.where(nn > 0, nn, 1.0)
    w_b = np.einsum("ij,ij->i", np.cross(p - a, c - a), n) / nn
    w_c = np.einsum("ij,ij->i", np.cross(b - a, p - a), n) / nn
    w = np.stack([1 - w_b - w_c, w_b, w_c], axis=1)
    w = np.clip(w, 0.0, None)
    return w / w.sum(axis=1, keepdims=True)


class Surface:
    """Closest-point queries on one rest mesh.

    :meth:`closest` screens every triangle by the bounding sphere about its centroid (a triangle whose sphere is
    farther than the nearest sphere's far side cannot be the closest: :func:`occlu.markers.kernel.sphere_screen`)
    and takes the exact closest point over what is left, all points at once. That is the global closest
    triangle, the one the original search over a k-d tree of the centroids (:meth:`closest_by_tree`) finds too,
    so the answers are the same bit for bit; only where two triangles are at exactly the same distance (a point
    closest to a shared vertex: a few markers of every jitter) the tree search decides, as its candidate order
    breaks the tie (the tree is built on the first tie and kept with the surface)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self._setup(np.asarray(vertices, dtype=np.float64)[np.asarray(faces)])

    @classmethod
    def from_triangles(cls, tri: np.ndarray) -> "Surface":
        """The surface of triangles (F, 3, 3)."""
        out = cls.__new__(cls)
        out._setup(np.asarray(tri, dtype=np.float64))
        return out

    def _setup(self, tri: np.ndarray) -> None:
        self.tri = tri
        cen = self.tri.mean(axis=1)
        self.radius = np.max(np.linalg.norm(self.tri - cen[:, None], axis=2), axis=1)
        self.centroids = cen
        self._tree = None
        self.k = min(len(cen), 64)

    @property
    def tree(self) -> cKDTree:
        """The k-d tree of the triangle centroids (built on first use: only ties need it)."""
        if self._tree is None:
            self._tree = cKDTree(self.centroids)
        return self._tree

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(triangle index (N,), closest point (N,3)) for points (N,3)."""
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError("points must be finite")
        out_t = np.empty(len(points), dtype=np.int64)
        out_p = np.empty((len(points), 3))
        tie = np.zeros(len(points), dtype=bool)
        from occlu.markers.kernel import sphere_screen  # lazy: numba only when placing

        for s in range(0, len(points), _CLOSEST_BATCH):
            p = points[s:s + _CLOSEST_BATCH]
            m = len(p)
            rows, cols = np.nonzero(sphere_screen(np.ascontiguousarray(p), self.centroids, self.radius, _CLOSEST_SLACK))
            q = _closest_on_triangles(p[rows], self.tri[cols])
            dist = np.linalg.norm(q - p[rows], axis=1)
            starts = np.searchsorted(rows, np.arange(m))  # every row has a candidate: its nearest sphere
            at_min = np.flatnonzero(dist == np.minimum.reduceat(dist, starts)[rows])
            first = at_min[np.unique(rows[at_min], return_index=True)[1]]
            out_t[s:s + m], out_p[s:s + m] = cols[first], q[first]
            tie[s:s + m] = np.bincount(rows[at_min], minlength=m) > 1
        if tie.any():
            out_t[tie], out_p[tie] = self.closest_by_tree(points[tie])
        return out_t, out_p

    def closest_by_tree(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`closest` by the k nearest centroids of the k-d tree, widened to every triangle whose bounding
        sphere could hold a closer point; a tie goes to the first candidate in the tree's order."""
        points = np.asarray(points, dtype=np.float64)
        d0, cand = self.tree.query(points, k=self.k)
        cand = np.asarray(cand).reshape(len(points), -1)
        d0 = np.asarray(d0).reshape(len(points), -1)
        out_t = np.empty(len(points), dtype=np.int64)
        out_p = np.empty((len(points), 3))
        for i, p in enumerate(points):
            c = cand[i]
            q = _closest_on_triangles(np.broadcast_to(p, (len(c), 3)), self.tri[c])
            dist = np.linalg.norm(q - p, axis=1)
            k = np.argmin(dist)
            bound = dist[k] + self.radius.max()
            if d0[i, -1] < bound and self.k < len(self.tri):
                more = np.asarray(self.tree.query_ball_point(p, bound))
                q = _closest_on_triangles(np.broadcast_to(p, (len(more), 3)), self.tri[more])
                dist = np.linalg.norm(q - p, axis=1)
                k = np.argmin(dist)
                c = more
            out_t[i] = c[k]
            out_p[i] = q[k]
        return out_t, out_p


_CAST_SLACK = 1e-6  # m added to the bounding spheres' radii in _cast's screen (its rounding)
_CLOSEST_BATCH = 64  # points screened at once by Surface.closest (a (64, F) mask)
_CLOSEST_SLACK = 1e-6  # m of rounding allowed in Surface.closest's screen
_SURFACE_CACHE: dict[tuple, Surface] = {}
SURFACE_CACHE_SIZE = 8  # rest-mesh surfaces kept (~3 MB each): the bodies a worker met last


def body_surface(body: Body) -> Surface:
    """The :class:`Surface` of ``body``'s rest mesh, kept for the last :data:`SURFACE_CACHE_SIZE` bodies."""
    key = _body_key(body)
    surf = _SURFACE_CACHE.pop(key, None)
    if surf is None:
        surf = Surface(body.rest_vertices, body.faces)
        while len(_SURFACE_CACHE) >= SURFACE_CACHE_SIZE:
            _SURFACE_CACHE.pop(next(iter(_SURFACE_CACHE)))
    _SURFACE_CACHE[key] = surf  # most recently used last
    return surf


# --------------------------------------------------------------------------------------------------- binding
_BIND_CACHE: dict[tuple, PlacedMarkers] = {}


def _body_key(body: Body) -> tuple:
    h = hashlib.sha1(np.ascontiguousarray(body.rest_vertices, dtype=np.float32).tobytes())
    h.update(np.ascontiguousarray(body.faces, dtype=np.int64).tobytes())
    return body.name, h.hexdigest()


def rule_rays(layout: MarkerLayout, body: Body, frames: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) origins and unit directions of the rays that place ``layout``'s markers on ``body`` at rest: the
    rule's point on its bone and its direction in the bone frame (:func:`bone_frames`, computed when not given)."""
    frames = bone_frames(body) if frames is None else frames
    origins, dirs = [], []
    for r in layout.rules:
        if r.bone not in frames:
            raise InputError(layout.source or layout.name, f"markers.{r.name}.bone",
                             f"bone {r.bone!r} does not exist on body {body.name!r} "
                             f"(it has: {', '.join(frames)})")
        fr = frames[r.bone]
        axes = fr["axes"]
        length = np.linalg.norm(fr["tail"] - fr["joint"])
        origins.append(fr["joint"] + r.t * (fr["tail"] - fr["joint"]) + axes @ np.asarray(r.shift) * length)
        d = axes @ np.asarray(r.dir)
        dirs.append(d / np.linalg.norm(d))
    return np.array(origins).reshape(-1, 3), np.array(dirs).reshape(-1, 3)


def bind_layout(layout: MarkerLayout, body: Body, cache: bool = True) -> PlacedMarkers:
    """Place the layout's landmark rules on ``body`` at rest → triangle + barycentric per marker (cached)."""
    key = (layout.key(), _body_key(body)) if cache else None
    if key is not None and key in _BIND_CACHE:
        return _copy(_BIND_CACHE[key])
    origins, dirs = rule_rays(layout, body)
    surf = body_surface(body)
    tri = surf.tri
    face, dist = _cast(origins, dirs, tri, surf)
    points = origins + dirs * np.where(np.isfinite(dist), dist, 0.0)[:, None]
    miss = face < 0
    if miss.any():  # no crossing (open mesh, origin outside): the surface point closest to the ray's near part
        probe = origins[miss] + dirs[miss] * 0.05
        face[miss], points[miss] = surf.closest(probe)
    bary = _barycentric(points, tri[face])
    placed = PlacedMarkers(names=layout.names, triangles=face, barycentric=bary, offsets=layout.offsets,
                           sigmas=layout.sigmas, layout=layout.name, body=body.name,
                           bones=[r.bone for r in layout.rules])
    if key is not None:
        _BIND_CACHE[key] = _copy(placed)
    return placed


def _copy(p: PlacedMarkers) -> PlacedMarkers:
    return replace(p, names=list(p.names), triangles=p.triangles.copy(), barycentric=p.barycentric.copy(),
                   offsets=p.offsets.copy(), sigmas=p.sigmas.copy(), bones=list(p.bones))


def jitter_layout(placed: PlacedMarkers, body: Body, rng: np.random.Generator, sigma: float | np.ndarray | None = None,
                  max_sigmas: float = 3.0) -> PlacedMarkers:
    """Per-subject placement variation: move each marker's base tangentially by N(0, sigma²) per tangent axis
    (``sigma`` per marker, default the layout's), clipped at ``max_sigmas`` · sigma, and re-snap it to the surface.

    Deterministic for a given ``rng`` state; returns a new PlacedMarkers.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy Generator (seeded by the caller)")
    s = placed.sigmas if sigma is None else np.broadcast_to(np.asarray(sigma, dtype=np.float64), placed.offsets.shape)
    verts = np.asarray(body.rest_vertices, dtype=np.float64)
    faces = np.asarray(body.faces, dtype=np.int64)
    base = placed.surface_points(verts, faces)
    n = placed.normals(verts[None], faces)[0]
    helper = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(n, u)
    z = rng.standard_normal((placed.num_markers, 2))
    step = z * s[:, None]
    length = np.linalg.norm(step, axis=1, keepdims=True)
    cap = max_sigmas * s[:, None]
    step = np.where(length > cap, step * cap / np.maximum(length, 1e-20), step)
    moved = base + step[:, :1] * u + step[:, 1:] * w
    face, points = body_surface(body).closest(moved)
    bary = _barycentric(points, verts[faces[face]])
    return replace(_copy(placed), triangles=face, barycentric=bary)


# --------------------------------------------------------------------------------------------------- posing
def place_markers(placed: PlacedMarkers, vertices: np.ndarray, faces: np.ndarray,
                  normals: np.ndarray | None = None) -> np.ndarray:
    """Marker centres on posed meshes: (T,M,3) float32 for vertices (T,V,3) (or (M,3) for one mesh (V,3)).

    Each marker is the barycentric point of its triangle plus ``offset`` along the interpolated, area-weighted
    vertex normal (``normals`` (T,V,3) may be given, e.g. from ``occlu.body.normals.vertex_normals``).
    """
    v = np.asarray(vertices)
    single = v.ndim == 2
    if single:
        v = v[None]
    if v.ndim != 3 or v.shape[2] != 3:
        raise ValueError(f"vertices must be (V,3) or (T,V,3), got {np.shape(vertices)}")
    if normals is None and v.shape[0] > 0:  # fast path: float32 numba kernel, normals at the markers' corners only
        from occlu.markers.kernel import place_markers_fast

        out = place_markers_fast(placed.triangles, placed.barycentric, placed.offsets, v, faces)
        return out[0] if single else out
    v = v.astype(np.float64, copy=False)
    faces = np.asarray(faces, dtype=np.int64)
    corner = faces[placed.triangles]
    base = np.einsum("tmkc,mk->tmc", v[:, corner], placed.barycentric)
    if normals is None:
        n = placed.normals(v, faces)
    else:
        nv = np.asarray(normals, dtype=np.float64)
        nv = nv[None] if nv.ndim == 2 else nv
        n = np.einsum("tmkc,mk->tmc", nv[:, corner], placed.barycentric)
        n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-20)
    out = (base + n * placed.offsets[None, :, None]).astype(np.float32)
    return out[0] if single else out


# ------------------------------------------------------------------------------------- landmarks of any labels
def landmark_bones(names: list[str]) -> list[str | None]:
    """Per marker name: the bone the packaged layouts bind a landmark of that name to (case-insensitive; the first
    layout in :func:`list_marker_layouts` order that names it), None for a name none of them knows."""
    bone_of: dict[str, str] = {}
    for layout in list_marker_layouts():
        for rule in load_layout(layout).rules:
            bone_of.setdefault(rule.name.upper(), rule.bone)
    return [bone_of.get(str(n).upper()) for n in names]


@dataclass
class RestLandmarks:
    """Markers named by the packaged layouts, on a body at rest: per marker its bone (None: unknown name) and rest
    centre (NaN: unknown), and the body's skeleton (joint names, parents, rest joint positions), all in the body's
    rest frame (metres, Z-up, facing -Y)."""

    bones: list
    positions: np.ndarray  # (M, 3)
    joint_names: list[str]
    parents: np.ndarray  # (J,)
    joint_positions: np.ndarray  # (J, 3)


def rest_landmarks(names: list[str], body: Body | None = None) -> RestLandmarks:
    """:class:`RestLandmarks` of ``names`` on ``body`` (default: the bank's default body)."""
    from occlu.body.bank import load_body  # lazy: the bank is only read when a pose from labels is wanted

    body = load_body(0) if body is None else body
    want = {str(n).upper(): i for i, n in enumerate(names)}
    bones: list = [None] * len(names)
    rest = np.full((len(names), 3), np.nan)
    for name in list_marker_layouts():
        if all(b is not None for b in bones):
            break
        layout = load_layout(name)
        hits = [(k, want[r.name.upper()]) for k, r in enumerate(layout.rules)
                if r.name.upper() in want and bones[want[r.name.upper()]] is None]
        if not hits:
            continue
        pos = bind_layout(layout, body).rest_positions(body)
        for k, i in hits:
            bones[i] = layout.rules[k].bone
            rest[i] = pos[k]
    sk = body.skeleton
    return RestLandmarks(bones, rest, list(sk.names), np.asarray(sk.parents, dtype=np.int64),
                         sk.rest_global()[:, :3, 3].copy())
