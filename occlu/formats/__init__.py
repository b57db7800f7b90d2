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

:func:`iter_captures` yields the takes of a file one at a time (an HDF5 file is read a sequence at a time, so
memory follows its longest sequence, not the file); :func:`load_captures` is the same as a list.

Readers are imported only when a file of their kind is opened (ezc3d, h5py and torch stay unloaded otherwise).
Writers live beside their readers and take their options as arguments (``write_bvh(path, motion, units=...)``,
``write_c3d(path, points, labels, rate, ...)``).
"""
from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Iterator

import numpy as np

from occlu.core.capture import Capture
from occlu.core.errors import InputError
from occlu.core.skeleton import Motion
from occlu.core.units import DEFAULT_FPS

__all__ = ["load_motion", "load_capture", "load_captures", "iter_captures", "MOTION_READERS", "CAPTURE_READERS",
           "MOTION_SUFFIXES", "CAPTURE_SUFFIXES", "motion_suffix"]

#: suffix -> (module, reader function) for motion files
MOTION_READERS = {
    ".bvh": ("occlu.formats.bvh", "read_bvh"),
    ".bvh.gz": ("occlu.formats.bvh", "read_bvh"),
    ".amc": ("occlu.formats.asf", "load_amc"),
    ".amc.gz": ("occlu.formats.asf", "load_amc"),
    ".npz": ("occlu.formats.amass", "load_amass"),
}
MOTION_SUFFIXES = tuple(MOTION_READERS)

#: suffix -> (module, reader function) for marker captures; the HDF5 reader yields every sequence in turn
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
    return list(iter_captures(path, **kwargs))


def iter_captures(path: str | os.PathLike, **kwargs) -> Iterator[Capture]:
    """The takes of a file one at a time: each sequence of our HDF5 in turn (read when it is reached, so memory
    follows the longest sequence), the one take of every other format. Keywords go to :func:`load_capture` (not
    to HDF5 files, which store their rates)."""
    p = Path(path)
    if p.suffix.lower() in (".h5", ".hdf5"):
        _check_file(p)
        yield from _hdf5_captures(p)
        return
    yield load_capture(p, **kwargs)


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
        cap = _hdf5_capture(p, sequence)
    elif ext == ".txt":
        cap = _reader(CAPTURE_READERS, ext)(p, fps=DEFAULT_FPS if fps is None else fps, up_axis=up_axis)
    elif ext == ".npz":
        cap = _reader(CAPTURE_READERS, ext)(p, fps=fps, up_axis=up_axis)
    else:
        cap = _reader(CAPTURE_READERS, ext)(p, up_axis=up_axis)
    if fps is not None and ext not in (".txt", ".npz"):
        cap.fps = float(fps)
    return cap


def _hdf5_captures(path: Path) -> Iterator[Capture]:
    """Our HDF5 dataset (docs/generate.md): one Capture per sequence, from ``observed`` / ``visible``, read a
    sequence at a time as the caller advances."""
    from occlu.core.marker_names import normalise_labels
    from occlu.formats.hdf5 import open_dataset

    with open_dataset(path) as ds:
        names = list(ds.marker_names)
        canonical = normalise_labels(names)
        for seq in ds:
            yield _sequence_capture(path, ds, seq, names, canonical)


def _hdf5_capture(path: Path, sequence: str | int | None) -> Capture:
    """One sequence of our HDF5 dataset (by name or index; the only one when ``sequence`` is None), reading
    nothing of the others."""
    from occlu.core.marker_names import normalise_labels
    from occlu.formats.hdf5 import open_dataset

    with open_dataset(path) as ds:
        if sequence is None:
            if len(ds) != 1:
                raise InputError(path, "sequences", f"{len(ds)} sequences; name one (or use load_captures)")
            seq = ds.sequence(0)
        else:
            found = [i for i, nm in enumerate(ds.sequence_names) if nm == sequence or i == sequence]
            if not found:
                raise InputError(path, "sequences", f"no sequence {sequence!r}")
            seq = ds.sequence(found[0])
        names = list(ds.marker_names)
        return _sequence_capture(path, ds, seq, names, normalise_labels(names))


def _sequence_capture(path: Path, ds, seq, names: list[str], canonical: list[str]) -> Capture:
    vis = np.asarray(seq.read_field("visible"), dtype=bool)
    pos = np.asarray(seq.read_field("observed"), dtype=np.float64)
    pos[~vis] = np.nan
    return Capture(marker_names=canonical, positions=pos, visible=vis, fps=float(seq.fps), source=str(path),
                   labels=names, units="m", up_axis=ds.up_axis or "Z", name=seq.name)
