"""`cmu-occlu export`: a generated HDF5 dataset → OpenMoCap npz files or C3D captures, one file per sequence."""
from __future__ import annotations

import click

from cli.common import ListOption, force_option, quiet_option, refuse_nonempty_dir, user_errors

FORMATS = ("openmocap-npz", "c3d")


@click.command()
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(FORMATS), required=True,
              help="openmocap-npz: M, M1 (0 where occluded), J_t, J_R per sequence; c3d: a synthetic capture "
                   "(mm, gaps as missing samples).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output folder (created if needed).")
@click.option("--sequence", "sequences", cls=ListOption, help="Only these sequences (several after one flag or repeated; default: all).")
@click.option("--which", type=click.Choice(["observed", "markers"]), default="observed", show_default=True,
              help="C3D only: the corrupted observation or the clean markers.")
@force_option
@quiet_option
@user_errors
def export(path, fmt, out_dir, sequences, which, force, quiet):
    """Export the sequences of an HDF5 dataset as OpenMoCap npz or C3D files."""
    from tqdm import tqdm

    from occlu.formats.hdf5 import open_dataset
    from occlu.pipeline.export import export_c3d, export_openmocap

    refuse_nonempty_dir(force, out_dir)
    with open_dataset(path) as ds:
        names = list(sequences) or ds.sequence_names
        for name in names:  # every name checked before anything is written
            ds.sequence(name)
        written = []
        for name in tqdm(names, desc="export", unit="seq", disable=quiet or len(names) < 2):
            if fmt == "c3d":
                written += export_c3d(ds, out_dir, [name], which=which)
            else:
                written += export_openmocap(ds, out_dir, [name])
    click.echo(f"wrote {len(written)} {fmt} file(s) to {out_dir}")
