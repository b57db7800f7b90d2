"""`cmu-occlu stats FILES... [--out stats.json] [--plot stats.png]`: occlusion statistics of marker captures.

With ``--reference`` the plot compares FILES (a simulation) with real references side by side (per-marker bars in
body order, region shares, gap durations), optionally with a random baseline (``--baseline``) and an earlier
simulation (``--before``: a before/after figure)."""
from __future__ import annotations

from pathlib import Path

import click

from cli.common import force_option, quiet_option, refuse_overwrite, user_errors
from occlu.core.atomic import atomic_path, write_json


def _stats_of(files, fps, quiet) -> dict:
    """FILES' statistics: computed from captures, or read when FILES is one stats JSON."""
    from occlu.analysis.stats import stats_from_files

    if len(files) == 1 and files[0].suffix.lower() == ".json":
        from occlu.analysis.reference import load_reference
        return load_reference(files[0])
    from occlu.core.errors import InputError
    for f in files:
        if f.suffix.lower() == ".json":
            raise InputError(f, None, "a stats JSON must be the only input")
    return stats_from_files(files, fps=fps, progress=not quiet)


@click.command("stats")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), help="Write the statistics JSON here.")
@click.option("--plot", "plot", type=click.Path(dir_okay=False, path_type=Path), help="Render a PNG summary here.")
@click.option("--fps", type=float, default=None,
              help="Frame rate for files that do not store one (SFU text: default 120).")
@click.option("--title", default=None, help="Plot title.")
@click.option("--reference", "references", multiple=True,
              help="Compare with real reference(s): shipped names or stats JSONs, repeatable or a comma list. "
                   "Prints the KL of FILES against each; --plot draws the side-by-side comparison.")
@click.option("--baseline", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="With --reference: a stats JSON of random occlusion (or any other) drawn as the baseline.")
@click.option("--before", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="With --reference: a stats JSON of an earlier simulation; the plot shows before and after (FILES).")
@click.option("--label", default=None, help="Name of FILES in the comparison (default: simulated / after).")
@click.option("--plot-body", "plot_body", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Per-marker occlusion on a body silhouette (PNG, front and back): FILES, and with --reference "
                   "the production references, --before and --baseline beside it.")
@force_option
@quiet_option
@user_errors
def stats(files, out, plot, fps, title, references, baseline, before, label, plot_body, force, quiet):
    """Occlusion statistics of FILES (.c3d, SFU .txt, .trc, OpenMoCap .npz, our .h5, or one stats .json):
    per-marker occlusion probability, gap durations (seconds, interior vs start/end of take), per-frame occluded
    ratio, body regions."""
    from occlu.core.errors import InputError

    refuse_overwrite(force, out, option="--out")
    refuse_overwrite(force, plot, option="--plot")
    refuse_overwrite(force, plot_body, option="--plot-body")
    if (baseline or before) and not references:
        raise InputError(None, "--baseline/--before", "need --reference")
    refs = extra = None
    if references:
        from occlu.analysis.reference import load_reference, load_references
        refs = load_references(list(references))
        extra = {k: load_reference(v) for k, v in (("baseline", baseline), ("before", before)) if v}
    result = _stats_of(files, fps, quiet)
    if out:
        write_json(out, result)
    if plot and refs is None:
        from occlu.viz.stats_plot import plot_stats
        with atomic_path(plot, plot.suffix or ".png") as tmp:
            plot_stats(result, tmp, title=title)
    t = result["totals"]
    g = t["interior_gap_s"]
    click.echo(f"{t['takes']} take(s), {t['frames']} frames ({t['duration_s']:.1f} s), "
               f"{len(result['markers']['names'])} markers: {100 * t['missing_frac']:.2f} % missing; "
               f"{t['n_interior_gaps']} interior gaps (median {g['median'] or 0:.3f} s, max {g['max'] or 0:.3f} s), "
               f"{t['n_edge_gaps']} edge gaps")
    names = result["markers"]["names"]
    probs = result["markers"]["occlusion_probability"]
    worst = sorted(zip(names, probs), key=lambda kv: -kv[1])[:5]
    click.echo("worst markers: " + ", ".join(f"{n} {100 * p:.1f} %" for n, p in worst if p > 0))
    if refs is not None:
        _compare(result, refs, extra, plot, title, label)
    if plot_body:
        _body(result, refs or [], extra or {}, plot_body, title, label)
    for dest in (out, plot, plot_body):
        if dest:
            click.echo(f"wrote {dest}")


def _compare(result, refs, extra, plot, title, label) -> None:
    """KL of FILES (and --before/--baseline) against each reference, and the comparison plot."""
    from occlu.analysis.kl_select import compare_stats
    from occlu.core.errors import InputError

    rows = [("before", extra["before"])] if "before" in extra else []
    rows.append((label or ("after" if "before" in extra else "simulated"), result))
    if "baseline" in extra:
        rows.append(("baseline", extra["baseline"]))
    click.echo(f"{'KL vs reference':<22} {'level':<7} " + " ".join(f"{n[:14]:>14}" for n, _ in rows)
               + "   (marker + gap = total)")
    for name, ref in refs:
        cells = []
        for _, st in rows:
            try:
                r = compare_stats(ref, st)
                cells.append(f"{r['kl_marker']:.2f}+{r['kl_gap']:.2f}={r['kl_total']:.2f}")
            except InputError as err:
                cells.append(f"- ({err.field})")
        from occlu.analysis.reference import reference_level
        click.echo(f"{name[:22]:<22} {reference_level(ref):<7} " + " ".join(f"{c:>14}" for c in cells))
    if plot:
        from occlu.viz.stats_plot import plot_before_after, plot_real_vs_sim
        if "before" in extra:
            plot_before_after(refs, extra["before"], result, plot, random=extra.get("baseline"),
                              labels=("before", label or "after"), title=title)
        else:
            plot_real_vs_sim(refs, result, plot, random=extra.get("baseline"), sim_label=label or "simulated",
                             title=title)


def _body(result, refs, extra, plot_body, title, label) -> None:
    from occlu.viz.stats_plot import plot_body_occlusion, series_from_stats

    series = [series_from_stats(st, f"real: {name}", "real") for name, st in refs]
    if "before" in extra:
        series.append(series_from_stats(extra["before"], "before", "before"))
    series.append(series_from_stats(result, label or ("after" if "before" in extra else "FILES"), "sim"))
    if "baseline" in extra:
        series.append(series_from_stats(extra["baseline"], "baseline", "random"))
    plot_body_occlusion(series, plot_body, title=title)
