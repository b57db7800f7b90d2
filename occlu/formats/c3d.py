"""C3D markers (ezc3d): the reader and the writers.

Checking (:func:`inspect_c3d`, run by the reader before ezc3d sees the file): ezc3d trusts every count and offset
of a file, and a few flipped bytes can make it read out of bounds and kill the process (SIGSEGV). So the 512-byte
header and the parameter section are parsed here first, with plain Python/numpy, and checked against the file's
real size: the parameter block and processor type (84 Intel, 85 DEC; 86 MIPS is refused), every group/parameter
entry (name length, group id, type -1/1/2/4, 0-7 dimensions, data and description inside the file, the offset to
the next entry equal to the entry's size), the values ezc3d indexes without checking (POINT:USED/FRAMES/RATE/SCALE,
ANALOG:USED/RATE/GEN_SCALE, ANALOG:SCALE/OFFSET for every channel, the ROTATION group) present, numeric and finite,
and ``(data_start - 1) * 512 + frames * (points * 4 + analog samples) * word`` within the file. Anything
inconsistent is an :class:`InputError` naming the field (``header:data_start``, ``POINT:USED``, ...).

Reading:
Only labelled physical markers are kept: points listed in POINT:ANGLES/FORCES/MOMENTS/POWERS/SCALARS/REACTIONS,
Plug-in-Gait model outputs (segment frames such as PELO/LFEA, CentreOfMass*) and unlabelled ``*N`` points are
skipped. A sample is missing when a coordinate is NaN, its residual is negative, it is exactly (0, 0, 0)
(Qualisys and some exporters), or a coordinate is infinite or farther than :data:`MAX_COORD_M` from the origin
(corrupt data). ezc3d never rescales: POINT:UNITS is applied here. Files with a Y-up world (by
POINT:Y_SCREEN, or, without it, by the spread of marker heights) are rotated to Z-up.

Writing (:func:`write_c3d`): input in the library's convention (metres, Z-up, NaN = missing); the file gets the
requested units (``POINT:UNITS``, millimetres by default), missing samples as NaN coordinates with residual -1 (what
C3D readers treat as "no data"), labels = marker names, ``POINT:RATE`` = the frame rate, and the up axis recorded in
``POINT:X_SCREEN`` / ``POINT:Y_SCREEN``. :func:`write_c3d_patched` copies an existing C3D (every parameter, analog
data, unrelated points) and replaces only given samples. Files are written to a temporary name beside the target and
renamed when complete.
"""
from __future__ import annotations

import mmap
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from occlu.core.atomic import atomic_path
from occlu.core.errors import InputError
from occlu.core.capture import Capture, detect_up_axis, finish
from occlu.core.units import from_z_up, unit_name, unit_scale
from occlu.core.marker_names import normalise_labels, strip_prefix

NON_MARKER_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
# Plug-in-Gait segment frames: a 3-letter segment code + Origin/Anterior/Lateral/Proximal.
_PIG_SEGMENTS = ("HED", "TRX", "PEL", "CSP", "LCL", "RCL", "LFE", "RFE", "LTI", "RTI", "LFO", "RFO", "LTO", "RTO",
                 "LHU", "RHU", "LRA", "RRA", "LHN", "RHN")
_PIG_VIRTUAL = re.compile(r"^(%s)[OALP]$" % "|".join(_PIG_SEGMENTS))
_UNLABELLED = re.compile(r"^\*\d+$")
#: a coordinate farther than this from the origin (metres) is not a measurement: the sample counts as missing
MAX_COORD_M = 1.0e4


def implausible(xyz: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(T, M) True where a sample (T, M, 3) in file units (``scale`` metres each) has a non-finite coordinate or one
    beyond :data:`MAX_COORD_M` -- corrupt data that would overflow the solver's arithmetic (SVD, Kabsch)."""
    with np.errstate(invalid="ignore", over="ignore"):
        return ~np.isfinite(xyz).all(axis=-1) | (np.abs(xyz) * scale > MAX_COORD_M).any(axis=-1)


def is_marker_label(label: str, non_marker: set[str] | frozenset = frozenset()) -> bool:
    """False for unlabelled ``*N`` points, model outputs and Plug-in-Gait virtual points."""
    raw = label.strip()
    name = strip_prefix(raw)
    if not name or _UNLABELLED.match(name):
        return False
    if raw in non_marker or name in non_marker:
        return False
    if _PIG_VIRTUAL.match(name) or name.startswith("CentreOfMass") or name.startswith("CenterOfMass"):
        return False
    return True


def _param(group: dict, name: str):
    entry = group.get(name)
    if not isinstance(entry, dict):
        return None
    return entry.get("value")


def _texts(group: dict, name: str) -> list[str]:
    """A text parameter's values; [] when it is absent or stored as numbers."""
    val = _param(group, name)
    return [str(v) for v in val] if isinstance(val, list) else []


def _labels(point: dict) -> list[str]:
    labels = _texts(point, "LABELS")
    k = 2
    while f"LABELS{k}" in point:  # more than 255 points continue in LABELS2, LABELS3, ...
        labels += _texts(point, f"LABELS{k}")
        k += 1
    return [lab.strip() for lab in labels]


def _screen_up(point: dict) -> str | None:
    val = _texts(point, "Y_SCREEN")
    if not val:
        return None
    axis = val[0].strip().upper().lstrip("+-")
    return axis if axis in ("Y", "Z") else None


#: processor type byte of the parameter section -> name; 86 (MIPS/SGI, big-endian) is refused: ezc3d cannot read it
PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
_PARAM_TYPES = {-1: 1, 1: 1, 2: 2, 4: 4}  # C3D parameter type -> bytes per element (-1 = char)
#: the most analog samples per point frame / point frame rate accepted (real systems: <= 100 and <= 10 kHz)
MAX_ANALOG_PER_FRAME = 65535
MAX_RATE_HZ = 1.0e6


@dataclass
class C3DParameter:
    """One parameter as stored: ``type`` -1 char, 1 byte, 2 int16, 4 float; ``dims`` as in the file (a scalar has
    ``(1,)``); ``offset`` where its data start in the file, ``entry`` where its entry (name length byte) starts."""

    group: str
    name: str
    type: int
    dims: tuple[int, ...]
    offset: int
    processor: int
    entry: int = 0

    @property
    def count(self) -> int:
        return int(np.prod(self.dims, dtype=np.int64)) if self.dims else 0

    @property
    def field(self) -> str:
        return f"{self.group}:{self.name}"

    def numbers(self, data: bytes) -> np.ndarray:
        """The values as float64 (byte and int16 signed, floats in the file's processor format)."""
        n = self.count
        raw = data[self.offset:self.offset + n * _PARAM_TYPES[self.type]]
        if self.type == 1:
            return np.frombuffer(raw, dtype=np.int8).astype(np.float64)
        if self.type == 2:
            return np.frombuffer(raw, dtype="<i2").astype(np.float64)
        return _floats(raw, self.processor)


def _floats(raw: bytes, processor: int) -> np.ndarray:
    """4-byte floats of a C3D file: IEEE little-endian (Intel) or VAX/DEC F (as ezc3d converts it)."""
    b = np.frombuffer(raw, dtype=np.uint8).reshape(-1, 4)
    if processor == 85:  # DEC: swap the 16-bit words and take one off the exponent byte (unless it is zero)
        b = b[:, [2, 3, 0, 1]].copy()
        b[:, 3] = np.where(b[:, 3] != 0, b[:, 3] - 1, 0)
    return np.ascontiguousarray(b).view("<f4").ravel().astype(np.float64)


@dataclass
class C3DLayout:
    """What :func:`inspect_c3d` found: the header, the parameters and the sizes ezc3d will use."""

    size: int
    parameter_block: int
    processor: int
    header: dict
    parameters: dict  # group name -> {parameter name -> C3DParameter}
    points: int = 0
    frames: int = 0
    analog_channels: int = 0
    analog_per_frame: int = 0
    float_data: bool = True
    data_start: int = 0


def _i8(byte: int) -> int:
    return byte - 256 if byte > 127 else byte


def _entry_name(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("latin-1")


def _parse_parameters(p: Path, data: bytes, start: int, processor: int) -> dict:
    """Walk the group/parameter list from ``start``; every length, count and offset is checked against the file."""
    size = len(data)
    groups: dict[int, str] = {}
    entries: list[tuple[int, str, int, tuple, int, int]] = []  # group id, name, type, dims, data offset, entry
    pos = start
    while True:
        where = f"parameters (byte {pos})"
        if pos + 2 > size:
            raise InputError(p, where, "the parameter list runs past the end of the file")
        nchar = _i8(data[pos])
        if nchar == 0:
            break
        gid = _i8(data[pos + 1])
        if gid == 0:
            raise InputError(p, where, "group id 0 (must be negative for a group, positive for a parameter)")
        n = abs(nchar)
        op = pos + 2 + n  # the offset-to-next word
        if op + 2 > size:
            raise InputError(p, where, "an entry name runs past the end of the file")
        name = _entry_name(data[pos + 2:op])
        offset = int.from_bytes(data[op:op + 2], "little")
        if gid < 0:
            label = f"group {name!r}"
            q = op + 2
            if q + 1 > size:
                raise InputError(p, label, "the group runs past the end of the file")
            desc = _i8(data[q])
            end = q + 1 + max(desc, 0)
            if gid in groups and groups[gid] != name:
                raise InputError(p, label, f"group id {-gid} is used twice ({groups[gid]!r} and {name!r})")
            groups[gid] = name
        else:
            label = f"{groups.get(-gid, f'group {gid}')}:{name}"
            q = op + 2
            if q + 2 > size:
                raise InputError(p, label, "the parameter runs past the end of the file")
            ptype = _i8(data[q])
            if ptype not in _PARAM_TYPES:
                raise InputError(p, label, f"data type {ptype} is not -1 (char), 1 (byte), 2 (int16) or 4 (float)")
            ndim = _i8(data[q + 1])
            if not 0 <= ndim <= 7:
                raise InputError(p, label, f"{ndim} dimensions (a parameter has 0 to 7)")
            if q + 2 + ndim > size:
                raise InputError(p, label, "the dimensions run past the end of the file")
            dims = tuple(data[q + 2:q + 2 + ndim])
            if ndim == 0:
                if ptype == -1:
                    raise InputError(p, label, "a text parameter without dimensions")
                dims = (1,)
            doff = q + 2 + ndim
            nbytes = int(np.prod(dims, dtype=np.int64)) * _PARAM_TYPES[ptype]
            if doff + nbytes + 1 > size:
                raise InputError(p, label, f"{nbytes} bytes of data (dimensions {list(dims)}) run past the end "
                                           f"of the file")
            desc = _i8(data[doff + nbytes])
            end = doff + nbytes + 1 + max(desc, 0)
            entries.append((gid, name, ptype, dims, doff, pos))
        if desc < 0:
            raise InputError(p, label, f"negative description length ({desc})")
        if end > size:
            raise InputError(p, label, "the description runs past the end of the file")
        if offset == 0:
            break
        if op + offset != end:
            raise InputError(p, label, f"offset to the next entry ({offset} bytes) does not match the entry's "
                                       f"size ({end - op} bytes)")
        pos = end
    # as ezc3d resolves names: the first group of a name wins, a parameter defined twice keeps its last definition
    out: dict[str, dict[str, C3DParameter]] = {}
    first_id: dict[str, int] = {}
    for gid, name in sorted(groups.items(), key=lambda kv: -kv[0]):
        first_id.setdefault(name, gid)
    for gname, gid in first_id.items():
        out[gname] = {name: C3DParameter(gname, name, ptype, dims, doff, processor, start)
                      for g, name, ptype, dims, doff, start in entries if g == -gid}
    return out


def _number(p: Path, data: bytes, params: dict, group: str, name: str, default: float) -> float:
    """The first value of a numeric parameter ezc3d reads (``values[0]``); InputError if it is text, empty or not
    finite. ``default`` when the parameter is absent (ezc3d's own default)."""
    prm = params.get(group, {}).get(name)
    if prm is None:
        return default
    if prm.type == -1:
        raise InputError(p, prm.field, "must be a number, the file stores text")
    if prm.count == 0:
        raise InputError(p, prm.field, "is empty (dimensions contain 0)")
    value = float(prm.numbers(data)[0])
    if not np.isfinite(value):
        raise InputError(p, prm.field, f"not a finite number ({value})")
    return value


def _numbers(data: bytes, params: dict, group: str, name: str) -> list[float]:
    """A numeric parameter continued over NAME, NAME2, NAME3, ... (as ezc3d joins ANALOG:SCALE/OFFSET)."""
    out: list[float] = []
    grp = params.get(group, {})
    key, k = name, 2
    while key in grp:
        if grp[key].type != -1:
            out.extend(grp[key].numbers(data).tolist())
        key, k = f"{name}{k}", k + 1
    return out


def inspect_c3d(path: str | os.PathLike, data: bytes | None = None) -> C3DLayout:
    """Read and check a C3D file's header and parameter section without ezc3d (which trusts them and can crash on
    a corrupt file). Every count and offset is checked against the file's size; an inconsistency raises
    :class:`InputError` naming the field (``header:data_start``, ``POINT:USED``, ...)."""
    p = Path(path)
    if data is not None:
        return _inspect(p, data)
    try:
        with open(p, "rb") as fh:
            if os.fstat(fh.fileno()).st_size < 512:
                return _inspect(p, fh.read())
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as view:
                return _inspect(p, view)
    except IsADirectoryError:
        raise InputError(p, None, "is a directory, not a C3D file") from None
    except OSError as err:
        raise InputError(p, None, f"cannot read: {err.strerror or err}") from None


def _inspect(p: Path, data) -> C3DLayout:
    size = len(data)
    if size < 512:
        raise InputError(p, "header", f"{size} bytes, shorter than the 512-byte C3D header")
    if data[0] == 0:
        raise InputError(p, "header:parameter_block", "first byte is 0 (files with leading zero padding are not "
                                                      "supported)")
    if data[1] != 0x50:
        raise InputError(p, "header", f"not a C3D file (byte 2 is 0x{data[1]:02X}, expected 0x50)")
    pblock = data[0]
    if pblock < 2:
        raise InputError(p, "header:parameter_block", "the parameter section must start after the header (block "
                                                      f"2 or later), got {pblock}")
    pstart = (pblock - 1) * 512
    if pstart + 4 > size:
        raise InputError(p, "header:parameter_block", f"block {pblock} starts at byte {pstart}, beyond the end of "
                                                      f"the file ({size} bytes)")
    processor = data[pstart + 3]
    if processor not in PROCESSORS:
        raise InputError(p, "parameters:processor_type", f"{processor} is not 84 (Intel), 85 (DEC) or 86 (MIPS)")
    if processor == 86:
        raise InputError(p, "parameters:processor_type", "86 (MIPS/SGI, big-endian) files are not supported")
    nblocks = data[pstart + 2]
    if pstart + nblocks * 512 > size:
        raise InputError(p, "parameters:blocks", f"{nblocks} parameter blocks from block {pblock} run past the end "
                                                 f"of the file ({size} bytes)")
    w = np.frombuffer(data[:24], dtype="<u2").astype(np.int64)
    hdr = {"points": int(w[1]), "analog_samples": int(w[2]), "first_frame": int(w[3]), "last_frame": int(w[4]),
           "max_gap": int(w[5]), "scale_factor": float(_floats(data[12:16], processor)[0]),
           "data_start": int(w[8]), "analog_per_frame": int(w[9]),
           "frame_rate": float(_floats(data[20:24], processor)[0])}
    if not np.isfinite(hdr["scale_factor"]):
        raise InputError(p, "header:scale_factor", f"not a finite number ({hdr['scale_factor']})")
    rate = hdr["frame_rate"]
    if not (np.isfinite(rate) and 0 <= rate <= MAX_RATE_HZ):
        raise InputError(p, "header:frame_rate", f"{rate} is not a frame rate (0 to {MAX_RATE_HZ:g} Hz)")
    ds = hdr["data_start"]
    if ds <= pblock:
        raise InputError(p, "header:data_start", f"block {ds} is not after the parameter section (block {pblock})")
    if (ds - 1) * 512 > size:
        raise InputError(p, "header:data_start", f"block {ds} starts at byte {(ds - 1) * 512}, beyond the end of the "
                                                 f"file ({size} bytes)")
    params = _parse_parameters(p, data, pstart + 4, processor)

    def num(group, name, default):
        return _number(p, data, params, group, name, default)

    for group, name in (("POINT", "LABELS"), ("POINT", "DESCRIPTIONS"), ("POINT", "UNITS"), ("ANALOG", "LABELS")):
        prm = params.get(group, {}).get(name)
        if prm is not None and prm.type != -1:
            raise InputError(p, prm.field, "must be text, the file stores numbers")
        if prm is not None and len(prm.dims) > 2:
            raise InputError(p, prm.field, f"{len(prm.dims)} dimensions (text lists have at most 2)")

    # the sizes as ezc3d derives them: parameters win over the header
    points = num("POINT", "USED", 0)
    if points < 0:
        raise InputError(p, "POINT:USED", f"negative number of points ({points:g})")
    points = int(points)
    frames_param = int(num("POINT", "FRAMES", 0))
    if frames_param < 0:
        frames_param &= 0xFFFF  # ezc3d reads a negative int16 as unsigned (files with 32768..65535 frames)
    analog_used = num("ANALOG", "USED", 0)
    if analog_used < 0:
        raise InputError(p, "ANALOG:USED", f"negative number of analog channels ({analog_used:g})")
    analog_used = int(analog_used)
    point_rate = num("POINT", "RATE", 0.0)
    if not 0 <= point_rate <= MAX_RATE_HZ:
        raise InputError(p, "POINT:RATE", f"{point_rate:g} is not a frame rate (0 to {MAX_RATE_HZ:g} Hz)")
    analog_rate = num("ANALOG", "RATE", 0.0)
    if not 0 <= analog_rate <= MAX_RATE_HZ * MAX_ANALOG_PER_FRAME:
        raise InputError(p, "ANALOG:RATE", f"{analog_rate:g} is not a sampling rate")
    num("ANALOG", "GEN_SCALE", 1.0)
    if points:
        num("POINT", "SCALE", -1.0)
    data_start = int(num("POINT", "DATA_START", ds)) & 0xFFFF  # int16 on file; ezc3d reads the header's
    if data_start != ds:
        raise InputError(p, "POINT:DATA_START", f"block {data_start}, but the header says block {ds}")

    first, last = hdr["first_frame"], hdr["last_frame"]
    if first:
        first -= 1
        if last:
            last -= 1
    if frames_param:
        frames = frames_param
    else:
        frames = last - first + 1
        if frames < 0:
            raise InputError(p, "header:last_frame", f"last frame {hdr['last_frame']} is before the first frame "
                                                     f"{hdr['first_frame']}")
    # analog samples per point frame: ezc3d takes ANALOG:RATE / POINT:RATE when they disagree with the header
    per_frame = hdr["analog_per_frame"]
    ratio_rate = point_rate
    if point_rate == 0 and points and int(rate * 1e4) != 0:
        ratio_rate = rate
    if int(ratio_rate) != 0:
        ratio = analog_rate / ratio_rate
        if int(ratio) != per_frame and not (per_frame == 1 and "SHADOW" in params):
            if ratio > MAX_ANALOG_PER_FRAME:
                raise InputError(p, "ANALOG:RATE", f"{analog_rate:g} Hz is {ratio:g} samples per point frame")
            per_frame = int(ratio)
    channels = analog_used if per_frame else 0
    if analog_used:  # ezc3d indexes these per channel without checking (only SHADOW files may leave them empty)
        for name in ("SCALE", "OFFSET"):
            have = len(_numbers(data, params, "ANALOG", name))
            if have < analog_used and not (have == 0 and "SHADOW" in params):
                raise InputError(p, f"ANALOG:{name}", f"{have} values for {analog_used} analog channels "
                                                      "(ANALOG:USED)")

    float_data = hdr["scale_factor"] < 0
    word = 4 if float_data else 2
    point_bytes = points * 4 * word
    analog_bytes = per_frame * channels * word
    frame_bytes = point_bytes + analog_bytes
    begin = (ds - 1) * 512
    room = size - begin
    if not (points or channels):
        frames = 0
    if frames and point_bytes > room:
        raise InputError(p, "POINT:USED", f"{points} points need {point_bytes} bytes per frame; the file has "
                                          f"{room} bytes of data from block {ds}")
    samples = max(per_frame, hdr["analog_per_frame"])  # one frame must fit by the header's count as well
    if frames and analog_used * samples * word > room:
        raise InputError(p, "ANALOG:USED", f"{analog_used} analog channels x {samples} samples need "
                                           f"{analog_used * samples * word} bytes per frame; the file has {room} "
                                           f"bytes of data from block {ds}")
    if frames * frame_bytes > room:
        field = "POINT:FRAMES" if frames_param else "header:last_frame"
        raise InputError(p, field, f"{frames} frames x {frame_bytes} bytes ({points} points, {channels} analog "
                                   f"channels x {per_frame} samples) need {frames * frame_bytes} bytes; the file has "
                                   f"{room} bytes of data from block {ds} (truncated or corrupt)")
    if "ROTATION" in params:
        _check_rotations(p, data, params, frames, rate if point_rate == 0 else point_rate, size)
    return C3DLayout(size, pblock, processor, hdr, params, points, frames, channels, per_frame, float_data, ds)


def _check_rotations(p: Path, data: bytes, params: dict, frames: int, point_rate: float, size: int) -> None:
    """The ROTATION group (ezc3d's 4x4 rotation data): its sizes must be present and fit in the file."""
    grp = params["ROTATION"]
    for name in ("USED", "DATA_START"):
        if name not in grp:
            raise InputError(p, f"ROTATION:{name}", "missing")
    used = _number(p, data, params, "ROTATION", "USED", 0)
    start = _number(p, data, params, "ROTATION", "DATA_START", 0)
    if "RATIO" in grp:
        ratio = _number(p, data, params, "ROTATION", "RATIO", 0)
    elif "RATE" in grp:
        if not point_rate > 0:
            raise InputError(p, "ROTATION:RATE", "needs a point frame rate")
        ratio = _number(p, data, params, "ROTATION", "RATE", 0) / point_rate
    else:
        raise InputError(p, "ROTATION:RATIO", "missing (and no ROTATION:RATE)")
    if used < 0 or ratio < 0 or start < 1:
        raise InputError(p, "ROTATION", f"USED {used:g}, RATIO {ratio:g}, DATA_START {start:g} are not valid")
    need = (int(start) - 1) * 512 + frames * int(ratio) * int(used) * 17 * 4
    if need > size:
        raise InputError(p, "ROTATION:DATA_START", f"the rotation data need {need} bytes; the file has {size}")


# ---------------------------------------------------------------------------------------------- reading

def read_c3d(path: str | os.PathLike, up_axis: str | None = None) -> Capture:
    """Read the labelled markers of a C3D file into a :class:`Capture` (metres, Z-up, NaN where missing)."""
    import ezc3d

    p = Path(path)
    inspect_c3d(p)  # a corrupt header or parameter section can crash ezc3d: refuse it first
    try:
        c = ezc3d.c3d(str(p))
    except Exception as err:  # ezc3d raises RuntimeError/IOError with C++ messages
        raise InputError(p, None, f"not a readable C3D file ({str(err).splitlines()[0] if str(err) else 'error'})") \
            from None
    point = c["parameters"].get("POINT", {})
    pts = np.asarray(c["data"]["points"], dtype=np.float64)  # (4, M, F)
    if pts.ndim != 3 or pts.shape[1] == 0 or pts.shape[2] == 0:
        raise InputError(p, "POINT", "no 3D points in file")
    n_points = pts.shape[1]
    labels = _labels(point)
    if len(labels) < n_points:
        labels += [f"*{i}" for i in range(len(labels), n_points)]
    labels = labels[:n_points]

    non_marker: set[str] = set()
    for grp in NON_MARKER_GROUPS:
        non_marker |= {v.strip() for v in _texts(point, grp)}
    keep = np.array([is_marker_label(lab, non_marker) for lab in labels], dtype=bool)
    if not keep.any():
        raise InputError(p, "POINT:LABELS", "no labelled markers (only model outputs or unlabelled points)")

    units = _texts(point, "UNITS")
    units = units[0].strip() if units else "mm"
    scale = unit_scale(units, p, "POINT:UNITS")

    xyz = pts[:3, keep, :].transpose(2, 1, 0)  # (F, M, 3)
    residuals = c["data"].get("meta_points", {}).get("residuals")
    missing = np.isnan(xyz).any(axis=-1) | np.all(xyz == 0.0, axis=-1) | implausible(xyz, scale)
    if residuals is not None and np.size(residuals):
        missing |= np.asarray(residuals)[0, keep, :].T < 0

    fps = float(c["header"]["points"]["frame_rate"])
    if not (np.isfinite(fps) and fps > 0):
        rate = _param(point, "RATE")
        rate = np.ravel(rate) if isinstance(rate, np.ndarray) else []
        fps = float(rate[0]) if len(rate) else 0.0
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(p, "POINT:RATE", "frame rate missing or not positive")

    if up_axis is None:
        up = _screen_up(point)
        if up is None:
            tmp = xyz.copy()
            tmp[missing] = np.nan
            up = detect_up_axis(tmp, default="Z")
    else:
        up = up_axis.upper()
    pos, vis = finish(xyz, missing, scale, up)
    kept = [lab for lab, k in zip(labels, keep) if k]
    return Capture(marker_names=normalise_labels(kept), positions=pos, visible=vis, fps=fps, source=str(p),
                   labels=kept, units=units, up_axis=up)


# ---------------------------------------------------------------------------------------------- writing

def _screen_axes(up_axis: str) -> tuple[str, str]:
    """POINT:X_SCREEN / Y_SCREEN for a file whose up axis is ``up_axis``."""
    up = (up_axis or "Z").upper().lstrip("+")
    return "+X", ("-Y" if up == "-Y" else "+" + up[-1])


def _ezc3d_write(c, path) -> None:
    """``c.write(path)`` without ezc3d's leak: its ``import_numpy_data`` (1.7.2) asks for the camera masks as
    doubles, and the double copy it makes of the bool masks its writer passes is never released (pyomeca/ezc3d
    PR 404), 56 bytes a point a frame, so exporting many sequences grew without bound. Passing the masks as doubles
    already makes no copy (the same bytes are written); a version without the method is left as it is."""
    from ezc3d import ezc3d as swig

    cls = getattr(swig, "c3d", None)
    original = getattr(cls, "import_numpy_data", None)
    if original is None:
        c.write(path)
        return

    def import_numpy_data(self, *args):
        args = list(args)
        if len(args) >= 3 and isinstance(args[2], np.ndarray):
            args[2] = np.ascontiguousarray(args[2], dtype=np.float64)
        return original(self, *args)

    cls.import_numpy_data = import_numpy_data
    try:
        c.write(path)
    finally:
        cls.import_numpy_data = original


def write_c3d(path: str | os.PathLike, points: np.ndarray, labels: Sequence[str], rate: float, *,
              visible: np.ndarray | None = None, units: str = "mm", up_axis: str = "Z",
              descriptions: Sequence[str] | None = None) -> Path:
    """Write ``points`` (T, M, 3) metres, Z-up (NaN or ``~visible`` = missing) to ``path``; the file gets ``units``
    and ``up_axis`` ('Z', 'Y' or '-Y'). Written atomically. Returns the path."""
    import ezc3d

    path = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise ValueError(f"points must be (T, M, 3), got {pts.shape}")
    t, m, _ = pts.shape
    labels = [str(s) for s in labels]
    if len(labels) != m:
        raise ValueError(f"{len(labels)} labels for {m} markers")
    if len(set(labels)) != m:
        raise InputError(path, "POINT:LABELS", "marker labels must be unique")
    if not (np.isfinite(rate) and rate > 0):
        raise InputError(path, "POINT:RATE", f"frame rate must be positive, got {rate}")
    units = unit_name(units)
    if units not in ("mm", "cm", "m"):
        raise InputError(path, "POINT:UNITS", f"unsupported units {units!r} (mm, cm or m)")
    scale = 1.0 / unit_scale(units, path, "POINT:UNITS")
    missing = np.isnan(pts).any(axis=2)
    if visible is not None:
        missing |= ~np.asarray(visible, dtype=bool)
    data = np.ones((4, m, t))
    data[:3] = np.transpose(from_z_up(pts, up_axis) * scale, (2, 1, 0))
    data[:3, missing.T] = np.nan
    residuals = np.where(missing.T, -1.0, 0.0)[None]

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c["parameters"]["POINT"]["LABELS"]["value"] = labels
    c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = list(descriptions) if descriptions is not None else [""] * m
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    x_screen, y_screen = _screen_axes(up_axis)
    c.add_parameter("POINT", "X_SCREEN", x_screen)
    c.add_parameter("POINT", "Y_SCREEN", y_screen)
    c["data"]["points"] = data
    c["data"]["meta_points"] = {"residuals": residuals}

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".tmp.c3d") as tmp:
        _ezc3d_write(c, tmp)
    return path


def write_c3d_patched(path: str | os.PathLike, source: str | os.PathLike, replace: dict[str, tuple[np.ndarray,
                      np.ndarray]], append: Sequence[tuple[str, np.ndarray]] = (), *, up_axis: str = "Z",
                      units: str = "mm", append_description: str = "") -> Path:
    """Copy the C3D ``source`` to ``path`` and change only some samples.

    replace: ``{file label: (frames (T,) bool, points (T, 3) metres Z-up)}`` -- those frames of that point get the
    new values (residual 0). append: ``[(label, points (T, 3) metres Z-up)]`` -- new points after the file's own.
    ``up_axis``/``units`` are the file's (as its reader found them). Every parameter, analog channel and unrelated
    point is kept. Written atomically.
    """
    import ezc3d

    path = Path(path)
    scale = 1.0 / unit_scale(units, source, "POINT:UNITS")
    inspect_c3d(source)
    c = ezc3d.c3d(str(source))
    raw = np.array(c["data"]["points"], dtype=np.float64)  # (4, N, F)
    raw_labels = _labels(c["parameters"]["POINT"])
    where: dict[str, int] = {}
    for r, lab in enumerate(raw_labels[: raw.shape[1]]):
        where.setdefault(lab, r)
    res = c["data"].get("meta_points", {}).get("residuals")
    res = np.array(res, dtype=np.float64) if res is not None and np.size(res) else \
        np.zeros((1, raw.shape[1], raw.shape[2]))
    for label, (frames, pts) in replace.items():
        if label not in where:
            raise InputError(source, "POINT:LABELS", f"no point labelled {label!r}")
        r = where[label]
        frames = np.asarray(frames, dtype=bool)
        raw[:3, r, frames] = (from_z_up(np.asarray(pts)[frames], up_axis) * scale).T
        raw[3, r, frames] = 1.0
        res[0, r, frames] = 0.0
    n_new = len(append)
    if n_new:
        new = np.ones((4, n_new, raw.shape[2]))
        new[:3] = np.transpose(from_z_up(np.stack([a[1] for a in append], axis=1), up_axis) * scale, (2, 1, 0))
        raw = np.concatenate([raw, new], axis=1)
        res = np.concatenate([res, np.zeros((1, n_new, raw.shape[2]))], axis=1)
        point = c["parameters"]["POINT"]
        labels = list(raw_labels[: raw.shape[1] - n_new]) + [a[0] for a in append]
        descr = list(point.get("DESCRIPTIONS", {}).get("value", []))
        descr = (descr + [""] * len(labels))[: len(labels) - n_new] + [append_description] * n_new
        for k in [k for k in point if k.startswith("LABELS") and k != "LABELS"]:
            del point[k]
        point["LABELS"]["value"] = labels
        point["DESCRIPTIONS"]["value"] = descr
    c["data"]["points"] = raw
    meta = {"residuals": res}
    old = c["data"].get("meta_points", {})
    if "camera_masks" in old and np.size(old["camera_masks"]):
        cm = np.array(old["camera_masks"], dtype=bool)
        if n_new:
            cm = np.concatenate([cm, np.zeros((cm.shape[0], n_new, cm.shape[2]), bool)], axis=1)
        meta["camera_masks"] = cm
    c["data"]["meta_points"] = meta
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".tmp.c3d") as tmp:
        _ezc3d_write(c, tmp)
    return path
