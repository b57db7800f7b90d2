"""`cmu-occlu oversample IN.h5 OUT.h5`: balance the rare heavily-occluded frames or sequences of a dataset."""
from __future__ import annotations

from pathlib import Path

import click

from cli.common import quiet_option, user_errors


@click.command("oversample")
@click.argument("in_path", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("out_path", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--by", type=click.Choice(["occluded-ratio", "sequence-occluded-ratio"]), default="occluded-ratio",
              show_default=True, help="Balance frames by their occluded ratio, or sequences by their mean one.")
@click.option("--bins", default=None, help="Bin count over [0, 1] or comma-separated edges (default: 20 bins).")
@click.option("--target", type=click.Choice(["uniform", "sqrt", "none"]), default="uniform", show_default=True,
              help="Share of the weight per occupied bin: equal (uniform), proportional to sqrt(count), unchanged.")
@click.option("--mode", type=click.Choice(["weights", "copies"]), default="weights", show_default=True,
              help="weights: add sample_weights + frame_index (by index); copies: re-corrupted sequence copies.")
@click.option("--size", type=int, default=None, help="Length of frame_index (default: the number of frames).")
@click.option("--max-weight", type=float, default=20.0, show_default=True,
              help="Largest weight (weights mode) / copy factor (copies mode).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@click.option("--json", "json_out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the report as JSON.")
@quiet_option
@user_errors
def oversample(in_path, out_path, by, bins, target, mode, size, max_weight, seed, force, json_out, quiet):
    """Oversample the rare heavily occluded frames/sequences of IN (our HDF5) into OUT; prints the before/after
    histogram of the per-frame occluded ratio."""
    from occlu.analysis.kl_select import write_json_atomic
    from occlu.analysis.oversample import OversampleConfig, oversample as run, parse_bins, report_table

    cfg = OversampleConfig(by=by, bins=parse_bins(bins), target=target, mode=mode, size=size,
                           max_weight=max_weight, seed=seed)
    report = run(in_path, out_path, cfg, force=force, progress=not quiet)
    click.echo(report_table(report))
    extra = (f"{report['copies']} copies added, {report['sequences_after']} sequences" if mode == "copies"
             else f"weights {report['weight_min']:.3g}..{report['weight_max']:.3g}, frame_index of "
                  f"{report['frames_after']}")
    click.echo(f"{report['frames_before']} -> {report['frames_after']} frames ({extra}); wrote {out_path}")
    if json_out:
        write_json_atomic(report, json_out)
        click.echo(f"wrote {json_out}")
