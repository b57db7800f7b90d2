"""`cmu-occlu stats FILES... [--out stats.json] [--plot stats.png]`: occlusion statistics of marker captures."""
from __future__ import annotations

from pathlib import Path

import click

from cli.common import force_option, quiet_option, refuse_overwrite, user_errors
from occlu.core.atomic import atomic_path, write_json


@click.command("stats")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), help="Write the statistics JSON here.")
@click.option("--plot", "plot", type=click.Path(dir_okay=False, path_type=Path), help="Render a PNG summary here.")
@click.option("--fps", type=float, default=None,
              help="Frame rate for files that do not store one (SFU text: default 120).")
@click.option("--title", default=None, help="Plot title.")
@force_option
@quiet_option
@user_errors
def stats(files, out, plot, fps, title, force, quiet):
    """Occlusion statistics of FILES (.c3d, SFU .txt, .trc, OpenMoCap .npz, our .h5): per-marker occlusion
    probability, gap durations (seconds, interior vs start/end of take), per-frame occluded ratio, body regions."""
    from occlu.analysis.stats import stats_from_files

    refuse_overwrite(force, out, option="--out")
    refuse_overwrite(force, plot, option="--plot")
    result = stats_from_files(files, fps=fps, progress=not quiet)
    if out:
        write_json(out, result)
    if plot:
        from occlu.viz.stats_plot import plot_stats
        with atomic_path(plot, plot.suffix or ".png") as tmp:
            plot_stats(result, tmp, title=title)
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
