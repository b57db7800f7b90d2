"""BVH (Biovision hierarchy) reader and writer.

Reading converts at the edge to the library's conventions:

* **Axes.** BVH files are Y-up. With ``up="y"`` (default) every vector is mapped by ``A``, a +90° rotation
  about X: ``(x, y, z)_bvh -> (x, -z, y)``. BVH +Y (up) becomes +Z, BVH +Z (the usual facing) becomes -Y, and
  the frame stays right-handed (``det A = +1``). Local rotations are conjugated, ``R_z = A R_y A^T``, so forward
  kinematics in Z-up gives exactly ``A`` times the Y-up joint positions.
* **Units.** Lengths are multiplied by ``scale`` (metres per file unit). When ``scale`` is not given it is
  guessed from the rest skeleton so that the subject lands in a human size range: metres, centimetres,
  millimetres, inches or CMU units (0.0254/0.45 m, the cgspeed conversions). The scale used is recorded in
  ``motion.meta["scale"]`` (and ``meta["scale_guessed"]``).
* **Rotations.** ``CHANNELS ... Zrotation Xrotation Yrotation`` means ``R = Rz @ Rx @ Ry`` (intrinsic,
  scipy ``from_euler("ZXY", degrees=True)``). Any order and any subset of channels per joint is accepted.
* **Translations.** Root position channels give the root's position relative to its OFFSET, i.e. the root is at
  ``OFFSET + channels`` (for files whose root OFFSET is zero, as in CMU conversions, that is the channel values;
  iClone/Character Creator files put the hip height in the OFFSET). Position channels on a non-root joint
  *replace* the matching components of its OFFSET and end up in ``Motion.local_translations``.
* **End Sites** become ``Skeleton.end_sites`` (offset in the joint's frame, metres, Z-up).

The MOTION block is parsed in one vectorised call (``numpy.loadtxt``); only when that fails is the block
scanned line by line to name the offending line in the :class:`~occlu.core.errors.InputError`.
"""
from __future__ import annotations

import io
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from occlu.core.errors import InputError
from occlu.core.atomic import atomic_write
from occlu.core.units import Y_UP_TO_Z_UP
from occlu.formats.text import file_stem, read_text
from occlu.core.skeleton import Motion, Skeleton

__all__ = ["read_bvh", "write_bvh", "source_options", "guess_scale", "Y_UP_TO_Z_UP", "CMU_UNIT", "KNOWN_UNITS"]

#: +90 degrees about X: BVH/ASF Y-up vectors to our Z-up world, (x, y, z) -> (x, -z, y).
#: metres per CMU ASF length unit (mocap.cs.cmu.edu FAQ: (1/0.45) * 2.54 / 100).
CMU_UNIT = 0.0254 / 0.45
#: candidate units for the automatic scale guess, metres per file unit.
KNOWN_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": CMU_UNIT}

#: the largest magnitude accepted for an OFFSET or a channel value (file units); beyond it the file is corrupt
MAX_ABS_VALUE = 1.0e9
#: the Frame Time range accepted (seconds): 1 MHz to one frame a minute
MIN_FRAME_TIME, MAX_FRAME_TIME = 1.0e-6, 60.0

_POS = {"xposition": 0, "yposition": 1, "zposition": 2}
_ROT = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_CANON = {"xposition": "Xposition", "yposition": "Yposition", "zposition": "Zposition",
          "xrotation": "Xrotation", "yrotation": "Yrotation", "zrotation": "Zrotation"}


@dataclass
class _Joint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str] = field(default_factory=list)
    end_site: np.ndarray | None = None


# ---------------------------------------------------------------------------------------------- reading

class _Tokens:
    """Whitespace tokens of the HIERARCHY part, each with its 1-based line number."""

    def __init__(self, lines: list[str], path: str):
        self.path = path
        self.items: list[tuple[str, int]] = []
        for n, line in enumerate(lines, start=1):
            # braces may share a line with other words ("ROOT Hips {"): split them off
            for tok in line.replace("{", " { ").replace("}", " } ").split():
                self.items.append((tok, n))
        self.i = 0
        self.last_line = len(lines)

    def peek(self) -> tuple[str, int] | None:
        return self.items[self.i] if self.i < len(self.items) else None

    def next(self, what: str) -> tuple[str, int]:
        if self.i >= len(self.items):
            raise InputError(self.path, f"line {self.last_line}", f"unexpected end of HIERARCHY, expected {what}")
        tok = self.items[self.i]
        self.i += 1
        return tok

    def rest_of_line(self, line: int) -> list[str]:
        out = []
        while self.i < len(self.items) and self.items[self.i][1] == line and self.items[self.i][0] not in "{}":
            out.append(self.items[self.i][0])
            self.i += 1
        return out

    def number(self, what: str) -> float:
        tok, n = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise InputError(self.path, f"line {n}", f"{what}: non-numeric value {tok!r}") from None
        if not abs(value) <= MAX_ABS_VALUE:
            raise InputError(self.path, f"line {n}", f"{what}: {tok!r} is not a usable number")
        return value


def _parse_hierarchy(lines: list[str], path: str) -> list[_Joint]:
    tk = _Tokens(lines, path)
    first = tk.peek()
    if first is None or first[0].upper() != "HIERARCHY":
        n = 1 if first is None else first[1]
        raise InputError(path, f"line {n}", "missing HIERARCHY (not a BVH file?)")
    tk.next("HIERARCHY")
    tok = tk.next("ROOT")
    if tok[0].upper() != "ROOT":
        raise InputError(path, f"line {tok[1]}", f"expected ROOT, got {tok[0]!r}")
    joints: list[_Joint] = []
    names: set[str] = set()

    def block(name: str, parent: int, line: int, end_site: bool) -> None:
        brace, n = tk.next("'{'")
        if brace != "{":
            raise InputError(path, f"line {n}", f"expected '{{' after {name!r}, got {brace!r}")
        offset = None
        me = -1
        if not end_site:
            if name in names:
                raise InputError(path, f"line {line}", f"duplicate joint name {name!r}")
            names.add(name)
            joints.append(_Joint(name, parent, np.zeros(3)))
            me = len(joints) - 1
        while True:
            if tk.peek() is None:
                raise InputError(path, f"line {tk.last_line}",
                                 f"unbalanced braces: the HIERARCHY ends before the block of {name!r} is closed")
            tok, n = tk.next("'}'")
            key = tok.upper()
            if key == "}":
                break
            if key == "OFFSET":
                offset = np.array([tk.number("OFFSET") for _ in range(3)])
                if end_site:
                    joints[parent].end_site = offset
                else:
                    joints[me].offset = offset
            elif key == "CHANNELS":
                if end_site:
                    raise InputError(path, f"line {n}", "an End Site has no CHANNELS")
                cnt_tok, _ = tk.next("channel count")
                if not cnt_tok.isdecimal():
                    raise InputError(path, f"line {n}", f"CHANNELS: expected a count, got {cnt_tok!r}")
                words = tk.rest_of_line(n)
                if len(words) != int(cnt_tok):
                    raise InputError(path, f"line {n}",
                                     f"CHANNELS {cnt_tok} but {len(words)} channel names on the line")
                for w in words:
                    if w.lower() not in _CANON:
                        raise InputError(path, f"line {n}", f"unknown channel {w!r}")
                chans = [_CANON[w.lower()] for w in words]
                if len(set(chans)) != len(chans):
                    raise InputError(path, f"line {n}", "a channel is listed twice")
                joints[me].channels = chans
            elif key == "JOINT":
                if end_site:
                    raise InputError(path, f"line {n}", "an End Site cannot have children")
                child = " ".join(tk.rest_of_line(n))
                if not child:
                    raise InputError(path, f"line {n}", "JOINT without a name")
                block(child, me, n, False)
            elif key == "END":
                site, n2 = tk.next("Site")
                if site.upper() != "SITE" or end_site:
                    raise InputError(path, f"line {n2}", f"expected 'End Site', got 'End {site}'")
                block("End Site", me, n, True)
            elif key in ("ROOT", "MOTION", "HIERARCHY"):
                raise InputError(path, f"line {n}", f"unbalanced braces: {tok} inside the block of {name!r}")
            else:
                raise InputError(path, f"line {n}", f"unexpected {tok!r} in the block of {name!r}")
        if offset is None:
            raise InputError(path, f"line {line}", f"{name!r} has no OFFSET")

    root_name = " ".join(tk.rest_of_line(tok[1]))
    if not root_name:
        raise InputError(path, f"line {tok[1]}", "ROOT without a name")
    block(root_name, -1, tok[1], False)
    extra = tk.peek()
    if extra is not None:
        if extra[0] == "}":
            raise InputError(path, f"line {extra[1]}", "unbalanced braces: '}' without a matching '{'")
        if extra[0].upper() == "ROOT":
            raise InputError(path, f"line {extra[1]}", "more than one ROOT is not supported")
        raise InputError(path, f"line {extra[1]}", f"unexpected {extra[0]!r} after the ROOT block")
    return joints


_MOTION_RE = re.compile(r"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE | re.IGNORECASE)


def _header_value(line: str, key: str, path: str, n: int) -> str:
    if ":" not in line or line.split(":", 1)[0].strip().lower() != key.lower():
        raise InputError(path, f"line {n}", f"expected '{key}: ...', got {line.strip()[:40]!r}")
    return line.split(":", 1)[1].strip()


def _locate_bad_row(rows: list[str], first_line: int, ncols: int, path: str) -> None:
    """Slow path, only after the vectorised parse failed: raise naming the first bad line."""
    for k, row in enumerate(rows):
        words = row.split()
        if not words:
            continue
        n = first_line + k
        if len(words) != ncols:
            raise InputError(path, f"line {n}", f"expected {ncols} values, got {len(words)}")
        for w in words:
            try:
                v = float(w)
            except ValueError:
                raise InputError(path, f"line {n}", f"non-numeric value {w!r}") from None
            if not abs(v) <= MAX_ABS_VALUE:
                raise InputError(path, f"line {n}", f"value {w!r} is not a usable number")


def _parse_motion(text: str, mstart: int, path: str) -> tuple[str, int, float, int]:
    """Returns (text after the header, Frames, Frame Time, line number of the first value row)."""
    line0 = text.count("\n", 0, mstart) + 1
    rest = text[mstart:].split("\n", 3)
    if len(rest) < 3:
        raise InputError(path, f"line {line0 + len(rest)}", "truncated MOTION block: missing Frames / Frame Time")
    frames_s = _header_value(rest[1], "Frames", path, line0 + 1)
    ft_s = _header_value(rest[2], "Frame Time", path, line0 + 2)
    try:
        frames = int(frames_s)
        if frames < 0:
            raise ValueError
    except ValueError:
        raise InputError(path, f"line {line0 + 1}", f"Frames: not a count: {frames_s!r}") from None
    try:
        frame_time = float(ft_s)
    except ValueError:
        raise InputError(path, f"line {line0 + 2}", f"Frame Time: non-numeric value {ft_s!r}") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise InputError(path, f"line {line0 + 2}", f"Frame Time must be positive, got {ft_s!r}")
    if not MIN_FRAME_TIME <= frame_time <= MAX_FRAME_TIME:
        raise InputError(path, f"line {line0 + 2}", f"Frame Time {ft_s} s is outside {MIN_FRAME_TIME:g} to "
                                                    f"{MAX_FRAME_TIME:g} s")
    body = rest[3] if len(rest) > 3 else ""
    return body, frames, frame_time, line0 + 3


def _values(body: str, frames: int, ncols: int, first_line: int, path: str) -> np.ndarray:
    if ncols == 0:
        if body.strip() and frames == 0:
            raise InputError(path, f"line {first_line}", "values given but no joint has CHANNELS")
        return np.zeros((frames, 0))
    data = None
    if body.strip():
        try:
            data = np.loadtxt(io.StringIO(body), dtype=np.float64, ndmin=2, comments=None)
        except ValueError:
            data = None
        if data is None or data.shape[1] != ncols or not (np.abs(data) <= MAX_ABS_VALUE).all():
            _locate_bad_row(body.split("\n"), first_line, ncols, path)
            raise InputError(path, f"line {first_line}", "malformed MOTION data")  # not reached in practice
    else:
        data = np.zeros((0, ncols))
    if data.shape[0] != frames:
        rows = body.split("\n")
        nonempty = [k for k, r in enumerate(rows) if r.strip()]
        if data.shape[0] < frames:
            last = first_line + (nonempty[-1] + 1 if nonempty else 0)
            raise InputError(path, f"line {last}",
                             f"truncated MOTION block: Frames: {frames} but the file ends after {data.shape[0]} rows")
        extra = first_line + nonempty[frames]
        raise InputError(path, f"line {extra}",
                         f"Frames: {frames} but there are {data.shape[0]} rows of values")
    return data


def _tree_span(joints: list[_Joint]) -> float:
    """Longest path (file units) between two points of the rest skeleton, End Sites included.

    Independent of how the rest pose is oriented (iClone files bake a 180° flip of the legs into the channels),
    so it is a robust size cue: about 1.1–1.6 times the standing height for human skeletons.
    """
    n = len(joints)
    nodes = n + sum(j.end_site is not None for j in joints)
    adj: list[list[tuple[int, float]]] = [[] for _ in range(nodes)]
    k = n
    for i, j in enumerate(joints):
        if j.parent >= 0:
            w = float(np.linalg.norm(j.offset))
            adj[i].append((j.parent, w))
            adj[j.parent].append((i, w))
        if j.end_site is not None:
            w = float(np.linalg.norm(j.end_site))
            adj[i].append((k, w))
            adj[k].append((i, w))
            k += 1

    def farthest(src: int) -> tuple[int, float]:
        dist = {src: 0.0}
        stack = [src]
        while stack:
            u = stack.pop()
            for v, w in adj[u]:
                if v not in dist:
                    dist[v] = dist[u] + w
                    stack.append(v)
        far = max(dist, key=dist.get)
        return far, dist[far]

    a, _ = farthest(0)
    _, d = farthest(a)
    return d


#: typical tree span of a human skeleton in metres (measured here: CMU cgspeed 2.2-2.35, CC iClone 2.57, DAZ 2.36).
_TYPICAL_SPAN_M = 2.4


def guess_scale(span_in_file_units: float) -> tuple[float, str]:
    """Pick the unit (metres per file unit, name) that brings a skeleton span closest to a human one."""
    if not span_in_file_units > 0:
        return 1.0, "m"
    best = min(KNOWN_UNITS.items(), key=lambda kv: abs(np.log(span_in_file_units * kv[1] / _TYPICAL_SPAN_M)))
    return best[1], best[0]


def read_bvh(path: str | os.PathLike, scale: float | None = None, up: str = "y") -> Motion:
    """Read a BVH (or ``.bvh.gz``) file into a :class:`Motion` in metres, Z-up.

    ``scale``: metres per file unit; ``None`` guesses it (see :func:`guess_scale`). ``up``: the file's up axis,
    ``"y"`` (BVH convention; converted to Z-up) or ``"z"`` (kept as is).
    ``motion.meta`` records ``scale``, ``scale_guessed``, ``unit``, ``up``, ``channels`` (per joint name, the
    file's channel list), ``frame_time`` and ``format``.
    """
    path_s = os.fspath(path)
    if up not in ("y", "z"):
        raise ValueError("up must be 'y' or 'z'")
    text = read_text(path)
    m = _MOTION_RE.search(text)
    head = text[: m.start()] if m else text
    try:
        joints = _parse_hierarchy(head.split("\n"), path_s)
    except RecursionError:
        raise InputError(path_s, "HIERARCHY", "joints nested too deeply") from None
    if m is None:
        nlines = text.count("\n") + 1
        raise InputError(path_s, f"line {nlines}", "truncated file: no MOTION block after the HIERARCHY")
    body, frames, frame_time, first_line = _parse_motion(text, m.start(), path_s)
    ncols = sum(len(j.channels) for j in joints)
    data = _values(body, frames, ncols, first_line, path_s)

    if scale is None:
        scale, unit = guess_scale(_tree_span(joints))
        guessed = True
    else:
        scale, unit, guessed = float(scale), "given", False
    a = Y_UP_TO_Z_UP if up == "y" else np.eye(3)

    t, nj = frames, len(joints)
    rot = np.empty((t, nj, 3, 3))
    root_t = np.empty((t, 3))
    local_t = None
    col = 0
    for i, j in enumerate(joints):
        cols = range(col, col + len(j.channels))
        col += len(j.channels)
        order = "".join(_ROT[c.lower()] for c in j.channels if c.lower() in _ROT)
        rcols = [c for c, ch in zip(cols, j.channels) if ch.lower() in _ROT]
        if order:
            rot[:, i] = Rotation.from_euler(order, data[:, rcols], degrees=True).as_matrix() if t else rot[:, i]
        else:
            rot[:, i] = np.eye(3)
        pcols = [(c, _POS[ch.lower()]) for c, ch in zip(cols, j.channels) if ch.lower() in _POS]
        if i == 0:
            root_t[:] = j.offset
            for c, axis in pcols:
                root_t[:, axis] += data[:, c]
        elif pcols:
            if local_t is None:
                local_t = np.broadcast_to(np.array([jj.offset for jj in joints]), (t, nj, 3)).copy()
            for c, axis in pcols:
                local_t[:, i, axis] = data[:, c]

    offsets = np.array([j.offset for j in joints]) @ a.T * scale
    ends = {i: (j.end_site @ a.T) * scale for i, j in enumerate(joints) if j.end_site is not None}
    skel = Skeleton([j.name for j in joints], np.array([j.parent for j in joints]), offsets, None, ends)
    rot = a @ rot @ a.T
    root_t = root_t @ a.T * scale
    if local_t is not None:
        local_t = local_t @ a.T * scale
    meta = {"format": "bvh", "scale": scale, "scale_guessed": guessed, "unit": unit, "up": up,
            "frame_time": frame_time, "channels": {j.name: list(j.channels) for j in joints}}
    return Motion(skel, rot, root_t, 1.0 / frame_time, local_t, name=file_stem(path_s), source=path_s, meta=meta)


# ---------------------------------------------------------------------------------------------- writing

def _position_joints(motion: Motion, position_channels) -> list[int]:
    """Non-root joints that get position channels: those named in ``position_channels``, and those whose local
    translation ever differs from the rest offset."""
    sk = motion.skeleton
    if motion.local_translations is None:
        return []
    named = set(position_channels or ())
    out = []
    for j in range(1, sk.num_joints):
        moved = not np.allclose(motion.local_translations[:, j], sk.offsets[j], rtol=0.0, atol=1e-12)
        if sk.names[j] in named or moved:
            out.append(j)
    return out


def source_options(motion: Motion) -> dict:
    """Writer options that reproduce the BVH file ``motion`` was read from: its unit (``scale``) and the joints that
    had position channels. ``write_bvh(path, m, **source_options(m))`` round-trips a file."""
    meta = motion.meta if isinstance(motion.meta, dict) else {}
    channels = meta.get("channels", {})
    return {"scale": float(meta.get("scale", 1.0)),
            "position_channels": [n for n, ch in channels.items() if any(c.lower() in _POS for c in ch)]}


def write_bvh(path: str | os.PathLike, motion: Motion, channel_order: str = "ZXY", up: str = "y",
              scale: float = 1.0, decimals: int = 6, position_channels: Sequence[str] = ()) -> None:
    """Write ``motion`` as BVH: ROOT/JOINT/End Site, root ``Xposition Yposition Zposition`` + 3 rotations, other
    joints 3 rotations in ``channel_order`` (plus ``X/Y/Zposition`` where the motion has local translations),
    ``Frame Time`` with 8 decimals.

    ``up="y"`` converts our Z-up back to BVH Y-up; ``scale`` is metres per written unit (1 = metres; a file's own
    unit: :func:`source_options`); ``position_channels``: non-root joints that get position channels even where
    they never move off their rest offset. The file is written to a temporary name and renamed when complete.
    Joint names must not contain whitespace or braces.
    """
    order = channel_order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"channel_order must be a permutation of XYZ, got {channel_order!r}")
    if up not in ("y", "z"):
        raise ValueError("up must be 'y' or 'z'")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be positive, got {scale}")
    sk = motion.skeleton
    for n in sk.names:
        if not n or any(ch.isspace() or ch in "{}" for ch in n):
            raise ValueError(f"joint name {n!r} cannot be written to BVH")
    a = Y_UP_TO_Z_UP.T if up == "y" else np.eye(3)  # our Z-up -> file axes
    inv = 1.0 / scale
    rest = sk.rest_rotations
    rot = motion.rotations
    if rest is not None and not np.allclose(rest, np.eye(3)):
        rot = rest[None] @ rot  # BVH has no rest rotations: fold them into the channels
    rot_f = a @ rot @ a.T
    t, nj = rot.shape[:2]
    pos_joints = _position_joints(motion, position_channels)
    rot_names = [f"{c}rotation" for c in order]
    cols: list[np.ndarray] = []
    offsets_f = sk.offsets @ a.T * inv
    root_off = offsets_f[0]
    cols.append(motion.root_translation @ a.T * inv - root_off)
    chans: dict[int, list[str]] = {}
    for j in range(nj):
        c = []
        if j == 0 or j in pos_joints:
            c += ["Xposition", "Yposition", "Zposition"]
            if j != 0:
                cols.append(motion.local_translations[:, j] @ a.T * inv)
        c += rot_names
        chans[j] = c
        with warnings.catch_warnings():  # at gimbal lock any split of the angles gives the same matrix
            warnings.filterwarnings("ignore", message="Gimbal lock detected")
            cols.append(Rotation.from_matrix(rot_f[:, j].reshape(-1, 3, 3)).as_euler(order, degrees=True)
                        if t else np.zeros((0, 3)))
    values = np.concatenate(cols, axis=1) if cols else np.zeros((t, 0))
    ends = {j: v @ a.T * inv for j, v in sk.end_sites.items()}

    out = io.StringIO()
    out.write("HIERARCHY\n")
    children = [[] for _ in range(nj)]
    for j in range(1, nj):
        children[int(sk.parents[j])].append(j)
    fmt = f"{{:.{decimals}f}}"

    def vec(v) -> str:
        return " ".join(fmt.format(float(x) + 0.0) for x in v)

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        out.write(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {sk.names[j]}\n{ind}{{\n")
        out.write(f"{ind}\tOFFSET {vec(offsets_f[j])}\n")
        out.write(f"{ind}\tCHANNELS {len(chans[j])} {' '.join(chans[j])}\n")
        for c in children[j]:
            emit(c, depth + 1)
        if j in ends:
            out.write(f"{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {vec(ends[j])}\n{ind}\t}}\n")
        out.write(f"{ind}}}\n")

    emit(0, 0)
    out.write(f"MOTION\nFrames: {t}\nFrame Time: {1.0 / motion.fps:.8f}\n")
    if t:
        values = np.where(np.abs(values) < 0.5 * 10.0 ** (-decimals), 0.0, values)  # no "-0.000000"
        np.savetxt(out, values, fmt=f"%.{decimals}f", delimiter=" ")
    with atomic_write(path) as fh:
        fh.write(out.getvalue())
