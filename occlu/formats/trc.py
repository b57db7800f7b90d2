"""TRC marker reader (OpenSim / Motion Analysis track row column files).

Header rows: ``PathFileType 4 (X/Y/Z) name``; a row of keys (DataRate, CameraRate, NumFrames, NumMarkers, Units,
OrigDataRate, ...); a row of their values; the marker-name row (``Frame#  Time  M1 <tab><tab> M2 ...``); the
``X1 Y1 Z1 X2 ...`` row; then one row per frame. Empty cells (and non-finite or absurd values) are missing
samples. OpenSim files are Y-up; the up axis is taken from the data's spread of heights, falling back to Y.

Declared sizes are checked against the rows before anything is allocated: a header declaring more frames
(``NumFrames``) than the file has data rows, or more markers than its rows hold, is a one-line
:class:`~occlu.core.errors.InputError`. Rows shorter than the marker count are read with the missing trailing cells
as gaps (as OpenSim reads them), as long as the rows hold at least half of the declared coordinates.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError
from occlu.core.capture import Capture, detect_up_axis, finish, missing_mask
from occlu.core.units import unit_scale
from occlu.core.marker_names import normalise_labels
from occlu.formats.c3d import MAX_RATE_HZ, implausible


def read_trc(path: str | os.PathLike, up_axis: str | None = None) -> Capture:
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as err:
        raise InputError(p, None, err.strerror or "cannot read") from None
    if not lines or not lines[0].strip():
        raise InputError(p, "PathFileType", "empty file")
    if not lines[0].split("\t")[0].strip().startswith("PathFileType"):
        raise InputError(p, "PathFileType", "first line must start with 'PathFileType'")
    if len(lines) < 5:
        raise InputError(p, "header", "truncated header (needs 5 header rows)")
    keys = [k.strip() for k in lines[1].split("\t")]
    vals = [v.strip() for v in lines[2].split("\t")]
    meta = dict(zip(keys, vals))
    try:
        fps = float(meta.get("DataRate") or meta.get("CameraRate"))
    except (TypeError, ValueError):
        raise InputError(p, "DataRate", f"not a number: {meta.get('DataRate')!r}") from None
    if not (np.isfinite(fps) and 0 < fps <= MAX_RATE_HZ):
        raise InputError(p, "DataRate", f"{fps:g} is not a frame rate")
    units = meta.get("Units", "mm") or "mm"
    scale = unit_scale(units, p, "Units")
    name_cells = lines[3].split("\t")
    if len(name_cells) < 3 or not name_cells[0].strip().lower().startswith("frame"):
        raise InputError(p, "marker names", "row 4 must be 'Frame#<TAB>Time<TAB><marker>...'")
    labels = [c.strip() for c in name_cells[2:] if c.strip()]
    if not labels:
        raise InputError(p, "marker names", "no markers")
    n_declared = meta.get("NumMarkers")
    if n_declared and n_declared.isdigit() and int(n_declared) != len(labels):
        raise InputError(p, "NumMarkers", f"header says {n_declared}, name row has {len(labels)}")
    rows = [ln for ln in lines[5:] if ln.strip()]
    if not rows:
        raise InputError(p, "NumFrames", "no data rows")
    M = len(labels)
    _check_sizes(p, meta.get("NumFrames"), rows, M)
    data = np.full((len(rows), M * 3), np.nan)
    for r, ln in enumerate(rows):
        cells = ln.split("\t")[2:2 + 3 * M]
        try:
            vals_r = [float(c) if c.strip() else np.nan for c in cells]
        except ValueError:
            raise InputError(p, f"line {6 + r}", "non-numeric coordinate") from None
        data[r, :len(vals_r)] = vals_r
    xyz = data.reshape(len(rows), M, 3)
    miss = missing_mask(xyz, zero_is_missing=False) | implausible(xyz, scale)
    up = (up_axis or detect_up_axis(np.where(miss[..., None], np.nan, xyz), default="Y")).upper()
    pos, vis = finish(xyz, miss, scale, up)
    return Capture(marker_names=normalise_labels(labels), positions=pos, visible=vis, fps=fps, source=str(p),
                   labels=labels, units=units, up_axis=up)


def _check_sizes(p: Path, n_frames: str | None, rows: list[str], markers: int) -> None:
    """InputError unless the data rows hold what the header declares: at least ``NumFrames`` rows, a row reaching
    the last marker, and at least half of the ``rows x markers x 3`` coordinate cells (so the array allocated for
    them is never far bigger than the file)."""
    if n_frames and n_frames.isdigit() and int(n_frames) > len(rows):
        raise InputError(p, "NumFrames", f"header declares {int(n_frames)} frames, the file holds {len(rows)} data "
                                         "rows (a truncated or forged file)")
    widths = [min(ln.count("\t") - 1, 3 * markers) for ln in rows]  # coordinate cells of each row
    held = -(-max(widths) // 3)
    if held < markers:
        raise InputError(p, "NumMarkers", f"{markers} markers declared, but no data row holds more than "
                                          f"{max(0, held)} (a truncated or forged file)")
    if 2 * sum(max(0, w) for w in widths) < 3 * markers * len(rows):
        raise InputError(p, "NumMarkers", f"the {len(rows)} data rows hold fewer than half of the coordinates of the "
                                          f"{markers} declared markers (a truncated or forged file)")
