"""SFU Motion Capture Database text export reader.

Layout (tab-separated): line 1 blank; line 2 the header ``Frames<TAB>Subject0005:ARIEL X<TAB>... Y<TAB>... Z<TAB><TAB>...``
(each marker = X, Y, Z columns + one empty separator column); then one row per frame, frame index first. Millimetres,
Y-up; gaps are exact ``0 0 0`` triplets (non-finite or absurd values count as gaps too). The rate is not in the file: the SFU database records at 120 Hz.

The header declares the markers; every data row must hold their columns, which is checked on all rows before the
array is allocated (a header naming 32,000 markers over three short rows is a one-line error, not a huge
allocation).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError
from occlu.core.capture import Capture, finish, missing_mask
from occlu.core.marker_names import normalise_labels
from occlu.core.units import DEFAULT_FPS, unit_scale
from occlu.formats.c3d import MAX_RATE_HZ, implausible

SFU_FPS = DEFAULT_FPS


def read_sfu_txt(path: str | os.PathLike, fps: float = SFU_FPS, up_axis: str | None = None,
                 units: str = "mm") -> Capture:
    p = Path(path)
    if not (np.isfinite(fps) and 0 < fps <= MAX_RATE_HZ):
        raise InputError(p, "fps", f"{fps} is not a frame rate")
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise InputError(p, None, err.strerror or "cannot read") from None
    lines = text.splitlines()
    # header = first non-blank line
    hi = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if hi is None:
        raise InputError(p, "header", "empty file")
    header = lines[hi].split("\t")
    if header[0].strip().lower() != "frames":
        raise InputError(p, "header", f"expected 'Frames' as the first column, got {header[0].strip()[:30]!r}")
    # marker columns: every 'NAME X' followed by 'NAME Y', 'NAME Z'
    cols, labels = [], []
    for j, h in enumerate(header):
        h = h.strip()
        if h.endswith(" X") and j + 2 < len(header):
            base = h[:-2]
            if header[j + 1].strip() != base + " Y" or header[j + 2].strip() != base + " Z":
                raise InputError(p, "header", f"marker {base!r}: X not followed by Y and Z columns")
            cols.append(j)
            labels.append(base)
    if not labels:
        raise InputError(p, "header", "no marker columns ('<name> X', '<name> Y', '<name> Z')")
    rows = [ln for ln in lines[hi + 1:] if ln.strip()]
    if not rows:
        raise InputError(p, "frames", "no data rows")
    idx = np.array([[c, c + 1, c + 2] for c in cols]).ravel()
    need = int(idx[-1]) + 1
    for r, ln in enumerate(rows):  # before allocating: every row must hold the header's markers
        n_cols = ln.count("\t") + 1
        if n_cols < need:
            raise InputError(p, f"line {hi + 2 + r}", f"{n_cols} columns, but the header's {len(labels)} markers "
                                                      f"need at least {need} (a truncated or forged file)")
    data = np.empty((len(rows), len(idx)), dtype=np.float64)
    for r, ln in enumerate(rows):
        cells = ln.split("\t")
        try:
            data[r] = [float(cells[k]) if cells[k].strip() else np.nan for k in idx]
        except ValueError:
            raise InputError(p, f"line {hi + 2 + r}", "non-numeric marker coordinate") from None
    xyz = data.reshape(len(rows), len(labels), 3)
    scale = unit_scale(units, p, "units")
    miss = missing_mask(xyz, zero_is_missing=True) | implausible(xyz, scale)
    up = (up_axis or "Y").upper()
    pos, vis = finish(xyz, miss, scale, up)
    return Capture(marker_names=normalise_labels(labels), positions=pos, visible=vis, fps=float(fps),
                   source=str(p), labels=labels, units=units, up_axis=up)
