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
    "eval": "cli.solve_cli:eval_cmd",
    "solve": "cli.solve_cli:solve_cmd",
}
DEFAULT_COMMAND = "solve"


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
@click.option("--max-steps", type=int, default=None, help="Stop after this many optimiser steps.")
@force_option
@quiet_option
@user_errors
def train_cmd(data, out, val, val_fraction, epochs, batch_size, lr, weight_decay, seed, workers, device, resume,
              d_model, heads, pos_layers, rot_layers, no_chain, no_decouple, no_augment, max_steps, force, quiet):
    """Train the solver on DATA (an HDF5 dataset from `cmu-occlu generate`) and write a checkpoint."""
    from solver.model import SolverConfig
    from solver.train import TrainConfig, train

    _exists(data)
    if val:
        _exists(val)
    if not resume:
        refuse_overwrite(force, out, option="--out")
    mcfg = SolverConfig(d_model=d_model, heads=heads, pos_layers=pos_layers, rot_layers=rot_layers,
                        chain=not no_chain, decouple=not no_decouple)
    cfg = TrainConfig(data=data, out=out, val=val, val_fraction=val_fraction, epochs=epochs, batch_size=batch_size,
                      lr=lr, weight_decay=weight_decay, seed=seed, workers=workers, device=device, resume=resume,
                      augment=not no_augment, max_steps=max_steps, model=mcfg)
    res = train(cfg, progress=not quiet)
    v = res["validation"]
    tail = f", val JPE {v['jpe_cm']:.3f} cm, JOE {v['joe_deg']:.2f} deg" if v else ""
    click.echo(f"wrote {out}: {res['epochs']} epochs, {res['steps']} steps, {res['seconds']:.0f} s on "
               f"{res['device']}{tail}")


@click.command("eval")
@click.argument("data", type=click.Path(dir_okay=False))
@click.option("--model", "-m", "model_path", type=click.Path(dir_okay=False),
              help="Checkpoint (.pt); default: the packaged model (solver/default_model.pt).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Also write the metrics as JSON here.")
@click.option("--batch-size", default=2048, show_default=True)
@click.option("--device", default=None, help="cpu, cuda ... (default: CUDA when available).")
@force_option
@quiet_option
@user_errors
def eval_cmd(data, model_path, json_path, batch_size, device, force, quiet):
    """Evaluate a checkpoint on DATA: JPE, JOE, occluded/shifted marker errors, by occlusion severity."""
    from solver.capture.solve import default_model_path
    from solver.checkpoint import load_checkpoint
    from solver.evaluate import check_compatible, evaluate, format_table
    from solver.infer import pick_device

    _exists(data)
    refuse_overwrite(force, json_path, option="--json")
    dev = pick_device(device)
    model_path = model_path or str(default_model_path())
    model, ck = load_checkpoint(model_path, dev)
    check_compatible(ck, data)
    result = evaluate(model, data, batch_size=batch_size, device=dev, progress=not quiet)
    result["model"] = os.path.abspath(model_path)
    click.echo(format_table(result))
    if json_path:
        write_json(json_path, result)


def _exists(path):
    if not os.path.exists(path):
        raise FileNotFoundError(2, "No such file or directory", path)


@click.command("solve")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@click.argument("output", metavar="OUTPUT.bvh", type=click.Path(dir_okay=False))
@click.option("--model", "-m", "model_path", type=click.Path(dir_okay=False),
              help="Checkpoint (.pt); default: the packaged model (solver/default_model.pt).")
@click.option("--filled", type=click.Path(dir_okay=False), help="Also write the gap-filled markers as C3D.")
@click.option("--npz", "npz_path", type=click.Path(dir_okay=False),
              help="Also write joints, rotations, predicted and observed markers (input's axes, metres).")
@click.option("--marker-map", type=click.Path(dir_okay=False), help="YAML 'file label: model marker' map.")
@click.option("--up", type=click.Choice(["z", "y"], case_sensitive=False), default=None,
              help="The input's up axis (default: from the file, else detected).")
@click.option("--sequence", default=None, help="Sequence name or index in an HDF5 input.")
@click.option("--fps", type=float, default=None, help="Frame rate override (SFU text files have none; 120).")
@click.option("--smooth", is_flag=True, help="Temporal smoothing of rotations and root position.")
@click.option("--smooth-sigma", type=float, default=None, help="Smoothing sigma in seconds (default 1/60).")
@click.option("--bvh-units", type=click.Choice(["cm", "m", "mm"]), default="cm", show_default=True)
@click.option("--batch-size", default=1024, show_default=True)
@click.option("--device", default=None, help="cpu, cuda ... (default: CUDA when available).")
@force_option
@quiet_option
@user_errors
def solve_cmd(input_path, output, model_path, filled, npz_path, marker_map, up, sequence, fps, smooth, smooth_sigma,
              bvh_units, batch_size, device, force, quiet):
    """Solve a capture (C3D, SFU txt, TRC, OpenMoCap npz, HDF5): skeleton animation to OUTPUT.bvh."""
    from occlu.core.errors import InputError
    from occlu.formats import load_capture
    from solver.capture.matching import load_marker_map, match_markers
    from solver.capture.outputs import check_output_path, write_outputs
    from solver.capture.solve import default_model_path, format_summary, solve_capture, summarise
    from solver.checkpoint import load_checkpoint
    from solver.infer import pick_device

    for path, field in ((output, "OUTPUT"), (filled, "--filled"), (npz_path, "--npz")):
        if path:
            check_output_path(path, field)
            refuse_overwrite(force, path, option=field)
    if sequence is not None and sequence.isdigit():
        sequence = int(sequence)
    try:
        cap = load_capture(input_path, fps=fps, up_axis=up.upper() if up else None, sequence=sequence)
    except InputError as err:
        if err.field == "sequences" and sequence is None:
            raise InputError(input_path, "sequences", f"{err.message}: pick one with --sequence NAME|INDEX") from None
        raise
    mmap = load_marker_map(marker_map) if marker_map else None
    dev = pick_device(device)
    if dev.type == "cuda":
        import torch
        if not torch.cuda.is_available():
            raise InputError(None, "--device", f"{device}: CUDA is not available here (use --device cpu)")
    model, ck = load_checkpoint(model_path or default_model_path(), dev)
    match = match_markers(cap, ck["marker_names"], mmap, map_path=marker_map)
    if match.unknown:
        click.echo(f"warning: ignored {len(match.unknown)} label(s) the model does not know: "
                   f"{', '.join(match.unknown)}", err=True)
    if match.duplicates:
        click.echo(f"warning: ignored duplicate label(s): {', '.join(match.duplicates)}", err=True)
    kw = {} if smooth_sigma is None else {"smooth_sigma_s": smooth_sigma}
    solved = solve_capture(model, ck, cap, match, device=dev, batch_size=batch_size, progress=not quiet,
                              smooth=smooth, **kw)
    written = write_outputs(solved, output, npz=npz_path, filled=filled, bvh_units=bvh_units)
    click.echo(format_summary(summarise(solved)))
    click.echo("wrote " + ", ".join(str(p) for p in written.values()))


if __name__ == "__main__":
    main(sys.argv[1:])
