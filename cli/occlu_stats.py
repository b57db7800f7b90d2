"""`cmu-occlu stats FILES... [--out stats.json] [--plot stats.png]`: occlusion statistics of marker captures."""
from __future__ import annotations

import json
import os
from pathlib import Path

import click

from cli.common import quiet_option, user_errors


def write_json_atomic(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=1)
            f.write("\n")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@click.command("stats")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), help="Write the statistics JSON here.")
@click.option("--plot", "plot", type=click.Path(dir_okay=False, path_type=Path), help="Render a PNG summary here.")
@click.option("--fps", type=float, default=None,
              help="Frame rate for files that do not store one (SFU text: default 120).")
@click.option("--title", default=None, help="Plot title.")
@quiet_option
@user_errors
def stats(files, out, plot, fps, title, quiet):
    """Occlusion statistics of FILES (.c3d, SFU .txt, .trc, OpenMoCap .npz, our .h5): per-marker occlusion
    probability, gap durations (seconds, interior vs start/end of take), per-frame occluded ratio, body regions."""
    from occlu.stats import stats_from_files

    result = stats_from_files(files, fps=fps, progress=not quiet)
    if out:
        write_json_atomic(result, out)
    if plot:
        from occlu.stats_plot import plot_stats
        plot_stats(result, plot, title=title)
    t = result["totals"]
    g = t["interior_gap_s"]
    click.echo(f"{t['takes']} take(s), {t['frames']} frames ({t['duration_s']:.1f} s), "
               f"{len(result['markers']['names'])} markers: {100 * t['missing_frac']:.2f} % missing; "
               f"{t['n_interior_gaps']} interior gaps (median {g['median']:.3f} s, max {g['max']:.3f} s), "
               f"{t['n_edge_gaps']} edge gaps")
    names = result["markers"]["names"]
    probs = result["markers"]["occlusion_probability"]
    worst = sorted(zip(names, probs), key=lambda kv: -kv[1])[:5]
    click.echo("worst markers: " + ", ".join(f"{n} {100 * p:.1f} %" for n, p in worst if p > 0))
    for dest in (out, plot):
        if dest:
            click.echo(f"wrote {dest}")
