"""`cmu-occlu convert-smpl`: an SMPL model pickle converted once to a plain npz (no pickle left to trust)."""
from __future__ import annotations

import click

from cli.common import force_option, refuse_overwrite, user_errors


@click.command("convert-smpl")
@click.argument("src", type=click.Path(dir_okay=False))
@click.argument("dst", type=click.Path(dir_okay=False))
@click.option("--gender", default="neutral", show_default=True, help="Used when SRC is a folder of models.")
@force_option
@user_errors
def convert_smpl_cmd(src, dst, gender, force):
    """Convert SMPL/SMPL-H model SRC (.pkl or .npz) to DST.npz with only the arrays this package reads."""
    from occlu.body.smpl import convert_smpl
    from occlu.core.errors import InputError

    if not str(dst).lower().endswith(".npz"):
        raise InputError(dst, "DST", "must end in .npz")
    refuse_overwrite(force, dst, option="DST")
    out = convert_smpl(src, dst, gender=gender)
    click.echo(f"wrote {out}")
