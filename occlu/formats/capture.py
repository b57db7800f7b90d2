"""Marker captures from any supported file, as one type.

:class:`Capture` is what every marker reader returns: labelled marker trajectories in metres, world Z-up, NaN where a
marker is missing, plus a ``visible`` mask. :func:`load_capture` picks the reader by file extension:

====================  ==========================================================================
``.c3d``              C3D (ezc3d), :mod:`occlu.formats.c3d`
``.txt``              SFU text export (tab-separated, mm, Y-up), :mod:`occlu.formats.sfu_txt`
``.trc``              TRC (OpenSim / Motion Analysis), :mod:`occlu.formats.trc`
``.npz``              OpenMoCap sequence (``M1`` zeros = occluded, production-56 order)
``.h5`` / ``.hdf5``   our HDF5 dataset (one Capture per sequence; see :func:`load_captures`)
====================  ==========================================================================
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError

UNIT_SCALE = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}


@dataclass
class Capture:
    """Labelled marker trajectories of one take.

    positions: (T, M, 3) float64 metres, world Z-up, NaN where missing. visible: (T, M) bool (False where missing).
    marker_names: normalised names (see :mod:`occlu.core.marker_names`); labels: the file's original labels.
    units / up_axis: what the file used (the arrays are always converted to metres, Z-up).
    """

    marker_names: list[str]
    positions: np.ndarray
    visible: np.ndarray
    fps: float
    source: str
    labels: list[str] = field(default_factory=list)
    units: str = "m"
    up_axis: str = "Z"
    name: str = ""

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.visible = np.asarray(self.visible, dtype=bool)
        if self.positions.ndim != 3 or self.positions.shape[2] != 3:
            raise ValueError(f"positions must be (T, M, 3), got {self.positions.shape}")
        if self.visible.shape != self.positions.shape[:2]:
            raise ValueError(f"visible must be {self.positions.shape[:2]}, got {self.visible.shape}")
        if len(self.marker_names) != self.positions.shape[1]:
            raise ValueError("one marker name per marker column")
        if not self.labels:
            self.labels = list(self.marker_names)
        if not self.name:
            self.name = Path(self.source).stem if self.source else ""

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_markers(self) -> int:
        return int(self.positions.shape[1])

    @property
    def duration(self) -> float:
        return self.n_frames / float(self.fps)

    @property
    def missing(self) -> np.ndarray:
        return ~self.visible


# ---------------------------------------------------------------------------------------------------------------
# helpers shared by the readers


def missing_mask(xyz: np.ndarray, zero_is_missing: bool = True) -> np.ndarray:
    """(T, M) True where a sample is missing: any NaN coordinate or (optionally) exactly (0, 0, 0)."""
    miss = np.isnan(xyz).any(axis=-1)
    if zero_is_missing:
        miss |= np.all(xyz == 0.0, axis=-1)
    return miss


def detect_up_axis(xyz: np.ndarray, default: str = "Z", ratio: float = 1.5) -> str:
    """Guess the gravity axis ('Y' or 'Z') of marker data in any unit from the spread of marker heights.

    For an upright subject the per-frame extent of the markers (max - min over markers) is largest along the
    vertical. Returns 'Y' or 'Z' only when that axis' median extent is >= ``ratio`` times the other two; otherwise
    ``default``.
    """
    if xyz.size == 0 or xyz.shape[1] < 3:
        return default
    with np.errstate(all="ignore"):
        finite = np.isfinite(xyz).all(axis=-1)
        lo = np.where(finite[..., None], xyz, np.inf).min(axis=1)
        hi = np.where(finite[..., None], xyz, -np.inf).max(axis=1)
        ext = hi - lo                                    # (T, 3)
        ok = np.isfinite(ext).all(axis=1) & (finite.sum(axis=1) >= 3)
    if not ok.any():
        return default
    spread = np.median(ext[ok], axis=0)
    axis = int(np.argmax(spread))
    others = np.delete(spread, axis)
    if axis in (1, 2) and spread[axis] >= ratio * others.max():
        return "YZ"[axis - 1]
    return default


def to_z_up(xyz: np.ndarray, up_axis: str) -> np.ndarray:
    """Rotate data whose up axis is 'Y' into Z-up (a +90 degree rotation about X: (x, y, z) -> (x, -z, y))."""
    up = up_axis.upper().lstrip("+")
    if up == "Z":
        return xyz
    if up == "Y":
        return np.stack([xyz[..., 0], -xyz[..., 2], xyz[..., 1]], axis=-1)
    if up == "-Y":
        return np.stack([xyz[..., 0], xyz[..., 2], -xyz[..., 1]], axis=-1)
    raise ValueError(f"unsupported up axis {up_axis!r}")


def unit_scale(units: str, path, field: str) -> float:
    u = (units or "").strip().lower()
    if u in ("", "millimeters", "millimetres", "millimeter", "millimetre"):
        u = "mm"
    if u in ("meters", "metres", "meter", "metre"):
        u = "m"
    if u in ("centimeters", "centimetres"):
        u = "cm"
    if u not in UNIT_SCALE:
        raise InputError(path, field, f"unknown length unit {units!r} (expected mm, cm or m)")
    return UNIT_SCALE[u]


def finish(xyz_file_units: np.ndarray, missing: np.ndarray, scale: float, up_axis: str) -> tuple[np.ndarray, np.ndarray]:
    """Scale to metres, rotate to Z-up, NaN where missing. Returns (positions, visible)."""
    pos = to_z_up(np.asarray(xyz_file_units, dtype=np.float64) * scale, up_axis)
    pos[missing] = np.nan
    return pos, ~missing


# ---------------------------------------------------------------------------------------------------------------
# dispatch

EXTENSIONS = (".c3d", ".txt", ".trc", ".npz", ".h5", ".hdf5")


def load_captures(path: str | os.PathLike, **kwargs) -> list[Capture]:
    """All takes in a file: one per sequence for our HDF5, a one-element list for every other format."""
    p = Path(path)
    if p.suffix.lower() in (".h5", ".hdf5"):
        return _load_hdf5(p)
    return [load_capture(p, **kwargs)]


def load_capture(path: str | os.PathLike, *, fps: float | None = None, up_axis: str | None = None,
                 sequence: str | int | None = None) -> Capture:
    """Read one marker capture, choosing the reader by extension.

    fps: override (needed for SFU text, which has no rate; default 120 Hz there). up_axis: 'Y' or 'Z' to override the
    detected up axis. sequence: name or index of the sequence in an HDF5 file with several.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(p, None, "file not found")
    if p.is_dir():
        raise InputError(p, None, "is a directory, not a capture file")
    ext = p.suffix.lower()
    if ext == ".c3d":
        from occlu.formats.c3d import read_c3d
        cap = read_c3d(p, up_axis=up_axis)
    elif ext == ".txt":
        from occlu.formats.sfu_txt import read_sfu_txt
        cap = read_sfu_txt(p, fps=120.0 if fps is None else fps, up_axis=up_axis)
    elif ext == ".trc":
        from occlu.formats.trc import read_trc
        cap = read_trc(p, up_axis=up_axis)
    elif ext == ".npz":
        cap = read_openmocap_npz(p, fps=fps, up_axis=up_axis)
    elif ext in (".h5", ".hdf5"):
        caps = _load_hdf5(p)
        if sequence is None:
            if len(caps) != 1:
                raise InputError(p, "sequences", f"{len(caps)} sequences; name one (or use load_captures)")
            cap = caps[0]
        else:
            found = [c for i, c in enumerate(caps) if c.name == sequence or i == sequence]
            if not found:
                raise InputError(p, "sequences", f"no sequence {sequence!r}")
            cap = found[0]
    else:
        raise InputError(p, "extension", f"unsupported capture format {ext or '(none)'!r}; "
                                         f"expected one of {', '.join(EXTENSIONS)}")
    if fps is not None and ext not in (".txt", ".npz"):
        cap.fps = float(fps)
    return cap


def read_openmocap_npz(path: str | os.PathLike, fps: float | None = None, up_axis: str | None = None) -> Capture:
    """OpenMoCap sequence npz: ``M1`` (T, 56, 3) input markers with exact zeros where occluded, production-56 order.

    Units are metres. The rate is read from an ``fps`` entry when present, else 120 Hz (CMU). The up axis is detected
    from the data (OpenMoCap's own files come from SMPL bodies, Y-up; ours are Z-up) unless given.
    """
    from occlu.core.marker_names import PRODUCTION56

    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            if "M1" not in z.files:
                raise InputError(p, "M1", f"missing (entries: {', '.join(z.files) or 'none'})")
            m1 = np.asarray(z["M1"], dtype=np.float64)
            rate = float(z["fps"]) if "fps" in z.files else None
    except InputError:
        raise
    except Exception as err:  # zipfile/pickle errors of a non-npz file
        raise InputError(p, None, f"not a readable npz file ({err.__class__.__name__})") from None
    if m1.ndim != 3 or m1.shape[2] != 3 or m1.shape[0] == 0:
        raise InputError(p, "M1", f"expected shape (T, 56, 3), got {m1.shape}")
    if m1.shape[1] != len(PRODUCTION56):
        raise InputError(p, "M1", f"expected {len(PRODUCTION56)} production-56 markers, got {m1.shape[1]}")
    miss = missing_mask(m1)
    tmp = m1.copy()
    tmp[miss] = np.nan
    up = (up_axis or detect_up_axis(tmp, default="Z")).upper()
    pos, vis = finish(m1, miss, 1.0, up)
    rate = fps if fps is not None else (rate if rate else 120.0)
    return Capture(marker_names=list(PRODUCTION56), positions=pos, visible=vis, fps=float(rate), source=str(p),
                   labels=list(PRODUCTION56), units="m", up_axis=up)


def _load_hdf5(path: Path) -> list[Capture]:
    """Our HDF5 dataset (design.md section 8): one Capture per sequence, from ``observed`` / ``visible``.

    Uses the dataset reader :func:`occlu.formats.hdf5.open_dataset` (imported lazily) when it is there, otherwise
    reads the schema's few datasets directly with h5py.
    """
    try:
        from occlu.formats.hdf5 import open_dataset
    except ImportError:
        return _read_hdf5_schema(path)
    from occlu.core.marker_names import normalise_labels

    caps = []
    with open_dataset(path) as ds:
        names = list(ds.marker_names)
        canonical = normalise_labels(names)
        for seq in ds:
            vis = np.asarray(seq.read_field("visible"), dtype=bool)
            pos = np.asarray(seq.read_field("observed"), dtype=np.float64)
            pos[~vis] = np.nan
            caps.append(Capture(marker_names=canonical, positions=pos, visible=vis, fps=float(seq.fps),
                                source=str(path), labels=names, units="m", up_axis=ds.up_axis or "Z",
                                name=seq.name))
    return caps


def _read_hdf5_schema(path: Path) -> list[Capture]:
    import h5py

    from occlu.core.marker_names import normalise_labels

    try:
        f = h5py.File(path, "r")
    except OSError:
        raise InputError(path, None, "not a readable HDF5 file") from None
    with f:
        for key in ("visible", "sequences"):
            if key not in f:
                raise InputError(path, key, "missing dataset/group")
        if "marker_names" not in f.attrs:
            raise InputError(path, "marker_names", "missing attribute")
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in f.attrs["marker_names"]]
        seq = f["sequences"]

        def col(name, default=None):
            if isinstance(seq, h5py.Group):
                return seq[name][()] if name in seq else default
            return seq[name] if name in seq.dtype.names else default

        starts, lengths = col("start"), col("length")
        if starts is None or lengths is None:
            raise InputError(path, "sequences", "needs start and length")
        seq_names = col("name", [f"seq{i}" for i in range(len(starts))])
        fpss = col("fps", np.full(len(starts), 120.0))
        visible = f["visible"]
        observed = f["observed"] if "observed" in f else None
        if visible.shape[1] != len(names):
            raise InputError(path, "visible", f"{visible.shape[1]} marker columns but {len(names)} marker_names")
        caps = []
        for i, (s, n) in enumerate(zip(starts, lengths)):
            s, n = int(s), int(n)
            vis = np.asarray(visible[s:s + n], dtype=bool)
            if observed is not None:
                pos = np.asarray(observed[s:s + n], dtype=np.float64)
                pos[~vis] = np.nan
            else:
                pos = np.where(vis[..., None], 0.0, np.nan) * np.ones(3)
            nm = seq_names[i]
            nm = nm.decode() if isinstance(nm, bytes) else str(nm)
            caps.append(Capture(marker_names=normalise_labels(names), positions=pos, visible=vis,
                                fps=float(fpss[i]), source=str(path), labels=names, units="m", up_axis="Z",
                                name=nm))
    return caps
