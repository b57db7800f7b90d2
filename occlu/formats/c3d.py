"""C3D markers (ezc3d): the reader and the writers.

Reading: 
Only labelled physical markers are kept: points listed in POINT:ANGLES/FORCES/MOMENTS/POWERS/SCALARS/REACTIONS,
Plug-in-Gait model outputs (segment frames such as PELO/LFEA, CentreOfMass*) and unlabelled ``*N`` points are
skipped. A sample is missing when a coordinate is NaN, its residual is negative, or it is exactly (0, 0, 0)
(Qualisys and some exporters). ezc3d never rescales: POINT:UNITS is applied here. Files with a Y-up world (by
POINT:Y_SCREEN, or, without it, by the spread of marker heights) are rotated to Z-up.

Writing (:func:`write_c3d`): input in the library's convention (metres, Z-up, NaN = missing); the file gets the
requested units (``POINT:UNITS``, millimetres by default), missing samples as NaN coordinates with residual -1 (what
C3D readers treat as "no data"), labels = marker names, ``POINT:RATE`` = the frame rate, and the up axis recorded in
``POINT:X_SCREEN`` / ``POINT:Y_SCREEN``. :func:`write_c3d_patched` copies an existing C3D (every parameter, analog
data, unrelated points) and replaces only given samples. Files are written to a temporary name beside the target and
renamed when complete.
"""
from __future__ import annotations

import os
import re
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


# ---------------------------------------------------------------------------------------------- writing

def _screen_axes(up_axis: str) -> tuple[str, str]:
    """POINT:X_SCREEN / Y_SCREEN for a file whose up axis is ``up_axis``."""
    up = (up_axis or "Z").upper().lstrip("+")
    return "+X", ("-Y" if up == "-Y" else "+" + up[-1])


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
        c.write(tmp)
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
        c.write(tmp)
    return path
