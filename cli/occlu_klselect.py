"""`cmu-occlu kl-select` (camera layouts closest to a real capture's occlusion) and `cmu-occlu sample-rigs`
(randomised candidate rig YAMLs)."""
from __future__ import annotations

from pathlib import Path

import click

from cli.common import ListOption, force_option, quiet_option, refuse_nonempty_dir, refuse_overwrite, user_errors


@click.command("kl-select")
@click.option("--reference", "reference", multiple=True,
              help="Shipped reference name (see docs/kl_select.md: sfu, squat, rolling, ...) or a stats JSON written "
                   "by `cmu-occlu stats`; repeatable or a comma list: several are pooled (each take weighted "
                   "equally) for the ranking and each is scored on its own. Default: sfu.")
@click.option("--leave-one-out", is_flag=True,
              help="With several references: select on all but one, score on the one left out (each in turn).")
@click.option("--candidates", cls=ListOption,
              help="Rig YAML files, folders of them (e.g. from sample-rigs), globs or preset names (repeatable; "
                   "several paths after one flag are fine). Default: the packaged presets.")
@click.argument("more_candidates", nargs=-1)
@click.option("--motions", cls=ListOption, help="Motion files, folders or globs, several after one flag (default: the built-in motions).")
@click.option("--max-motions", type=int, default=None, help="Use at most this many motions (drawn with --seed).")
@click.option("--fps", type=float, default=None, help="Simulation frame rate (default: the reference's, e.g. "
              "120 for sfu; gap durations below one frame cannot be simulated).")
@click.option("--window", type=int, default=480, show_default=True, help="Frames per motion window.")
@click.option("--windows-per-motion", type=int, default=1, show_default=True)
@click.option("--bodies", type=int, default=2, show_default=True, help="Bank bodies in the sample.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--random-part", type=float, default=0.0, show_default=True,
              help="Holden occlusion sigma added on top of the ray tracing (0 = ray-traced only).")
@click.option("--baseline-sigma", type=float, default=0.1, show_default=True,
              help="Holden occlusion sigma of the random baseline row.")
@click.option("--rank-by", type=click.Choice(["total", "marker", "region", "gap", "ratio", "all"]),
              default="total", show_default=True, help="total = KL per-marker + KL gap durations.")
@click.option("--top", type=int, default=4, show_default=True, help="Select the best k rigs.")
@click.option("--worst", type=int, default=0, show_default=True, help="Also list the k most divergent rigs.")
@click.option("--eps", type=float, default=1e-3, show_default=True, help="Smoothing added to every bin.")
@click.option("--markers", "marker_layout", default="production56", show_default=True)
@click.option("--backend", type=click.Choice(["numba", "embree"]), default="numba", show_default=True)
@click.option("--sim-params", "sim_params", default=None, metavar="FILE.yaml|physical|centre-ray",
              help="Simulate the candidates with the physical model, as `generate --sim-params` does: a parameter "
                   "YAML (e.g. from `cmu-occlu calibrate`; its layouts are ignored, the candidates are selected), "
                   "'physical' (the measured defaults) or 'centre-ray' (the default).")
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), default=Path("selection.json"),
              show_default=True, help="Selection JSON.")
@click.option("--plot", "plot", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Selection figure (PNG): per-marker occlusion, gap durations, ranking.")
@click.option("--plot-compare", "plot_compare", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Real vs simulated vs random figure (PNG): every reference, the selected mix and the random "
                   "baseline side by side (per-marker bars in body order, region shares, gap durations).")
@click.option("--plot-body", "plot_body", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Per-marker occlusion on a body silhouette (PNG, front and back): the production references, the "
                   "selected mix and the random baseline.")
@force_option
@quiet_option
@user_errors
def kl_select(reference, leave_one_out, candidates, more_candidates, motions, max_motions, fps, window,
              windows_per_motion, bodies, seed, random_part, baseline_sigma, rank_by, top, worst, eps, marker_layout,
              backend, sim_params, out, plot, plot_compare, plot_body, force, quiet):
    """Simulate each candidate camera rig on a motion sample (ray-traced occlusion) and rank the rigs by
    KL(reference || candidate) of the per-marker occlusion distribution and the gap-duration histogram."""
    from occlu.analysis.kl_select import SelectConfig, run_selection, selection_table, write_json_atomic

    from occlu.core.errors import InputError
    if not out.parent.is_dir():
        raise InputError(out, "--out", f"folder {out.parent} does not exist")
    refuse_overwrite(force, out, option="--out")
    refuse_overwrite(force, plot, option="--plot")
    refuse_overwrite(force, plot_compare, option="--plot-compare")
    refuse_overwrite(force, plot_body, option="--plot-body")
    from occlu.analysis.reference import load_references, split_specs

    sim = None
    if sim_params is not None:
        from occlu.visibility.physical import load_sim_params

        sim = load_sim_params(sim_params).to_dict()  # a bad file stops here: one line, exit 2, nothing written
    specs = split_specs(list(reference) or ["sfu"])
    load_references(specs)  # every reference checked before any simulation
    if leave_one_out and len(specs) < 2:
        raise InputError(None, "--leave-one-out", "needs at least two --reference")
    cfg = SelectConfig(reference=specs[0] if len(specs) == 1 else specs, leave_one_out=leave_one_out,
                       candidates=list(candidates) + list(more_candidates),
                       motions=list(motions), fps=fps, window=window, windows_per_motion=windows_per_motion,
                       max_motions=max_motions, bodies=bodies, seed=seed, random_part=random_part,
                       baseline_sigma=baseline_sigma, eps=eps, rank_by=rank_by, top=top, worst=worst,
                       marker_layout=marker_layout, backend=backend, sim_params=sim)
    result = run_selection(cfg, progress=not quiet)
    write_json_atomic(result, out)
    if plot:
        from occlu.viz.kl_plot import plot_selection
        plot_selection(result, plot)
    if plot_compare:
        from occlu.viz.stats_plot import plot_selection_comparison
        plot_selection_comparison(result, plot_compare)
    if plot_body:
        from occlu.viz.stats_plot import plot_selection_body
        plot_selection_body(result, plot_body)
    click.echo(selection_table(result))
    click.echo(f"{result['sample']['frames']} frames x {len(result['candidates']) + 1} simulations in "
               f"{result['seconds']:.1f} s; selected: " + ", ".join(r["layout"] for r in result["selected"]))
    for dest in (out, plot, plot_compare, plot_body):
        if dest:
            click.echo(f"wrote {dest}")


@click.command("sample-rigs")
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("-n", "--count", "n", type=int, default=20, show_default=True, help="Number of rigs.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--prefix", default="candidate", show_default=True)
@click.option("--cameras", nargs=2, type=int, default=(6, 16), show_default=True, help="Camera count range.")
@click.option("--radius", nargs=2, type=float, default=(3.0, 5.0), show_default=True, help="Ring radius (m).")
@click.option("--height", nargs=2, type=float, default=(1.8, 3.2), show_default=True, help="Camera height (m).")
@click.option("--target-height", nargs=2, type=float, default=(0.6, 1.4), show_default=True,
              help="Look-at height (m), sets the tilt.")
@click.option("--hfov", nargs=2, type=float, default=(50.0, 80.0), show_default=True,
              help="Horizontal field of view (degrees).")
@force_option
def sample_rigs(out_dir, n, seed, prefix, cameras, radius, height, target_height, hfov, force):
    """Write N randomised candidate camera rigs (YAML) into OUT_DIR, for kl-select --candidates OUT_DIR."""
    import numpy as np

    from occlu.core.errors import InputError
    from occlu.analysis.rig_sampling import RigRanges, write_candidate_rigs

    @user_errors
    def run():
        if n < 1:
            raise InputError(None, "--count", "must be at least 1")
        refuse_nonempty_dir(force, out_dir, option="OUT_DIR")
        ranges = RigRanges(count=tuple(cameras), radius=tuple(radius), height=tuple(height),
                           target_height=tuple(target_height), hfov_deg=tuple(hfov))
        try:
            ranges.validate()
        except ValueError as err:
            raise InputError(None, "ranges", str(err)) from None
        return write_candidate_rigs(out_dir, n, np.random.default_rng(seed), ranges, prefix=prefix)

    paths = run()
    click.echo(f"wrote {len(paths)} rigs to {out_dir} ({paths[0].name} .. {paths[-1].name})")
