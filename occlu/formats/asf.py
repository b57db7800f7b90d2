"""Acclaim ASF (skeleton) and AMC (motion) reader: CMU database and HDM05 originals.

Mapping to our :class:`~occlu.core.skeleton.Skeleton` (documented choice):

* Joint 0 is ``root`` (the ASF ``:root``); every ASF bone ``b`` becomes one joint named like the bone
  (``lhipjoint``, ``lfemur``, ...) placed at the bone's **start** point. A bone starts where its parent bone
  ends, so the joint's offset is the parent bone's vector ``direction * length`` (zero under ``root``).
  The tip of a bone without children is that joint's End Site (``Skeleton.end_sites``).
* Joint frames are world-aligned at rest (rest rotations are identity, like a BVH export of the ASF): the local
  rotation of bone ``b`` is ``C_b @ M_b(t) @ C_b^T``, where ``C_b`` comes from the bone's ``axis`` line and
  ``M_b`` from its AMC dof values. Both Euler rotations are composed in the order written (``axis ... XYZ`` and
  ``dof rx ry rz`` mean "rotate about x, then y, then z" about fixed axes, ``Rz @ Ry @ Rx``; scipy lowercase
  ``"xyz"``).
* Units: an ASF ``length`` of ``u`` means file lengths are ``1/u`` inches, so metres = value * 0.0254 / u (CMU
  and HDM05 use ``length 0.45``: 0.056444 m per unit). ``angle deg|rad`` from the ASF, overridden by an AMC
  ``:DEGREES``/``:RADIANS`` line. ASF data is Y-up: converted to Z-up with the same +90° rotation about X as BVH.
* AMC files carry no frame rate: ``fps`` (default 120, true for CMU and HDM05 captures) is an argument.

AMC frames are parsed in bulk: the per-frame block layout is checked once and all values go through one numpy
conversion.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from occlu.core.errors import InputError
from occlu.core.units import Y_UP_TO_Z_UP
from occlu.formats.text import file_stem, read_text
from occlu.core.skeleton import Motion, Skeleton
from occlu.core.units import DEFAULT_FPS

__all__ = ["Asf", "AsfBone", "read_asf", "read_amc"]

_ROT_DOFS = ("rx", "ry", "rz")


@dataclass
class AsfBone:
    name: str
    direction: np.ndarray  # (3,) unit, file axes (Y-up)
    length: float  # file units
    axis: np.ndarray  # (3,) angles in the file's angle unit
    axis_order: str  # e.g. "xyz" (lowercase = fixed axes, applied in this order)
    dofs: list[str] = field(default_factory=list)  # e.g. ["rx", "ry", "rz"]
    limits: list[tuple[float, float]] = field(default_factory=list)
    line: int = 0


@dataclass
class Asf:
    """A parsed ASF skeleton, in file units and axes (Y-up). ``skeleton()`` converts to ours."""

    path: str
    name: str
    length_unit: float  # ASF ``length`` value (0.45 for CMU / HDM05)
    mass_unit: float
    degrees: bool
    root_order: list[str]  # e.g. ["tx", "ty", "tz", "rx", "ry", "rz"]: value order of the root line in AMC
    root_axis_order: str  # e.g. "xyz"
    root_position: np.ndarray
    root_orientation: np.ndarray
    bones: list[AsfBone]  # in joint order (parents first), without the root
    parents: list[int]  # joint index of each joint's parent, joint 0 = root

    @property
    def joint_names(self) -> list[str]:
        return ["root"] + [b.name for b in self.bones]

    def metres_per_unit(self) -> float:
        return 0.0254 / self.length_unit

    def axis_matrices(self) -> np.ndarray:
        """(J, 3, 3) C matrices in file axes: joint 0 from the root orientation, others from ``axis``."""
        c = [Rotation.from_euler(self.root_axis_order, self.root_orientation, degrees=self.degrees).as_matrix()]
        for b in self.bones:
            c.append(Rotation.from_euler(b.axis_order, b.axis, degrees=self.degrees).as_matrix())
        return np.array(c)

    def skeleton(self, scale: float | None = None) -> Skeleton:
        """Our skeleton (metres, Z-up): joints at bone starts, world-aligned frames (see module doc)."""
        s = self.metres_per_unit() if scale is None else scale
        a = Y_UP_TO_Z_UP
        vec = {0: np.zeros(3)}
        for i, b in enumerate(self.bones, start=1):
            vec[i] = b.direction * b.length
        offsets = np.zeros((len(self.parents), 3))
        offsets[0] = self.root_position
        for j in range(1, len(self.parents)):
            offsets[j] = vec[self.parents[j]]
        has_child = set(self.parents[1:])
        ends = {j: (vec[j] @ a.T) * s for j in range(1, len(self.parents)) if j not in has_child}
        return Skeleton(self.joint_names, np.array(self.parents), offsets @ a.T * s, None, ends)


def _floats(words: list[str], path: str, n: int, what: str, count: int | None = None) -> np.ndarray:
    """The numbers of ``words`` (exactly ``count`` of them when given); InputError naming the line for a
    non-numeric or non-finite value."""
    try:
        vals = np.array([float(w) for w in words])
    except ValueError:
        raise InputError(path, f"line {n}", f"{what}: non-numeric value in {' '.join(words)!r}") from None
    if count is not None and vals.size != count:
        raise InputError(path, f"line {n}", f"{what}: expected {count} values, got {vals.size}")
    if not np.isfinite(vals).all():
        raise InputError(path, f"line {n}", f"{what}: non-finite value in {' '.join(words)!r}")
    return vals


def _axis_order(word: str, path: str, n: int) -> str:
    o = word.lower()
    if len(o) != 3 or sorted(o) != ["x", "y", "z"]:
        raise InputError(path, f"line {n}", f"axis order must be a permutation of XYZ, got {word!r}")
    return o


def read_asf(path: str | os.PathLike) -> Asf:
    """Parse an ASF skeleton file."""
    p = os.fspath(path)
    lines = read_text(path).split("\n")
    section = None
    units = {"mass": 1.0, "length": 1.0, "angle": "deg"}
    root = {"order": ["tx", "ty", "tz", "rx", "ry", "rz"], "axis": "xyz",
            "position": np.zeros(3), "orientation": np.zeros(3)}
    name = ""
    bones: dict[str, AsfBone] = {}
    bone_list: list[AsfBone] = []
    cur: dict | None = None
    children: dict[str, list[str]] = {}
    hier_line = 0
    in_limits = False
    seen_sections: set[str] = set()
    for n, raw in enumerate(lines, start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith(":"):
            words = line.split()
            section = words[0][1:].lower()
            seen_sections.add(section)
            if section == "name" and len(words) > 1:
                name = " ".join(words[1:])
            if section == "hierarchy":
                hier_line = n
            in_limits = False
            continue
        words = line.split()
        key = words[0].lower()
        if section == "units":
            if key in ("mass", "length") and len(words) >= 2:
                units[key] = float(_floats(words[1:2], p, n, key, 1)[0])
            elif key == "angle" and len(words) >= 2:
                if words[1].lower() not in ("deg", "rad"):
                    raise InputError(p, f"line {n}", f"angle unit must be deg or rad, got {words[1]!r}")
                units["angle"] = words[1].lower()
        elif section == "root":
            if key == "order":
                root["order"] = [w.lower() for w in words[1:]]
                bad = [w for w in root["order"] if w not in ("tx", "ty", "tz", "rx", "ry", "rz")]
                if bad:
                    raise InputError(p, f"line {n}", f"root order: unknown channel {bad[0]!r}")
            elif key == "axis" and len(words) >= 2:
                root["axis"] = _axis_order(words[1], p, n)
            elif key in ("position", "orientation"):
                root[key] = _floats(words[1:4], p, n, f"root {key}", 3)
        elif section == "bonedata":
            if key == "begin":
                if cur is not None:
                    raise InputError(p, f"line {n}", "'begin' inside a bone block (missing 'end')")
                cur = {"line": n, "dofs": [], "limits": [], "axis": np.zeros(3), "order": "xyz"}
                in_limits = False
                continue
            if cur is None:
                raise InputError(p, f"line {n}", f"{words[0]!r} outside a begin/end bone block")
            if key == "end":
                for req in ("name", "direction", "length"):
                    if req not in cur:
                        raise InputError(p, f"line {cur['line']}", f"bone block without {req!r}")
                d = cur["direction"]
                norm = np.linalg.norm(d)
                b = AsfBone(cur["name"], d / norm if norm > 0 else d, cur["length"], cur["axis"], cur["order"],
                            cur["dofs"], cur["limits"], cur["line"])
                if b.name in bones or b.name == "root":
                    raise InputError(p, f"line {cur['line']}", f"duplicate bone name {b.name!r}")
                bones[b.name] = b
                bone_list.append(b)
                cur = None
                in_limits = False
                continue
            if key == "name":
                if len(words) < 2:
                    raise InputError(p, f"line {n}", "bone name missing")
                cur["name"] = words[1]
            elif key == "direction":
                cur["direction"] = _floats(words[1:4], p, n, "direction", 3)
            elif key == "length":
                cur["length"] = float(_floats(words[1:2], p, n, "length", 1)[0])
            elif key == "axis":
                cur["axis"] = _floats(words[1:4], p, n, "axis", 3)
                cur["order"] = _axis_order(words[4], p, n) if len(words) > 4 else "xyz"
            elif key == "dof":
                dofs = [w.lower() for w in words[1:]]
                bad = [d for d in dofs if d not in _ROT_DOFS]
                if bad:
                    raise InputError(p, f"line {n}", f"dof {bad[0]!r} not supported (only rx ry rz)")
                cur["dofs"] = dofs
            elif key == "limits" or in_limits:
                in_limits = True
                txt = line[len("limits"):] if key == "limits" else line
                vals = txt.replace("(", " ").replace(")", " ").split()
                for k in range(0, len(vals) - 1, 2):
                    try:
                        lo, hi = float(vals[k]), float(vals[k + 1])
                    except ValueError:
                        raise InputError(p, f"line {n}", f"limits: non-numeric value in {line!r}") from None
                    if np.isnan(lo) or np.isnan(hi):
                        raise InputError(p, f"line {n}", f"limits: NaN in {line!r}")
                    cur["limits"].append((lo, hi))
            # id, bodymass, cofmass: ignored
        elif section == "hierarchy":
            if key in ("begin", "end"):
                continue
            parent = words[0]
            if parent != "root" and parent not in bones:
                raise InputError(p, f"line {n}", f"hierarchy: unknown bone {parent!r}")
            for c in words[1:]:
                if c not in bones:
                    raise InputError(p, f"line {n}", f"hierarchy: unknown bone {c!r}")
            children.setdefault(parent, []).extend(words[1:])
    if cur is not None:
        raise InputError(p, f"line {cur['line']}", "bone block without 'end'")
    if "bonedata" not in seen_sections or "hierarchy" not in seen_sections:
        missing = "bonedata" if "bonedata" not in seen_sections else "hierarchy"
        raise InputError(p, None, f"missing :{missing} section (not an ASF file?)")
    # joint order: depth first from the root, children in the order listed
    order: list[str] = []
    parents: list[int] = [-1]
    index = {"root": 0}
    stack = [("root", c) for c in reversed(children.get("root", []))]
    while stack:
        par, b = stack.pop()
        if b in index:
            raise InputError(p, f"line {hier_line}", f"hierarchy: bone {b!r} has two parents or a cycle")
        index[b] = len(order) + 1
        order.append(b)
        parents.append(index[par])
        stack.extend((b, c) for c in reversed(children.get(b, [])))
    unreached = [b.name for b in bone_list if b.name not in index]
    if unreached:
        raise InputError(p, f"line {hier_line}", f"hierarchy: bone {unreached[0]!r} is not connected to root")
    if not units["length"] > 0:
        raise InputError(p, "units", "length must be positive")
    if not 0.0254 / units["length"] > 0:  # a length unit so large that metres per unit underflow
        raise InputError(p, "units", f"length {units['length']:g} is not a usable unit")
    return Asf(p, name, units["length"], units["mass"], units["angle"] == "deg", root["order"], root["axis"],
               root["position"], root["orientation"], [bones[b] for b in order], parents)


def _amc_blocks(path: str, lines: list[str]) -> tuple[list[int], list[str], list[int], bool | None]:
    """Keep data lines: returns (frame-marker positions, data lines, original line numbers, degrees flag)."""
    degrees = None
    keep: list[str] = []
    numbers: list[int] = []
    for n, raw in enumerate(lines, start=1):
        s = raw.strip()
        if not s or s[0] == "#":
            continue
        if s[0] == ":":
            k = s.upper()
            if k.startswith(":DEG"):
                degrees = True
            elif k.startswith(":RAD"):
                degrees = False
            continue
        keep.append(s)
        numbers.append(n)
    markers = [i for i, s in enumerate(keep) if s.isdecimal()]
    return markers, keep, numbers, degrees


def read_amc(path: str | os.PathLike, asf: Asf | str | os.PathLike, fps: float = DEFAULT_FPS,
             scale: float | None = None) -> Motion:
    """Read an AMC motion (``.amc`` or ``.amc.gz``) on its ASF skeleton into a :class:`Motion` (metres, Z-up).

    ``asf``: a parsed :class:`Asf` or the path of the ``.asf`` file. ``fps``: AMC stores no rate; CMU and HDM05
    captured at 120 Hz. ``scale``: metres per file unit, default from the ASF ``length`` unit.
    ``motion.meta`` records ``scale``, ``asf`` (path), ``fps_assumed`` and ``format``.
    """
    p = os.fspath(path)
    if not isinstance(asf, Asf):
        asf = read_asf(asf)
    if not fps > 0:
        raise ValueError("fps must be positive")
    markers, keep, numbers, degrees = _amc_blocks(p, read_text(path).split("\n"))
    if degrees is None:
        degrees = asf.degrees
    if not markers:
        raise InputError(p, None, "no frames (expected a frame number line followed by bone lines)")
    if markers[0] != 0:
        raise InputError(p, f"line {numbers[0]}", f"expected a frame number, got {keep[0][:40]!r}")
    t = len(markers)
    width = markers[1] - markers[0] if t > 1 else len(keep) - markers[0]
    # layout of one frame block, from the first frame
    names_first = [keep[i].split(None, 1)[0] for i in range(1, width)]
    dof_of = {"root": asf.root_order}
    dof_of.update({b.name: b.dofs for b in asf.bones})
    for k, nm in enumerate(names_first):
        if nm not in dof_of:
            raise InputError(p, f"line {numbers[1 + k]}", f"bone {nm!r} is not in the ASF {asf.path}")
    # every frame must have the same block layout (the CMU/HDM05 writers always do)
    expected_len = width * t
    if len(keep) != expected_len or markers != list(range(0, expected_len, width)):
        bad = next((i for i, m in enumerate(markers) if m != i * width), None)
        if bad is None:
            n = numbers[markers[-1]]
            raise InputError(p, f"line {n}", f"last frame has {len(keep) - markers[-1] - 1} bone lines, "
                                             f"expected {width - 1}")
        n = numbers[markers[bad - 1]] if bad > 0 else numbers[0]
        raise InputError(p, f"line {n}", f"frame block has a different number of bone lines than frame 1 "
                                         f"({width - 1})")
    for k, nm in enumerate(names_first):
        col = keep[1 + k::width]
        heads = [s.split(None, 1)[0] for s in col]
        if heads.count(nm) != t:
            i = next(i for i, h in enumerate(heads) if h != nm)
            raise InputError(p, f"line {numbers[1 + k + i * width]}",
                             f"expected bone {nm!r} (same order as frame 1), got {heads[i]!r}")
    frame_ids = np.array([int(keep[m]) for m in markers])
    # values: one bulk conversion; check per-line counts first
    counts = np.array([len(dof_of[nm]) for nm in names_first])
    data_rows = [s for i, s in enumerate(keep) if i % width]
    got = np.fromiter((s.count(" ") + s.count("\t") for s in data_rows), dtype=np.int64, count=len(data_rows))
    # collapse runs of whitespace only when the quick count disagrees (rare)
    want = np.tile(counts, t)
    mism = np.nonzero(got != want)[0]
    if mism.size:
        for i in mism:
            nwords = len(data_rows[i].split()) - 1
            if nwords != want[i]:
                f, k = divmod(int(i), width - 1)
                raise InputError(p, f"line {numbers[1 + k + f * width]}",
                                 f"{names_first[k]}: expected {want[i]} values, got {nwords}")
    joined = " ".join(s.split(None, 1)[1] if " " in s or "\t" in s else "" for s in data_rows)
    try:
        vals = np.array(joined.split(), dtype=np.float64)
    except ValueError:
        for i, s in enumerate(data_rows):
            for w in s.split()[1:]:
                try:
                    float(w)
                except ValueError:
                    f, k = divmod(i, width - 1)
                    raise InputError(p, f"line {numbers[1 + k + f * width]}", f"non-numeric value {w!r}") from None
        raise
    total = int(counts.sum())
    vals = vals.reshape(t, total)
    if not np.isfinite(vals).all():
        f = int(np.nonzero(~np.isfinite(vals).all(1))[0][0])
        raise InputError(p, f"line {numbers[markers[f]]}", "non-finite value in this frame")

    # assemble rotations per joint (file axes, Y-up)
    s = asf.metres_per_unit() if scale is None else float(scale)
    names = asf.joint_names
    nj = len(names)
    cmat = asf.axis_matrices()
    m_rot = np.broadcast_to(np.eye(3), (t, nj, 3, 3)).copy()
    root_t = np.broadcast_to(asf.root_position, (t, 3)).copy()
    start = np.concatenate([[0], np.cumsum(counts)])
    seen = set()
    for k, nm in enumerate(names_first):
        if nm in seen:
            raise InputError(p, f"line {numbers[1 + k]}", f"bone {nm!r} appears twice in a frame")
        seen.add(nm)
        block = vals[:, start[k]:start[k + 1]]
        dofs = dof_of[nm]
        j = names.index(nm)
        rcols = [i for i, d in enumerate(dofs) if d[0] == "r"]
        if nm == "root":
            for i, d in enumerate(dofs):
                if d[0] == "t":
                    root_t[:, "xyz".index(d[1])] = block[:, i]
        if rcols:
            order = "".join(dofs[i][1] for i in rcols)
            m_rot[:, j] = Rotation.from_euler(order, block[:, rcols], degrees=degrees).as_matrix()
    rot = cmat[None] @ m_rot @ np.swapaxes(cmat, -1, -2)[None]
    a = Y_UP_TO_Z_UP
    rot = a @ rot @ a.T
    root_t = root_t @ a.T * s
    skel = asf.skeleton(s)
    meta = {"format": "amc", "scale": s, "scale_guessed": False, "asf": asf.path, "fps_assumed": True,
            "frame_numbers": (int(frame_ids[0]), int(frame_ids[-1])), "up": "y"}
    return Motion(skel, rot, root_t, float(fps), None, name=file_stem(p), source=p, meta=meta)


def _amc_stem(path: Path) -> str:
    name = path.name
    for suf in (".gz", ".amc"):
        if name.lower().endswith(suf):
            name = name[: -len(suf)]
    return name


def find_asf(amc_path: str | os.PathLike) -> Path:
    """The ASF skeleton that belongs to an AMC file (rules in the module doc); raises InputError if none."""
    amc = Path(amc_path)
    folder = amc.parent
    stem = _amc_stem(amc)
    asfs = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".asf") if folder.is_dir() else []
    for p in asfs:
        if p.stem == stem:
            return p
    if len(asfs) == 1:
        return asfs[0]
    prefixed = [p for p in asfs if stem.lower().startswith(p.stem.lower())]
    if prefixed:
        best = max(len(p.stem) for p in prefixed)
        top = [p for p in prefixed if len(p.stem) == best]
        if len(top) == 1:
            return top[0]
    if amc.is_file():
        head = read_text(amc)[:2000]
        m = re.search(r"#!OML:ASF\s+(\S+)", head)
        if m:
            named = re.split(r"[\\/]", m.group(1))[-1].lower()
            for p in asfs:
                if p.name.lower() == named:
                    return p
    found = ", ".join(p.name for p in asfs) or "none"
    raise InputError(amc, "asf", f"cannot tell which ASF skeleton belongs to this AMC (ASF files here: {found}); "
                                 "pass asf=")


def load_amc(path: str | os.PathLike, asf: Asf | str | os.PathLike | None = None, **kw) -> Motion:
    """An AMC motion with its ASF skeleton: ``asf`` when given, else the one :func:`find_asf` finds beside it."""
    p = Path(path)
    if asf is None:
        if not p.is_file():
            raise InputError(p, None, "file not found")
        asf = find_asf(p)
    return read_amc(p, asf, **kw)
