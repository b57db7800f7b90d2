"""Units and axes, the one table: length units to metres, the default frame rate, and the up-axis conversions
between a file's world and the library's (metres, Z-up, right-handed).

Every reader converts at the edge with :func:`unit_scale` and :func:`to_z_up`; every writer converts back with
:func:`from_z_up` (or :func:`z_up_to_file`, the same rotation as a matrix).
"""
from __future__ import annotations

import numpy as np

from occlu.core.errors import InputError

#: the frame rate assumed where a file has none (CMU's rate; SFU text exports, OpenMoCap npz files)
DEFAULT_FPS = 120.0

#: BVH / SMPL worlds are Y-up: ``z_up_vector = Y_UP_TO_Z_UP @ file_vector`` ((x, y, z) -> (x, -z, y))
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: metres per unit
UNIT_SCALE = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}

_UNIT_ALIASES = {"": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
                 "meter": "m", "meters": "m", "metre": "m", "metres": "m",
                 "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm"}


def unit_name(units: str | None) -> str:
    """The short name of a length unit ('mm', 'cm', 'dm', 'm'); an empty unit is millimetres (C3D's default).
    Unknown names come back lower-cased as they are (see :func:`unit_scale`)."""
    u = (units or "").strip().lower()
    return _UNIT_ALIASES.get(u, u)


def unit_scale(units: str | None, path=None, field: str = "units") -> float:
    """Metres per ``units``; InputError naming ``path`` and ``field`` for an unknown unit."""
    u = unit_name(units)
    if u not in UNIT_SCALE:
        raise InputError(path, field, f"unknown length unit {units!r} (expected mm, cm or m)")
    return UNIT_SCALE[u]


def z_up_to_file(up_axis: str | None) -> np.ndarray:
    """3x3 A with ``file_vector = A @ z_up_vector`` for a file whose up axis is 'Z', 'Y' or '-Y'.

    'Y' up is a +90 degree rotation about X away from Z up: Z-up (X, Y, Z) is (X, Z, -Y) in the file.
    """
    up = (up_axis or "Z").upper().lstrip("+")
    if up == "Z":
        return np.eye(3)
    if up == "Y":
        return np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    if up == "-Y":
        return np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    raise ValueError(f"unsupported up axis {up_axis!r}")


def _permute(xyz: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``a @ v`` for a signed permutation matrix ``a``, by indexing (exact, and NaN stays in its own coordinate)."""
    xyz = np.asarray(xyz)
    cols = np.abs(a).argmax(axis=1)
    signs = a[np.arange(3), cols]
    return np.stack([signs[i] * xyz[..., cols[i]] for i in range(3)], axis=-1)


def to_z_up(xyz: np.ndarray, up_axis: str) -> np.ndarray:
    """Points (..., 3) of a file with ``up_axis`` in the library's Z-up world ('Y': (x, y, z) -> (x, -z, y))."""
    a = z_up_to_file(up_axis)
    return xyz if (a == np.eye(3)).all() else _permute(xyz, a.T)


def from_z_up(xyz: np.ndarray, up_axis: str) -> np.ndarray:
    """The inverse of :func:`to_z_up`: Z-up points (..., 3) in the axes of a file with ``up_axis``."""
    a = z_up_to_file(up_axis)
    return xyz if (a == np.eye(3)).all() else _permute(xyz, a)
