"""`cmu-occlu generate` and `cmu-occlu info`."""
from __future__ import annotations

import json

import click

from cli.common import ListOption, quiet_option, user_errors


def _parse_kv(values: tuple[str, ...]) -> dict:
    out = {}
    for item in values:
        key, sep, val = item.partition("=")
        if not sep:
            from occlu.core.errors import InputError
            raise InputError(None, "--corruption", f"expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(val)
        except json.JSONDecodeError:
            out[key.strip()] = val
    return out


@click.command()
@click.option("--layout", "layouts", cls=ListOption, default=("rig8",), show_default=True,
              help="Camera rig YAML or preset name (repeatable: sequences draw one each, or see --layout-mode).")
@click.option("--motions", cls=ListOption, help="Motion files, folders or globs (BVH, ASF/AMC, AMASS npz; .gz ok; several after one flag, e.g. a shell-expanded data/*.bvh). "
              "Default: the built-in motion library.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Output HDF5 file.")
@click.option("--markers", "marker_layout", default="production56", show_default=True,
              help="Marker layout: production56, production53, plugin-gait39, cmu41 or a YAML file.")
@click.option("--body", "bodies", multiple=True, help="Bank body name or index to draw from (repeatable; "
              "default: every body in the bank).")
@click.option("--body-category", "body_categories", multiple=True,
              help="Only bank bodies of this category (adult, child, elderly, heavy, athletic).")
@click.option("--placement-jitter", type=float, default=None,
              help="Per-subject marker placement jitter in metres (default: the layout's; 0 = none).")
@click.option("--fps", type=float, default=None, help="Resample every motion to this rate (e.g. 60).")
@click.option("--speed", "speeds", type=float, multiple=True,
              help="Speed augmentation: every take generated once per factor, played that many times as fast "
                   "(repeatable, e.g. --speed 1 --speed 0.8 --speed 1.25; default 1: as read). Also mends a take "
                   "whose file states the wrong frame rate (0.5 for a 60 Hz take labelled 120 Hz).")
@click.option("--window", type=int, default=None, help="Frames per sequence (default: whole takes).")
@click.option("--stride", type=int, default=None, help="Frames between window starts (default: --window).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--backend", type=click.Choice(["numba", "embree"]), default="numba", show_default=True)
@click.option("--occlusion", type=click.Choice(["raytrace", "random", "both"]), default="both", show_default=True,
              help="raytrace: cameras only; random: Holden-style only (the paper's CMU); both: CMU-Occlu.")
@click.option("--occluder", type=click.Choice(["low", "full"]), default="low", show_default=True,
              help="The body mesh the visibility rays are traced against: the bank's low-res mesh with the full "
                   "mesh's feet, decimated (9x fewer triangles; 99.6 % identical flags on the CMU takes) or the "
                   "full one. Markers always sit on the full mesh.")
@click.option("--layout-mode", type=click.Choice(["random", "all"]), default="random", show_default=True,
              help="random: each sequence draws one layout; all: every sequence with every layout.")
@click.option("--random-heading/--no-random-heading", default=True, show_default=True)
@click.option("--centre/--no-centre", default=True, show_default=True,
              help="Move each sequence's mean root position to the volume centre.")
@click.option("--min-cameras", type=int, default=None, help="Override the rigs' visibility.min_cameras.")
@click.option("--merge-px", type=float, default=None, help="Merge markers closer than this in an image.")
@click.option("--sim-params", "sim_params", default=None, metavar="FILE.yaml|physical|centre-ray",
              help="The physical model (docs/visibility.md): a parameter YAML (e.g. written by `cmu-occlu "
                   "calibrate`), 'physical' for its measured defaults, or 'centre-ray' (the default: one ray to "
                   "each marker's centre, no flicker). Its layouts are used when --layout is not given.")
@click.option("--corruption", "corruption", multiple=True, metavar="KEY=VALUE",
              help="Corruption settings, e.g. occlusion_sigma=0.1 shift_max=0.3 gap_rate=0.05 jitter_sigma=0.001.")
@click.option("--retarget-map", default=None,
              help="Skeleton family name, 'auto' or YAML joint map. Default: a built-in map where one names the "
                   "skeleton, else the automatic humanoid mapping (see `cmu-occlu map-joints`).")
@click.option("--smpl-model", type=click.Path(exists=True), default=None,
              help="Your SMPL/SMPL-H model file (npz or chumpy-free pkl) or folder: bodies with random betas from it "
                   "instead of the embedded bank.")
@click.option("--smpl-betas-sigma", type=float, default=1.0, show_default=True,
              help="Standard deviation of the betas drawn per sequence for --smpl-model.")
@click.option("--smpl-gender", default="neutral", show_default=True, help="Model gender for --smpl-model folders.")
@click.option("--on-error", type=click.Choice(["skip", "stop"]), default="skip", show_default=True)
@click.option("--workers", type=int, default=1, show_default=True, help="Worker processes.")
@click.option("--dask", "dask", default=None, metavar="local:N|tcp://HOST:8786|FILE.json",
              help="Run the sequences on a Dask cluster: N local worker processes, an existing scheduler's "
                   "address, or its scheduler file. Same file as --workers 1. Needs pip install 'cmu-occlu[dask]'.")
@click.option("--dask-shared-dir", type=click.Path(file_okay=False), default=None,
              help="With --dask: a folder the workers can write and this machine can read; finished sequences are "
                   "written there (and resumed from there) instead of being sent back.")
@click.option("--resume", is_flag=True, help="Keep sequences finished by an interrupted run with the same settings.")
@click.option("--force", is_flag=True, help="Replace --out if it exists.")
@click.option("--json", "json_out", type=click.Path(dir_okay=False), default=None, help="Write the summary as JSON.")
@quiet_option
@user_errors
def generate(layouts, motions, out, marker_layout, bodies, body_categories, placement_jitter, fps, speeds, window,
             stride, seed, backend, occlusion, occluder, layout_mode, random_heading, centre, min_cameras, merge_px,
             sim_params, corruption, retarget_map, smpl_model, smpl_betas_sigma, smpl_gender, on_error, workers, dask,
             dask_shared_dir, resume, force, json_out, quiet):
    """Generate a ray-traced occlusion dataset (HDF5) from motion files."""
    from occlu.pipeline.generate import GenerateConfig, generate as run

    sim = None
    if sim_params is not None:
        from occlu.visibility.physical import load_sim_params

        params = load_sim_params(sim_params)  # a bad file stops here: one line, exit 2, nothing written
        sim = params.to_dict()
        ctx = click.get_current_context()
        if params.layouts and ctx.get_parameter_source("layouts") == click.core.ParameterSource.DEFAULT:
            layouts = tuple(params.layouts)
    config = GenerateConfig(layouts=list(layouts), motions=list(motions), marker_layout=marker_layout,
                            bodies=list(bodies), body_categories=list(body_categories),
                            placement_jitter=placement_jitter, fps=fps, speeds=list(speeds) or [1.0], window=window,
                            stride=stride, seed=seed,
                            backend=backend, occlusion=occlusion, occluder=occluder, layout_mode=layout_mode,
                            random_heading=random_heading, centre=centre, min_cameras=min_cameras,
                            merge_px=merge_px, corruption=_parse_kv(corruption), retarget_map=retarget_map,
                            smpl_model=smpl_model, smpl_betas_sigma=smpl_betas_sigma, smpl_gender=smpl_gender,
                            on_error=on_error, sim_params=sim)
    summary = run(config, out, resume=resume, force=force, workers=workers, quiet=quiet, dask=dask,
                  dask_shared_dir=dask_shared_dir)
    for e in summary["errors"]:
        click.echo(f"skipped: {e['error']}", err=True)
    click.echo(format_summary(out, summary))
    if json_out:
        with open(json_out, "w") as fh:
            json.dump(summary, fh, indent=2)


def format_summary(out, s: dict) -> str:
    rows = [("output", str(out)), ("sequences", s["sequences"]), ("frames", s["frames"]),
            ("layouts", ", ".join(s["layouts"])), ("markers", s["markers"]),
            ("occluded marker-frames", f"{s['occluded_pct']:.2f} %"),
            ("shifted marker-frames", f"{s['shifted_pct']:.2f} %"),
            ("mean cameras per marker", f"{s['mean_cameras_per_marker']:.2f}"),
            ("longest gap", f"{s['longest_gap_frames']} frames"),
            ("most occluded", ", ".join(f"{n} {p:.1f}%" for n, p in s["most_occluded"]))]
    if "frames_per_second" in s:
        rows.append(("speed", f"{s['frames_generated']} frames in {s['seconds']:.1f} s "
                              f"({s['frames_per_second']:.0f} frames/s)"))
        if s.get("resumed_sequences"):
            rows.append(("kept from an earlier run", f"{s['resumed_sequences']} sequences"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


@click.command()
@click.argument("path", type=click.Path(dir_okay=False))
@user_errors
def info(path):
    """Print what an HDF5 dataset holds."""
    from occlu.formats.hdf5 import open_dataset
    from occlu.pipeline.generate import dataset_summary

    ds = open_dataset(path)
    s = dataset_summary(path)
    click.echo(format_summary(path, s))
    click.echo(f"\n{'sequence':<32} {'frames':>7} {'fps':>6}  layout    source")
    for seq in ds:
        click.echo(f"{seq.name:<32} {seq.length:>7} {seq.fps:>6.1f}  {seq.layout:<9} {seq.source}")
