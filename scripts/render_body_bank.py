#!/usr/bin/env python
"""Render docs/img/body_bank.png: a selection of the embedded bank bodies, rest pose, front view."""
from __future__ import annotations

import argparse
from pathlib import Path

from occlu.body.bank import list_bodies, load_body
from occlu.viz.render import render_bodies

DEFAULT = ["neutral_m", "neutral_f", "adult01_m", "adult07_f", "adult15_f", "child01_m", "child00_f",
           "teen00_m", "elderly00_f", "heavy_m", "athletic_m", "tall_m", "short_f"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "img" / "body_bank.png")
    ap.add_argument("--bodies", nargs="*", default=None, help=f"bank names (default: a selection of {len(DEFAULT)})")
    ap.add_argument("--view", default="front", choices=["front", "back", "side"])
    args = ap.parse_args()
    names = args.bodies or [n for n in DEFAULT if n in list_bodies()]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    render_bodies([load_body(n) for n in names], path=args.out, view=args.view)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
