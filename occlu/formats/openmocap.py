"""OpenMoCap sequence files (``.npz``, one sequence per file): ``M1`` input markers (T, 56, 3) in metres with exact
zeros where occluded, production-56 order; the official test files are SMPL (Y-up), ours Z-up."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from occlu.core.capture import Capture, detect_up_axis, finish, missing_mask
from occlu.core.errors import InputError
from occlu.core.units import DEFAULT_FPS
from occlu.formats.c3d import MAX_RATE_HZ, implausible


def read_openmocap_npz(path: str | os.PathLike, fps: float | None = None, up_axis: str | None = None) -> Capture:
    """OpenMoCap sequence npz: ``M1`` (T, 56, 3) input markers with exact zeros where occluded, production-56 order.

    Units are metres. The rate is read from an ``fps`` entry when present, else 120 Hz (CMU). The up axis is detected
    from the data (OpenMoCap's own files come from SMPL bodies, Y-up; ours are Z-up) unless given.
    """
    from occlu.core.marker_names import PRODUCTION56

    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            if "M1" not in z.files:
                raise InputError(p, "M1", f"missing (entries: {', '.join(z.files) or 'none'})")
            m1 = np.asarray(z["M1"], dtype=np.float64)
            rate = float(z["fps"]) if "fps" in z.files else None
    except InputError:
        raise
    except Exception as err:  # zipfile/pickle errors of a non-npz file
        raise InputError(p, None, f"not a readable npz file ({err.__class__.__name__})") from None
    if rate is not None and not (np.isfinite(rate) and 0 < rate <= MAX_RATE_HZ):
        raise InputError(p, "fps", f"{rate} is not a frame rate")
    if m1.ndim != 3 or m1.shape[2] != 3 or m1.shape[0] == 0:
        raise InputError(p, "M1", f"expected shape (T, 56, 3), got {m1.shape}")
    if m1.shape[1] != len(PRODUCTION56):
        raise InputError(p, "M1", f"expected {len(PRODUCTION56)} production-56 markers, got {m1.shape[1]}")
    miss = missing_mask(m1) | implausible(m1)
    tmp = m1.copy()
    tmp[miss] = np.nan
    up = (up_axis or detect_up_axis(tmp, default="Z")).upper()
    pos, vis = finish(m1, miss, 1.0, up)
    rate = fps if fps is not None else (rate if rate else DEFAULT_FPS)
    return Capture(marker_names=list(PRODUCTION56), positions=pos, visible=vis, fps=float(rate), source=str(p),
                   labels=list(PRODUCTION56), units="m", up_axis=up)
