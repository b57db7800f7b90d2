#!/usr/bin/env python
"""Install a trained checkpoint as the packaged default model (solver/default_model.pt), without the optimiser
state that only `mocap-solve train --resume` needs.

    python scripts/ship_model.py model.pt
"""
from __future__ import annotations

import argparse
from pathlib import Path

from solver.checkpoint import export_for_inference

TARGET = Path(__file__).resolve().parents[1] / "solver" / "default_model.pt"

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--out", type=Path, default=TARGET)
    a = ap.parse_args()
    ck = export_for_inference(a.checkpoint, a.out)
    v = ck["training"].get("validation") or {}
    print(f"wrote {a.out} ({a.out.stat().st_size / 1e6:.2f} MB): epochs {ck['training'].get('epochs')}, "
          f"val JPE {v.get('jpe_cm', float('nan')):.3f} cm, JOE {v.get('joe_deg', float('nan')):.2f} deg")
