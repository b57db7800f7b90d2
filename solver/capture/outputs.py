"""The outputs of a solved take (:class:`solver.capture.take.TakeSolution`), all written to temporary names and
renamed only when every one of them is complete (:func:`write_take_outputs`): the BVH of the solved skeleton
(:func:`take_motion`, :mod:`solver.capture.animation`), ``--npz`` arrays in the input's world axes
(:func:`take_npz_arrays`), ``--filled`` gap-filled C3D (:func:`write_take_filled_c3d`).
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from occlu.core.atomic import temp_beside
from occlu.core.errors import InputError
from occlu.core.units import z_up_to_file


# ------------------------------------------------------------------------------------------------ outputs

def check_output_path(path: str | os.PathLike, field: str) -> Path:
    """InputError unless ``path``'s folder exists and ``path`` is not a folder."""
    p = Path(path)
    if p.is_dir():
        raise InputError(p, field, "is a folder, not a file")
    if not p.parent.resolve().is_dir():
        raise InputError(p, field, f"folder {p.parent} does not exist")
    return p


# ------------------------------------------------------------------------------------------------ capture-level

def take_motion(sol) -> "object":
    """The solved skeleton of a :class:`~solver.capture.take.TakeSolution` as a BVH-ready Motion: the calibrated
    bone lengths (constant over the take) when the kinematic fit ran, the take's own proportions otherwise."""
    from solver.capture.animation import rest_joint_positions, solved_motion

    if sol.joints is None:
        raise InputError(sol.capture.source, "skeleton", "no skeleton was solved for this capture (its labels do "
                                                         "not match the network's markers); write --filled/--npz "
                                                         "only, or map the labels with --marker-map")
    rest = None
    if sol.bone_offsets is not None:
        rest = rest_joint_positions(np.asarray(sol.bone_offsets, dtype=np.float64), sol.joint_parents)
    return solved_motion(sol.joints, sol.rotations, sol.joint_names, sol.joint_parents, rest, sol.fps,
                         name=sol.capture.name, source=sol.capture.source, fit_joints=sol.bone_offsets is None)


def take_npz_arrays(sol) -> dict[str, np.ndarray]:
    """The ``--npz`` arrays of a solved take, in the input's world axes (metres). Columns of ``markers``,
    ``predicted``, ``measured`` and ``fill_method``: the file's markers, then the network's markers it lacks."""
    a = z_up_to_file(sol.capture.up_axis)
    out = {
        "markers": (sol.positions @ a.T).astype(np.float32),
        "measured": sol.measured.copy(),
        "fill_method": np.asarray(sol.method, dtype=str),
        "labels": np.array(sol.labels),
        "marker_names": np.array(sol.names),
        "fps": np.float64(sol.fps),
        "up_axis": np.array(sol.capture.up_axis),
        "skeleton": np.array(sol.skeleton_source),
    }
    if sol.predicted is not None:
        out["predicted"] = (sol.predicted @ a.T).astype(np.float32)
    if sol.joints is not None:
        out.update({"joints": (sol.joints @ a.T).astype(np.float32),
                    "joint_rotations": (a @ sol.rotations @ a.T).astype(np.float32),
                    "joint_names": np.array(sol.joint_names),
                    "joint_parents": np.asarray(sol.joint_parents, dtype=np.int64)})
    if sol.bone_offsets is not None:
        out["bone_offsets"] = (np.asarray(sol.bone_offsets) @ a.T).astype(np.float32)
    return out


def write_take_filled_c3d(path: str | os.PathLike, sol) -> None:
    """The gap-filled markers as C3D in the input's units and axes: a C3D input is copied (every parameter,
    analog data, unrelated points) with only its gaps replaced and the markers it lacked appended; other inputs
    give a new C3D."""
    from occlu.core.units import unit_name
    from occlu.formats.c3d import write_c3d, write_c3d_patched

    cap = sol.capture
    nf = sol.n_file_columns
    src = Path(cap.source)
    if src.suffix.lower() == ".c3d" and src.exists():
        replace = {}
        for c in range(nf):
            frames = ~sol.measured[:, c] & np.isfinite(sol.positions[:, c]).all(-1)
            if frames.any():
                replace[cap.labels[c]] = (frames, sol.positions[:, c])
        append = [(sol.labels[c], sol.positions[:, c]) for c in range(nf, len(sol.labels))]
        write_c3d_patched(path, src, replace, append, up_axis=cap.up_axis, units=cap.units,
                          append_description="filled by mocap-solve")
        return
    units = unit_name(cap.units)
    write_c3d(path, sol.positions, sol.labels, cap.fps, units=units if units in ("mm", "cm", "m") else "mm",
              up_axis=cap.up_axis or "Z")


def write_take_outputs(sol, bvh: str | os.PathLike | None = None, *, npz: str | None = None,
                       filled: str | None = None, bvh_units: str = "cm") -> dict[str, Path]:
    """Every requested output of a solved take, all or nothing (see :func:`write_all`)."""
    from solver.capture.animation import write_solved_bvh

    jobs = []
    if bvh:
        motion = take_motion(sol)
        jobs.append(("bvh", Path(bvh), lambda p: write_solved_bvh(p, motion, units=bvh_units)))
    if npz:
        arrays = take_npz_arrays(sol)

        def _npz(p):
            with open(p, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        jobs.append(("npz", Path(npz), _npz))
    if filled:
        jobs.append(("filled", Path(filled), lambda p: write_take_filled_c3d(p, sol)))
    return write_all(jobs)


def write_all(jobs) -> dict[str, Path]:
    """``jobs``: (kind, target, writer(temp path)). Each writer writes a temporary file beside its target; all are
    renamed only when every one is complete, and removed otherwise (no partial outputs)."""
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
