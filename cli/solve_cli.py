"""`mocap-solve`: train, evaluate and run the OpenMoCap solver. Thin front end over ``solver``.

The group routes a first argument that is not a subcommand name to the default command ``solve`` once it is
registered (``mocap-solve in.c3d out.bvh`` == ``mocap-solve solve in.c3d out.bvh``). Subcommands import torch
lazily so ``mocap-solve --help`` stays fast.
"""
from __future__ import annotations

import os
import sys

import click

from cli.common import LazyGroup, force_option, quiet_option, refuse_overwrite, user_errors
from occlu.core.atomic import write_json

# subcommand name -> "module:attribute" of a click.Command
COMMANDS = {
    "train": "cli.solve_cli:train_cmd",
    "train-plot": "cli.solve_cli:train_plot_cmd",
    "eval": "cli.solve_cli:eval_cmd",
    "solve": "cli.solve_cli:solve_cmd",
    "view": "cli.occlu_view:solve_view",
}
DEFAULT_COMMAND = "solve"


#: the network's number format (solver.infer.PRECISIONS), for eval and solve
PRECISION_OPTION = click.option(
    "--precision", type=click.Choice(["fp32", "bf16", "auto"]), default="fp32", show_default=True,
    help="The network's number format: bf16 runs its transformer blocks in bfloat16 (faster only where the CPU has "
         "native bf16 units, AVX512_BF16 or AMX, or on a GPU); auto = bf16 where it is native, else fp32.")


#: the subject calibration's body-shape prior, for eval --mode capture and solve
SHAPE_PRIOR_OPTION = click.option(
    "--shape-prior", type=click.Choice(["off", "on", "auto"]), default="auto", show_default=True, is_flag=False,
    flag_value="on",
    help="Calibrate the subject with the body bank's shape prior: joint centres and bone frames where bodies of "
         "that shape have them, for markers placed as the packaged layouts place them (synthetic takes: JPE 2.0 -> "
         "0.9 cm). auto: only where the take's markers conform to the layouts (a second calibration where they "
         "are near them); on (also the bare flag): always; off: never. Real placements differ, and there the "
         "prior makes the skeleton fit the markers less well: auto leaves it out.")


@click.group(cls=LazyGroup, commands=COMMANDS, default=DEFAULT_COMMAND)
@click.version_option(package_name="cmu-occlu")
def main():
    """The OpenMoCap solver: gappy marker data in, skeleton motion out."""


@click.command("train")
@click.argument("data", type=click.Path(dir_okay=False))
@click.option("--out", "-o", required=True, type=click.Path(dir_okay=False), help="Checkpoint to write (.pt).")
@click.option("--val", type=click.Path(dir_okay=False), help="Validation HDF5 (default: hold out whole sequences).")
@click.option("--val-fraction", default=0.1, show_default=True, help="Share of frames held out (by sequence).")
@click.option("--epochs", default=20, show_default=True)
@click.option("--batch-size", default=256, show_default=True)
@click.option("--lr", default=1e-3, show_default=True, help="Peak learning rate (AdamW, warmup + cosine).")
@click.option("--weight-decay", default=0.01, show_default=True)
@click.option("--seed", default=0, show_default=True)
@click.option("--workers", default=1, show_default=True, help="DataLoader worker processes reading the HDF5.")
@click.option("--device", default=None, help="cpu, cuda, cuda:1 ... (default: CUDA when available).")
@click.option("--resume", is_flag=True, help="Continue from the checkpoint at --out.")
@click.option("--d-model", default=64, show_default=True)
@click.option("--heads", default=2, show_default=True)
@click.option("--pos-layers", default=4, show_default=True)
@click.option("--rot-layers", default=2, show_default=True)
@click.option("--no-chain", is_flag=True, help="Ablation: no marker-joint chain.")
@click.option("--no-decouple", is_flag=True, help="Ablation: one network, alignment from raw reference markers.")
@click.option("--no-augment", is_flag=True, help="No rotation/occlusion/shift augmentation.")
@click.option("--no-shuffle", is_flag=True, help="Frames in file order, unshuffled (deterministic checks).")
@click.option("--max-steps", type=int, default=None, help="Stop after this many optimiser steps.")
@click.option("--init", "init", type=click.Path(dir_okay=False), default=None,
              help="Fine-tune: start from this checkpoint's weights (fresh optimiser and schedule).")
@click.option("--subject-aug", is_flag=True,
              help="Per-sequence subject augmentation: markers displaced 1-3 cm along the skin, dropped markers, "
                   "body scale and proportions (docs/solver.md).")
@click.option("--subject-aug-param", "subject_params", multiple=True, metavar="KEY=VALUE",
              help="Change one subject-augmentation setting (implies --subject-aug; repeatable), e.g. "
                   "placement_max=0.02, drop_max=0, scale_sigma=0.")
@click.option("--mirror", type=click.FloatRange(0, 1), default=0.0, show_default=True,
              help="Left-right mirroring: this share of the training frames mirrored (markers and joints swap "
                   "sides; the rest pose's mirror plane is measured from the data; docs/solver.md).")
@click.option("--context", "context", default=None, metavar="SECONDS[,SECONDS...]",
              help="Temporal context: the position solver also reads the frames this many seconds before and after "
                   "each frame, e.g. 0.05,0.2 (default: per frame; with --init from a per-frame model the context "
                   "layer starts at zero; docs/solver.md, \"Temporal context\").")
@click.option("--log-every", type=int, default=0, show_default=True,
              help="Also a metrics row every N steps (OUT.metrics.csv; per epoch always).")
@click.option("--micro-batches", type=click.IntRange(min=1), default=None,
              help="On a CPU: each batch as N micro-batches side by side, one torch thread each (default: torch's "
                   "thread count; 1: one pass with every thread). One process only, not under torchrun.")
@click.option("--precision", type=click.Choice(["fp32", "bf16"]), default="fp32", show_default=True,
              help="The transformer blocks' number format while training (weights, optimiser and losses stay fp32); "
                   "on these 2-core CPUs with native bf16 a training step in bf16 measured slower than fp32.")
@force_option
@quiet_option
@user_errors
def train_cmd(data, out, val, val_fraction, epochs, batch_size, lr, weight_decay, seed, workers, device, resume,
              d_model, heads, pos_layers, rot_layers, no_chain, no_decouple, no_augment, no_shuffle, max_steps, init,
              subject_aug, subject_params, mirror, context, log_every, micro_batches, precision, force, quiet):
    """Train the solver on DATA (an HDF5 dataset from `cmu-occlu generate`) and write a checkpoint.

    Metrics go beside it (OUT.metrics.csv, OUT.metrics.png at the end, OUT.tb/ when tensorboard is installed);
    `mocap-solve train-plot OUT.metrics.csv` draws the curves of a running job.

    Data-parallel on N processes: `torchrun --standalone --nproc_per_node N --no-python mocap-solve train DATA
    --out model.pt` (gloo on CPU, nccl on CUDA; each rank reads its share of the sequences, rank 0 writes)."""
    from solver.augment import SubjectAugment
    from solver.context import parse_seconds
    from solver.model import SolverConfig
    from solver.train import TrainConfig, train

    _exists(data)
    if val:
        _exists(val)
    if init:
        _exists(init)
    if not resume:
        refuse_overwrite(force, out, option="--out")
    try:
        offsets = parse_seconds(context) if context is not None else ()
    except ValueError as err:
        raise click.BadParameter(str(err), param_hint="--context") from None
    mcfg = SolverConfig(d_model=d_model, heads=heads, pos_layers=pos_layers, rot_layers=rot_layers,
                        chain=not no_chain, decouple=not no_decouple, context=offsets)
    cfg = TrainConfig(data=data, out=out, val=val, val_fraction=val_fraction, epochs=epochs, batch_size=batch_size,
                      lr=lr, weight_decay=weight_decay, seed=seed, workers=workers, device=device, resume=resume,
                      augment=not no_augment, shuffle=not no_shuffle, max_steps=max_steps, model=mcfg, init=init,
                      subject_augment=SubjectAugment.from_settings(subject_params)
                      if subject_aug or subject_params else None, log_every=log_every,
                      micro_batches=micro_batches, precision=precision, mirror=mirror)
    res = train(cfg, progress=not quiet)
    if res["rank"] != 0:  # under torchrun rank 0 reports
        return
    v = res["validation"]
    tail = f", val JPE {v['jpe_cm']:.3f} cm, JOE {v['joe_deg']:.2f} deg" if v else ""
    ranks = f" x {res['world_size']} ranks" if res["world_size"] > 1 else ""
    click.echo(f"wrote {out}: {res['epochs']} epochs, {res['steps']} steps, {res['seconds']:.0f} s on "
               f"{res['device']}{ranks}{tail}")


@click.command("train-plot")
@click.argument("metrics", type=click.Path(dir_okay=False))
@click.option("--out", "-o", type=click.Path(dir_okay=False), default=None,
              help="PNG to write (default: METRICS with .png).")
@user_errors
def train_plot_cmd(metrics, out):
    """Draw the curves of a training metrics CSV (OUT.metrics.csv; a running job's too) into a PNG."""
    from solver.metrics import plot_metrics

    _exists(metrics)
    click.echo(f"wrote {plot_metrics(metrics, out)}")


@click.command("eval")
@click.argument("data", type=click.Path(dir_okay=False))
@click.option("--model", "-m", "model_path", type=click.Path(dir_okay=False),
              help="Checkpoint (.pt); default: the packaged model (solver/default_model.pt).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Also write the metrics as JSON here.")
@click.option("--mode", type=click.Choice(["frame", "capture"]), default="frame", show_default=True,
              help="frame: the network alone, per frame; capture: each sequence through the capture-level solve "
                   "(calibration, kinematic fit, auto fills), as `mocap-solve INPUT` solves a real take.")
@click.option("--batch-size", default=2048, show_default=True)
@click.option("--device", default=None, help="cpu, cuda ... (default: CUDA when available).")
@PRECISION_OPTION
@SHAPE_PRIOR_OPTION
@force_option
@quiet_option
@user_errors
def eval_cmd(data, model_path, json_path, mode, batch_size, device, precision, shape_prior, force, quiet):
    """Evaluate a checkpoint on DATA: JPE, JOE, occluded/shifted marker errors, by occlusion severity."""
    from occlu.core.errors import InputError
    from solver.capture.solve import default_model_path
    from solver.checkpoint import load_checkpoint
    from solver.evaluate import check_compatible, evaluate, format_table
    from solver.infer import pick_device

    _exists(data)
    refuse_overwrite(force, json_path, option="--json")
    dev = pick_device(device)
    if mode != "capture" and click.get_current_context().get_parameter_source("shape_prior") \
            != click.core.ParameterSource.DEFAULT:
        raise InputError(None, "--shape-prior", "the shape prior is part of the capture-level solve: use it with "
                                                "--mode capture")
    model_path = model_path or str(default_model_path())
    model, ck = load_checkpoint(model_path, dev)
    check_compatible(ck, data)
    result = evaluate(model, data, batch_size=batch_size, device=dev, progress=not quiet, mode=mode, checkpoint=ck,
                      precision=precision, shape_prior=shape_prior)
    result["model"] = os.path.abspath(model_path)
    click.echo(format_table(result))
    if json_path:
        write_json(json_path, result)


def _exists(path):
    if not os.path.exists(path):
        raise FileNotFoundError(2, "No such file or directory", path)


@click.command("solve")
@click.argument("paths", nargs=-1, required=True, metavar="INPUT [OUTPUT.bvh] | INPUT... --out-dir DIR")
@click.option("--out-dir", type=click.Path(file_okay=False), default=None,
              help="Solve every INPUT (files, folders, globs) into this folder: NAME.bvh per take (see --also), "
                   "summary.csv and summary.json.")
@click.option("--also", type=click.Choice(["filled", "npz"]), multiple=True,
              help="With --out-dir: also write NAME_filled.c3d / NAME.npz per take (repeatable).")
@click.option("--model", "-m", "model_path", type=click.Path(dir_okay=False),
              help="Checkpoint (.pt); default: the packaged model (solver/default_model.pt).")
@click.option("--fill", "fill", type=click.Choice(["auto", "kinematic", "regression", "rigid", "spline", "pattern",
                                                   "linear", "network"]), default="auto", show_default=True,
              help="Gap fill: auto = per gap, the method the take's own data says is best (cross-validated).")
@click.option("--static", "static", type=click.Path(dir_okay=False),
              help="A static/ROM trial of the same subject and labels to calibrate from.")
@click.option("--filled", type=click.Path(dir_okay=False), help="Also write the gap-filled markers as C3D.")
@click.option("--npz", "npz_path", type=click.Path(dir_okay=False),
              help="Also write markers, fill method per sample, skeleton (input's axes, metres).")
@click.option("--summary", "summary_path", type=click.Path(dir_okay=False),
              help="Write the summary (per-marker gap table included) as JSON.")
@click.option("--marker-map", type=click.Path(dir_okay=False), help="YAML 'file label: model marker' map.")
@click.option("--up", type=click.Choice(["z", "y"], case_sensitive=False), default=None,
              help="The input's up axis (default: from the file, else detected).")
@click.option("--sequence", default=None, help="Sequence name or index in an HDF5 input.")
@click.option("--fps", type=float, default=None, help="Frame rate override (SFU text files have none; 120).")
@click.option("--smooth", is_flag=True, help="Temporal smoothing of the skeleton's rotations and root position.")
@click.option("--smooth-sigma", type=float, default=None, help="Smoothing sigma in seconds (default 1/60).")
@click.option("--no-kinematic", is_flag=True, help="No subject calibration / kinematic fit (network + classical).")
@click.option("--bvh-units", type=click.Choice(["cm", "m", "mm"]), default="cm", show_default=True)
@click.option("--seed", default=0, show_default=True, help="Seed of the cross-validation holes (--fill auto).")
@click.option("--workers", default=1, show_default=True, help="With --out-dir: takes solved in parallel.")
@click.option("--on-error", type=click.Choice(["skip", "stop"]), default="skip", show_default=True,
              help="With --out-dir: a bad take is reported and skipped, or stops the run.")
@click.option("--batch-size", default=256, show_default=True)
@click.option("--device", default=None, help="cpu, cuda ... (default: CUDA when available).")
@PRECISION_OPTION
@SHAPE_PRIOR_OPTION
@force_option
@quiet_option
@user_errors
def solve_cmd(paths, out_dir, also, model_path, fill, static, filled, npz_path, summary_path, marker_map, up,
              sequence, fps, smooth, smooth_sigma, no_kinematic, bvh_units, seed, workers, on_error, batch_size,
              device, precision, shape_prior, force, quiet):
    """Solve captures (C3D, SFU txt, TRC, OpenMoCap npz, HDF5): a calibrated skeleton to OUTPUT.bvh and gaps
    filled per gap by the best of kinematic, rigid-body, spline, pattern and linear fills."""
    from occlu.core.errors import InputError
    from solver.capture.batch import SolveOptions, format_table, solve_file, solve_many
    from solver.capture.outputs import check_output_path, write_take_outputs
    from solver.capture.take import format_take_summary

    options = SolveOptions(model_path=model_path, marker_map=marker_map, fill=fill, static=static, up=up, fps=fps,
                           sequence=sequence, smooth=smooth, smooth_sigma_s=smooth_sigma, bvh_units=bvh_units,
                           batch_size=batch_size, device=device, precision=precision, seed=seed,
                           kinematic=not no_kinematic, shape_prior=shape_prior,
                           progress=not quiet)
    for path in (marker_map, static):
        if path:
            _exists(path)
    if out_dir is not None:
        if filled or npz_path or summary_path:
            raise InputError(None, "--out-dir", "with --out-dir, ask for filled C3D / npz with --also filled/npz "
                                                "(summary.json is always written)")
        options.progress = False
        results = solve_many(paths, out_dir, options, also=tuple(also), workers=workers, on_error=on_error,
                             force=force, progress=not quiet)
        click.echo(format_table(results))
        bad = [r for r in results if r.status == "error"]
        for r in bad:
            click.echo(f"error: {r.error}", err=True)
        click.echo(f"{len(results) - len(bad)} of {len(results)} takes solved or up to date; summary in "
                   f"{os.path.join(out_dir, 'summary.csv')}")
        if bad and len(bad) == len(results):
            sys.exit(2)
        return
    if also:
        raise InputError(None, "--also", "only with --out-dir (for one take use --filled / --npz)")
    if len(paths) > 2:
        raise InputError(None, "INPUT", f"{len(paths)} paths: solve one INPUT [OUTPUT.bvh], or many with --out-dir")
    input_path = paths[0]
    output = paths[1] if len(paths) == 2 else None
    if output is None and not (filled or npz_path):
        raise InputError(input_path, "OUTPUT", "give OUTPUT.bvh, --filled or --npz (nothing to write)")
    if output is not None and output.lower().endswith((".c3d", ".trc", ".txt")):
        raise InputError(output, "OUTPUT", "the second path is the BVH to write; solve several takes with --out-dir")
    for path, field in ((output, "OUTPUT"), (filled, "--filled"), (npz_path, "--npz"), (summary_path, "--summary")):
        if path:
            check_output_path(path, field)
            refuse_overwrite(force, path, option=field)
    warns = []
    sol, summary = solve_file(input_path, options, warn=warns.append, need_skeleton=output is not None)
    for w in warns:
        click.echo(f"warning: {w}", err=True)
    written = write_take_outputs(sol, output, npz=npz_path, filled=filled, bvh_units=bvh_units)
    if summary_path:
        write_json(summary_path, summary)
        written["summary"] = summary_path
    click.echo(format_take_summary(summary))
    click.echo("wrote " + ", ".join(str(p) for p in written.values()))


if __name__ == "__main__":
    main()
