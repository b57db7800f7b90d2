"""The outputs of a solved take, all written to temporary names and renamed only when every one of them is
complete (:func:`write_outputs`): the BVH (:mod:`solver.capture.animation`), ``--npz`` arrays in the input's world
axes (:func:`npz_arrays`), ``--filled`` gap-filled C3D (:func:`write_filled_c3d`).
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from occlu.core.atomic import temp_beside
from occlu.core.errors import InputError
from occlu.core.units import z_up_to_file
from solver.capture.solve import Solved


def npz_arrays(solved: Solved) -> dict[str, np.ndarray]:
    """The ``--npz`` arrays in the input's world axes (metres)."""
    a = z_up_to_file(solved.capture.up_axis)
    return {
        "joints": (solved.joints @ a.T).astype(np.float32),
        "joint_rotations": (a @ solved.joint_rotations @ a.T).astype(np.float32),
        "markers": (solved.markers @ a.T).astype(np.float32),
        "observed": (solved.observed @ a.T).astype(np.float32),
        "visible": solved.visible.copy(),
        "joint_names": np.array(solved.joint_names),
        "joint_parents": np.asarray(solved.joint_parents, dtype=np.int64),
        "marker_names": np.array(solved.marker_names),
        "fps": np.float64(solved.fps),
        "up_axis": np.array(solved.capture.up_axis),
    }


# ------------------------------------------------------------------------------------------------ filled C3D

def _prefix(labels) -> str:
    """The subject prefix the labels share ('Subject:' in 'Subject:ARIEL'), or ''."""
    pre = {str(lab).rsplit(":", 1)[0] + ":" if ":" in str(lab) else "" for lab in labels}
    return pre.pop() if len(pre) == 1 else ""


def filled_points(solved: Solved) -> tuple[np.ndarray, list[str]]:
    """(T, N, 3) metres Z-up with gaps of the model's markers filled, columns = the capture's columns then the
    model markers the file lacks; their labels (the input's labels, new ones with the input's subject prefix)."""
    cap, match = solved.capture, solved.match
    pts = cap.positions.copy()
    for i, col in enumerate(match.column):
        if col >= 0:
            gap = ~cap.visible[:, col]
            pts[gap, col] = solved.markers[gap, i]
    absent = [i for i, c in enumerate(match.column) if c < 0]
    if absent:
        pts = np.concatenate([pts, solved.markers[:, absent]], axis=1)
    pre = _prefix(cap.labels)
    labels = list(cap.labels) + [pre + solved.marker_names[i] for i in absent]
    return pts, labels


def write_filled_c3d(path: str | os.PathLike, solved: Solved) -> None:
    """The gap-filled markers as C3D, in the input's units and axes.

    A C3D input is copied (every parameter, analog data, unrelated points) and only the gaps of matched markers
    are replaced; markers the file lacked are appended. Other inputs give a new C3D with the input's labels, rate,
    units and up axis.
    """
    from occlu.core.units import unit_name
    from occlu.formats.c3d import write_c3d, write_c3d_patched

    cap, match = solved.capture, solved.match
    src = Path(cap.source)
    if src.suffix.lower() == ".c3d" and src.exists():
        absent = [i for i, c in enumerate(match.column) if c < 0]
        pre = _prefix(cap.labels)
        replace = {cap.labels[col]: (~cap.visible[:, col], solved.markers[:, i])
                   for i, col in enumerate(match.column) if col >= 0}
        append = [(pre + solved.marker_names[i], solved.markers[:, i]) for i in absent]
        write_c3d_patched(path, src, replace, append, up_axis=cap.up_axis, units=cap.units,
                          append_description="filled by mocap-solve")
        return
    pts, labels = filled_points(solved)
    units = unit_name(cap.units)
    write_c3d(path, pts, labels, cap.fps, units=units if units in ("mm", "cm", "m") else "mm",
              up_axis=cap.up_axis or "Z")


# ------------------------------------------------------------------------------------------------ outputs

def check_output_path(path: str | os.PathLike, field: str) -> Path:
    """InputError unless ``path``'s folder exists and ``path`` is not a folder."""
    p = Path(path)
    if p.is_dir():
        raise InputError(p, field, "is a folder, not a file")
    if not p.parent.resolve().is_dir():
        raise InputError(p, field, f"folder {p.parent} does not exist")
    return p


def write_outputs(solved: Solved, bvh: str | os.PathLike, *, npz: str | None = None, filled: str | None = None,
                  bvh_units: str = "cm") -> dict[str, Path]:
    """Write every requested output to a temporary name beside its target; rename them all only when every one
    is complete (no partial outputs on failure)."""
    from solver.capture.animation import solved_motion, write_solved_bvh

    jobs = []
    # the rest pose is measured from the take (its proportions); solved.rest_positions is the model's
    motion = solved_motion(solved.joints, solved.joint_rotations, solved.joint_names, solved.joint_parents,
                           None, solved.fps, name=solved.capture.name, source=solved.capture.source)
    jobs.append(("bvh", Path(bvh), lambda p: write_solved_bvh(p, motion, units=bvh_units)))
    if npz:
        arrays = npz_arrays(solved)

        def _npz(p):
            with open(p, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        jobs.append(("npz", Path(npz), _npz))
    if filled:
        jobs.append(("filled", Path(filled), lambda p: write_filled_c3d(p, solved)))
    temps: list[tuple[Path, Path]] = []
    try:
        for _, target, fn in jobs:
            fd, tmp = temp_beside(target, "." + target.name + ".", ".tmp" + target.suffix)
            os.close(fd)
            temps.append((Path(tmp), target))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fn(tmp)
        for tmp, target in temps:
            os.replace(tmp, target)
    finally:
        for tmp, _ in temps:
            if tmp.exists():
                tmp.unlink()
    return {k: t for k, t, _ in jobs}
