"""Exports of a generated dataset, one file per sequence: OpenMoCap input npz (:func:`export_openmocap`, built on
:func:`openmocap_arrays` / :func:`write_openmocap_npz`) and C3D synthetic captures (:func:`export_c3d`).
(The OpenMoCap npz *reader* is :func:`occlu.formats.capture.read_openmocap_npz`.)"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Sequence

import numpy as np

from occlu.core.atomic import atomic_path
from occlu.formats.hdf5 import MARKERS, OBSERVED, VISIBLE, Dataset, SequenceRecord, SequenceView

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def _file_stem(seq: SequenceView) -> str:
    """A sequence's name made filesystem-safe (``#``, ``@``, ``/`` ... become ``_``)."""
    return _UNSAFE.sub("_", seq.name).strip("._") or f"sequence{seq.index:05d}"


def openmocap_arrays(rec: SequenceRecord | SequenceView) -> dict[str, np.ndarray]:
    """OpenMoCap npz arrays of one sequence: ``M`` clean (T,M,3), ``M1`` input with 0 where occluded (the official
    format's convention), ``J_t`` (T,J,3), ``J_R`` (T,J,3,3) global rotations. All float32."""
    obs = np.asarray(rec.observed, dtype=np.float32)
    vis = np.asarray(rec.visible, dtype=bool)
    m1 = np.where(vis[..., None] & ~np.isnan(obs), obs, np.float32(0.0)).astype(np.float32)
    return {"M": np.asarray(rec.markers, dtype=np.float32), "M1": m1,
            "J_t": np.asarray(rec.joints, dtype=np.float32), "J_R": np.asarray(rec.joint_rotations, dtype=np.float32)}


def write_openmocap_npz(path: str | os.PathLike, rec: SequenceRecord | SequenceView) -> Path:
    """Write one sequence as an OpenMoCap input npz, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".tmp") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **openmocap_arrays(rec))
    return path


def export_openmocap(dataset: Dataset, out_dir: str | os.PathLike, names: Sequence[str] | None = None) -> list[Path]:
    """One ``<sequence>.npz`` per sequence (names made filesystem-safe) under ``out_dir``."""
    out = []
    for key in (names if names is not None else dataset.sequence_names):
        seq = dataset.sequence(key)
        out.append(write_openmocap_npz(Path(out_dir) / f"{_file_stem(seq)}.npz", seq))
    return out


def export_c3d(dataset: Dataset, out_dir: str | os.PathLike, names: Sequence[str] | None = None, *,
               which: str = OBSERVED) -> list[Path]:
    """One ``<sequence>.c3d`` per sequence: ``which="observed"`` (gaps as missing samples, shifts kept: a synthetic
    capture) or ``"markers"`` (the clean ground truth)."""
    from occlu.formats.c3d import write_c3d

    if which not in (OBSERVED, MARKERS):
        raise ValueError("which must be 'observed' or 'markers'")
    out = []
    for key in (names if names is not None else dataset.sequence_names):
        seq = dataset.sequence(key)
        pts = seq.read_field(which)
        vis = seq.read_field(VISIBLE) if which == OBSERVED else None
        out.append(write_c3d(Path(out_dir) / f"{_file_stem(seq)}.c3d", pts, dataset.marker_names, seq.fps,
                             visible=vis))
    return out
