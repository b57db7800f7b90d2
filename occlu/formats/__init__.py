"""File formats at the edges, one module per format, chosen by suffix from one table per kind of data.

Motion files (:func:`load_motion` -> :class:`occlu.core.skeleton.Motion`, metres, Z-up):

====================  ==========================================================================
``.bvh`` ``.bvh.gz``  BVH, :func:`occlu.formats.bvh.read_bvh` (keywords ``scale``, ``up``)
``.amc`` ``.amc.gz``  ASF/AMC, :func:`occlu.formats.asf.read_amc` (keywords ``asf``, ``fps``, ``scale``; the ASF
                      is found beside the AMC by :func:`occlu.formats.asf.find_asf` unless ``asf=`` names it)
``.npz``              AMASS-style SMPL pose file, :func:`occlu.formats.amass.load_amass`
====================  ==========================================================================

Marker captures (:func:`load_capture` -> :class:`occlu.core.capture.Capture`, metres, Z-up, NaN = missing):

====================  ==========================================================================
``.c3d``              C3D (ezc3d), :func:`occlu.formats.c3d.read_c3d`
``.txt``              SFU text export (tab-separated, mm, Y-up), :func:`occlu.formats.sfu_txt.read_sfu_txt`
``.trc``              TRC (OpenSim / Motion Analysis), :func:`occlu.formats.trc.read_trc`
``.npz``              OpenMoCap sequence (``M1`` zeros = occluded), :func:`occlu.formats.openmocap.read_openmocap_npz`
``.h5`` / ``.hdf5``   our HDF5 dataset (:mod:`occlu.formats.hdf5`), one Capture per sequence
====================  ==========================================================================

Readers are imported only when a file of their kind is opened (ezc3d, h5py and torch stay unloaded otherwise).
Writers live beside their readers and take their options as arguments (``write_bvh(path, motion, units=...)``,
``write_c3d(path, points, labels, rate, ...)``).
"""
from __future__ import annotations

import importlib
import os
from pathlib import Path

import numpy as np

from occlu.core.capture import Capture
from occlu.core.errors import InputError
from occlu.core.skeleton import Motion
from occlu.core.units import DEFAULT_FPS

__all__ = ["load_motion", "load_capture", "load_captures", "MOTION_READERS", "CAPTURE_READERS", "MOTION_SUFFIXES",
           "CAPTURE_SUFFIXES", "motion_suffix"]

#: suffix -> (module, reader function) for motion files
MOTION_READERS = {
    ".bvh": ("occlu.formats.bvh", "read_bvh"),
    ".bvh.gz": ("occlu.formats.bvh", "read_bvh"),
    ".amc": ("occlu.formats.asf", "load_amc"),
    ".amc.gz": ("occlu.formats.asf", "load_amc"),
    ".npz": ("occlu.formats.amass", "load_amass"),
}
MOTION_SUFFIXES = tuple(MOTION_READERS)

#: suffix -> (module, reader function) for marker captures; the HDF5 reader returns every sequence
CAPTURE_READERS = {
    ".c3d": ("occlu.formats.c3d", "read_c3d"),
    ".txt": ("occlu.formats.sfu_txt", "read_sfu_txt"),
    ".trc": ("occlu.formats.trc", "read_trc"),
    ".npz": ("occlu.formats.openmocap", "read_openmocap_npz"),
    ".h5": ("occlu.formats", "_hdf5_captures"),
    ".hdf5": ("occlu.formats", "_hdf5_captures"),
}
CAPTURE_SUFFIXES = tuple(CAPTURE_READERS)
EXTENSIONS = CAPTURE_SUFFIXES


def _reader(table: dict, suffix: str):
    module, name = table[suffix]
    return getattr(importlib.import_module(module), name)


def motion_suffix(path: str | os.PathLike) -> str:
    """The motion suffix of ``path`` (``.bvh.gz`` counts as one), or its plain suffix when it has none of them."""
    p = Path(path)
    name = p.name.lower()
    for suf in sorted(MOTION_SUFFIXES, key=len, reverse=True):
        if name.endswith(suf):
            return suf
    return p.suffix.lower()


def load_motion(path: str | os.PathLike, **kw) -> Motion:
    """Read any supported motion file into a :class:`Motion` (metres, Z-up). Keywords go to the reader."""
    p = Path(path)
    suf = motion_suffix(p)
    if suf not in MOTION_READERS:
        raise InputError(p, None, f"unknown motion file type {suf or p.name!r} "
                                  f"(supported: {', '.join(MOTION_SUFFIXES)})")
    return _reader(MOTION_READERS, suf)(p, **kw)


def load_captures(path: str | os.PathLike, **kwargs) -> list[Capture]:
    """All takes in a file: one per sequence for our HDF5, a one-element list for every other format."""
    p = Path(path)
    if p.suffix.lower() in (".h5", ".hdf5"):
        _check_file(p)
        return _hdf5_captures(p)
    return [load_capture(p, **kwargs)]


def _check_file(p: Path) -> None:
    if not p.exists():
        raise InputError(p, None, "file not found")
    if p.is_dir():
        raise InputError(p, None, "is a directory, not a capture file")


def load_capture(path: str | os.PathLike, *, fps: float | None = None, up_axis: str | None = None,
                 sequence: str | int | None = None) -> Capture:
    """Read one marker capture, choosing the reader by extension.

    fps: override (needed for SFU text, which has no rate; default 120 Hz there). up_axis: 'Y' or 'Z' to override the
    detected up axis. sequence: name or index of the sequence in an HDF5 file with several.
    """
    p = Path(path)
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise InputError(None, "--fps", f"{fps} is not a frame rate")
    _check_file(p)
    ext = p.suffix.lower()
    if ext not in CAPTURE_READERS:
        raise InputError(p, "extension", f"unsupported capture format {ext or '(none)'!r}; "
                                         f"expected one of {', '.join(CAPTURE_SUFFIXES)}")
    if ext in (".h5", ".hdf5"):
        caps = _hdf5_captures(p)
        if sequence is None:
            if len(caps) != 1:
                raise InputError(p, "sequences", f"{len(caps)} sequences; name one (or use load_captures)")
            cap = caps[0]
        else:
            found = [c for i, c in enumerate(caps) if c.name == sequence or i == sequence]
            if not found:
                raise InputError(p, "sequences", f"no sequence {sequence!r}")
            cap = found[0]
    elif ext == ".txt":
        cap = _reader(CAPTURE_READERS, ext)(p, fps=DEFAULT_FPS if fps is None else fps, up_axis=up_axis)
    elif ext == ".npz":
        cap = _reader(CAPTURE_READERS, ext)(p, fps=fps, up_axis=up_axis)
    else:
        cap = _reader(CAPTURE_READERS, ext)(p, up_axis=up_axis)
    if fps is not None and ext not in (".txt", ".npz"):
        cap.fps = float(fps)
    return cap


def _hdf5_captures(path: Path) -> list[Capture]:
    """Our HDF5 dataset (docs/generate.md): one Capture per sequence, from ``observed`` / ``visible``."""
    from occlu.core.marker_names import normalise_labels
    from occlu.formats.hdf5 import open_dataset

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
