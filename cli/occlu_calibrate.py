"""`cmu-occlu calibrate`: fit the physical model's parameters to real captures' occlusion statistics (issue 14)."""
from __future__ import annotations

import json
from pathlib import Path

import click

from cli.common import ListOption, force_option, quiet_option, refuse_overwrite, user_errors


@click.command("calibrate")
@click.option("--reference", "references", cls=ListOption, required=True,
              help="References to fit on: shipped names (sfu, squat, ...) or stats JSON files (several after one "
                   "flag are fine).")
@click.option("--holdout", cls=ListOption, help="References scored with the fitted parameters but not fitted on.")
@click.option("--loro", is_flag=True, help="Also leave each --reference out in turn: fit on the others, score on it "
              "(the cross-validation table).")
@click.option("--rigs", cls=ListOption, help="The rig family searched over: preset names, rig YAMLs, folders of "
              "them (e.g. from sample-rigs) or globs. Default: rig4 rig6 floor8 rig8 (kl-select's best four on CMU motion).")
@click.option("--motions", cls=ListOption, help="Motion files, folders or globs (default: the built-in motions).")
@click.option("--reference-motions", "reference_motions", multiple=True, metavar="REF=PATH[,PATH...]",
              help="A reference's own motions (files, folders or globs, comma-separated): it is scored on those "
                   "(e.g. sfu=jogs/), the other references on --motions. Repeatable.")
@click.option("--arm-abduction", "arm_abduction", type=float, default=0.0, show_default=True,
              help="Turn both upper arms this many degrees away from the trunk in every posed frame (a pose "
                   "experiment; docs/visibility.md, the inner elbows).")
@click.option("--max-motions", type=int, default=6, show_default=True, help="Motions in the sample (drawn with --seed).")
@click.option("--window", type=int, default=240, show_default=True, help="Frames per motion window.")
@click.option("--windows-per-motion", type=int, default=1, show_default=True)
@click.option("--bodies", type=int, default=2, show_default=True, help="Bank bodies in the sample.")
@click.option("--fps", type=float, default=120.0, show_default=True, help="Simulation frame rate.")
@click.option("--budget", type=int, default=60, show_default=True, help="Evaluations of the search (per fit).")
@click.option("--population", type=int, default=8, show_default=True, help="Candidates per generation.")
@click.option("--objective", type=click.Choice(["all", "total", "rate"]), default="all", show_default=True,
              help="What is minimised per reference: kl-select's KL marker + KL gap ('total': blind to how many "
                   "markers are lost) plus, with 'all', the per-frame occluded-ratio KL (sees the rate), plus, "
                   "with 'rate', |log(simulated missing share / the reference's)|.")
@click.option("--rate-weight", type=float, default=1.0, show_default=True,
              help="With --objective rate: the weight of |log(simulated / real missing share)|.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--markers", "marker_layout", default="production56", show_default=True)
@click.option("--backend", type=click.Choice(["numba", "embree"]), default="numba", show_default=True)
@click.option("--state", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="State file (JSON): every evaluation is appended; with --resume an interrupted fit goes on.")
@click.option("--resume", is_flag=True, help="Continue from --state (same settings).")
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Parameter YAML for `cmu-occlu generate --sim-params`.")
@click.option("--json", "json_out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The full report (every score, the leave-one-out rows).")
@force_option
@quiet_option
@user_errors
def calibrate(references, holdout, loro, rigs, motions, reference_motions, arm_abduction, max_motions, window,
              windows_per_motion, bodies, fps, budget, population, objective, rate_weight, seed, marker_layout, backend,
              state, resume, out, json_out, force, quiet):
    """Fit the physical model (marker sphere rays, normal angle, 2D merge, rig family, flicker) to real captures by
    minimising kl-select's KL (per-marker + gap durations, + the occluded ratio with --objective all), and write
    the parameters as YAML for `generate --sim-params`."""
    from occlu.analysis.calibrate import CalibrateConfig, loro_table, run_calibration, targets
    from occlu.core.errors import InputError
    from occlu.visibility.physical import SimParams, save_sim_params

    for dest, opt in ((out, "--out"), (json_out, "--json")):
        if dest is not None and not dest.parent.is_dir():
            raise InputError(dest, opt, f"folder {dest.parent} does not exist")
    refuse_overwrite(force, out, option="--out")
    refuse_overwrite(force, json_out, option="--json")
    if resume and state is None:
        raise InputError(None, "--resume", "needs --state")
    kw = {"rigs": list(rigs)} if rigs else {}
    per_ref: dict[str, list[str]] = {}
    for item in reference_motions:
        name, sep, paths = item.partition("=")
        if not sep or not name.strip() or not paths.strip():
            raise InputError(None, "--reference-motions", f"expected REF=PATH[,PATH...], got {item!r}")
        per_ref.setdefault(name.strip(), []).extend(p for p in paths.split(",") if p)
    cfg = CalibrateConfig(references=list(references), holdout=list(holdout), motions=list(motions),
                          max_motions=max_motions, window=window, windows_per_motion=windows_per_motion, bodies=bodies,
                          fps=fps, seed=seed, budget=budget, population=population, objective=objective,
                          rate_weight=rate_weight,
                          marker_layout=marker_layout, reference_motions=per_ref, arm_abduction_deg=arm_abduction,
                          backend=backend, **kw)
    report = run_calibration(cfg, state=state, resume=resume, progress=not quiet, loro=loro)
    params = SimParams.from_dict(report["params"])
    fit = {"references": list(references), "objective": objective, "score": round(report["best"]["score"], 4),
           "per_reference": report["best"]["per_reference"], "evaluations": report["evaluations"],
           "budget": budget, "seed": seed, "sample_frames": report["sample"]["frames"],
           "seconds": report["seconds"]}
    save_sim_params(params, out, extra={"fit": json.loads(json.dumps(fit))},
                    header="# written by `cmu-occlu calibrate` (docs/visibility.md); read by generate --sim-params")
    if json_out:
        from occlu.core.atomic import write_json

        write_json(json_out, report)
    click.echo(f"fitted on {', '.join(references)}: mean objective ({objective}) {report['best']['score']:.3f} "
               f"({report['evaluations']} evaluations, {report['sample']['frames']} frames, {report['seconds']:.0f} s)")
    for name, row in report["assessment"].items():
        a, b, c = row["holden"], row["centre_ray"], row["calibrated"]
        click.echo(f"  {name:<10} ({row['role']}): KL total random {a['kl_total']:.3f}, centre ray "
                   f"{b['kl_total']:.3f}, calibrated {c['kl_total']:.3f}")
    if loro:
        click.echo(loro_table(report))
        for held, t in targets(report).items():
            click.echo(f"  {held}: total <= 0.5 x random: {t['total_half_of_random']}; "
                       f"per-marker below random: {t['marker_below_random']}")
    click.echo(f"wrote {out}" + (f" and {json_out}" if json_out else ""))
