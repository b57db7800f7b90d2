"""C3D marker reader (ezc3d).

Only labelled physical markers are kept: points listed in POINT:ANGLES/FORCES/MOMENTS/POWERS/SCALARS/REACTIONS,
Plug-in-Gait model outputs (segment frames such as PELO/LFEA, CentreOfMass*) and unlabelled ``*N`` points are
skipped. A sample is missing when a coordinate is NaN, its residual is negative, or it is exactly (0, 0, 0)
(Qualisys and some exporters). ezc3d never rescales: POINT:UNITS is applied here. Files with a Y-up world (by
POINT:Y_SCREEN, or, without it, by the spread of marker heights) are rotated to Z-up.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError
from occlu.formats.capture import Capture, detect_up_axis, finish, unit_scale
from occlu.core.marker_names import normalise_labels, strip_prefix

NON_MARKER_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
# Plug-in-Gait segment frames: a 3-letter segment code + Origin/Anterior/Lateral/Proximal.
_PIG_SEGMENTS = ("HED", "TRX", "PEL", "CSP", "LCL", "RCL", "LFE", "RFE", "LTI", "RTI", "LFO", "RFO", "LTO", "RTO",
                 "LHU", "RHU", "LRA", "RRA", "LHN", "RHN")
_PIG_VIRTUAL = re.compile(r"^(%s)[OALP]$" % "|".join(_PIG_SEGMENTS))
_UNLABELLED = re.compile(r"^\*\d+$")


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
    if entry is None:
        return None
    return entry.get("value")


def _labels(point: dict) -> list[str]:
    labels = list(_param(point, "LABELS") or [])
    k = 2
    while f"LABELS{k}" in point:  # more than 255 points continue in LABELS2, LABELS3, ...
        labels += list(_param(point, f"LABELS{k}") or [])
        k += 1
    return [str(lab).strip() for lab in labels]


def _screen_up(point: dict) -> str | None:
    val = _param(point, "Y_SCREEN")
    if not val:
        return None
    axis = str(val[0]).strip().upper().lstrip("+-")
    return axis if axis in ("Y", "Z") else None


def read_c3d(path: str | os.PathLike, up_axis: str | None = None) -> Capture:
    """Read the labelled markers of a C3D file into a :class:`Capture` (metres, Z-up, NaN where missing)."""
    import ezc3d

    p = Path(path)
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
        non_marker |= {str(v).strip() for v in (_param(point, grp) or [])}
    keep = np.array([is_marker_label(lab, non_marker) for lab in labels], dtype=bool)
    if not keep.any():
        raise InputError(p, "POINT:LABELS", "no labelled markers (only model outputs or unlabelled points)")

    xyz = pts[:3, keep, :].transpose(2, 1, 0)  # (F, M, 3)
    residuals = c["data"].get("meta_points", {}).get("residuals")
    missing = np.isnan(xyz).any(axis=-1) | np.all(xyz == 0.0, axis=-1)
    if residuals is not None and np.size(residuals):
        missing |= np.asarray(residuals)[0, keep, :].T < 0

    units = _param(point, "UNITS")
    units = str(units[0]).strip() if units else "mm"
    scale = unit_scale(units, p, "POINT:UNITS")

    fps = float(c["header"]["points"]["frame_rate"])
    if not fps > 0:
        rate = _param(point, "RATE")
        fps = float(rate[0]) if rate else 0.0
    if not fps > 0:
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
