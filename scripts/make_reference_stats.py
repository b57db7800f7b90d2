"""Recompute the reference occlusion statistics shipped in occlu/assets/reference_stats/ from the real captures in
../shared/data (or --data). Calls the same code as `cmu-occlu stats` and adds a provenance block taken from the data
folders' PROVENANCE.md (source path, md5, licence line).

    python scripts/make_reference_stats.py [--data ../shared/data] [--plot-dir docs/img]
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import click

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occlu.core.atomic import write_json# noqa: E402
from occlu.analysis.reference import reference_dir  # noqa: E402
from occlu.analysis.stats import stats_from_files  # noqa: E402

# name -> (path under the data folder, PROVENANCE.md to take the licence from, description)
REFERENCES = {
    "sfu": ("sfu/0005_Jogging001.txt", "sfu/PROVENANCE.md",
            "SFU Motion Capture Database trial 0005_Jogging001, production-53 markers, raw text export, 120 Hz"),
    "squat": ("c3d/nimblephysics/squat.c3d", "c3d/PROVENANCE.md",
              "production-53 full-body squats (nimblephysics data/c3d/squat.c3d), Vicon, 120 Hz"),
    "rolling": ("c3d/mocaprecovery/03_rolling.c3d", "c3d/PROVENANCE.md",
                "Qualisys 68-marker capture of rolling on the floor (numediart, Univ. of Mons), 175 Hz; lab-specific "
                "labels, so most markers fall in region 'other' (use it for gap durations)"),
}


def provenance_line(prov_md: Path, rel: str) -> str:
    name = rel.split("/", 1)[1] if rel.startswith("c3d/") else Path(rel).name
    for line in prov_md.read_text(encoding="utf-8").splitlines():
        if line.startswith(f"- `{name}`"):
            return line[2:]
    return ""


def licence_of(line: str) -> str:
    # line format: file | repo | path | HEAD | last | bytes | md5 | licence/terms || facts
    parts = line.split("||")[0].split(" | ")
    return parts[7].strip() if len(parts) > 7 else ""


@click.command()
@click.option("--data", type=click.Path(file_okay=False, path_type=Path), default=REPO.parent / "shared" / "data")
@click.option("--plot-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Also render <name>.png plots here (e.g. docs/img).")
@click.option("--only", multiple=True, help="Only these reference names.")
def main(data: Path, plot_dir: Path | None, only):
    out_dir = reference_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, (rel, prov, desc) in REFERENCES.items():
        if only and name not in only:
            continue
        src = data / rel
        if not src.is_file():
            click.echo(f"skip {name}: {src} not found", err=True)
            continue
        stats = stats_from_files([src])
        line = provenance_line(data / prov, rel)
        stats["provenance"] = {
            "name": name,
            "description": desc,
            "source": rel,
            "md5": hashlib.md5(src.read_bytes()).hexdigest(),
            "licence": licence_of(line),
            "provenance_line": line.split("||")[0].strip(),
            "made_by": "scripts/make_reference_stats.py (same code as `cmu-occlu stats`)",
        }
        write_json(out_dir / f"{name}.json", stats)
        t = stats["totals"]
        click.echo(f"{name}: {t['frames']} frames, {100 * t['missing_frac']:.2f} % missing, "
                   f"{t['n_interior_gaps']} interior gaps -> {out_dir / (name + '.json')}")
        if plot_dir:
            from occlu.viz.stats_plot import plot_stats
            plot_dir.mkdir(parents=True, exist_ok=True)
            plot_stats(stats, plot_dir / f"reference_{name}.png",
                       title=f"Reference '{name}': {desc}")


if __name__ == "__main__":
    main()
