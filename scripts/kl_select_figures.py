"""Render the docs figures of kl-select (docs/img/kl_*.png) from a selection JSON written by `cmu-occlu kl-select`.

    python scripts/kl_select_figures.py selection.json [docs/img]
"""
import json
import sys
from pathlib import Path

from occlu.analysis.kl_select import plot_selection, selection_table


def main(argv):
    sel = json.loads(Path(argv[0]).read_text())
    out = Path(argv[1] if len(argv) > 1 else "docs/img")
    out.mkdir(parents=True, exist_ok=True)
    for which in ("all", "markers", "gaps", "ranking"):
        name = "kl_selection.png" if which == "all" else f"kl_{which}.png"
        print("wrote", plot_selection(sel, out / name, which=which))
    print(selection_table(sel))


if __name__ == "__main__":
    main(sys.argv[1:])
