#!/usr/bin/env python
"""Write ``solver/shape_prior.npz``: the body bank's rest-pose bone and landmark offsets that the subject
calibration's shape prior is made of (:mod:`solver.capture.shape_prior`).

    python scripts/export_shape_prior.py        # after changing the body bank or a packaged marker layout

The solver does not import the body model (its layers stop at the marker data), so it reads these numbers;
``tests/test_shape_prior.py`` checks that it equals a fresh computation, so a stale file fails the suite.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from occlu.analysis.shape_stats import bank_rest_offsets  # noqa: E402
from solver.capture.shape_prior import PRIOR_FILE  # noqa: E402


def main() -> int:
    arrays = {k: (v.astype(np.float32) if v.dtype == np.float64 else v) for k, v in bank_rest_offsets().items()}
    np.savez_compressed(PRIOR_FILE, **arrays)
    print(f"wrote {PRIOR_FILE} ({PRIOR_FILE.stat().st_size / 1024:.0f} KiB): {len(arrays['body_names'])} bodies, "
          f"layouts {', '.join(str(x) for x in arrays['layouts'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
