"""`cmu-occlu render`: one frame of a generated sequence (body, cameras, markers coloured by camera count) as a
PNG, and optionally a short GIF clip."""
from __future__ import annotations

import click

from cli.common import force_option, refuse_overwrite, user_errors


@click.command()
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--sequence", required=True, help="Sequence name (see `cmu-occlu info`).")
@click.option("--frame", type=int, default=0, show_default=True, help="Frame number inside the sequence.")
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="PNG of the frame.")
@click.option("--gif", type=click.Path(dir_okay=False), default=None,
              help="Also write a short clip from --frame as an animated GIF (needs pillow).")
@click.option("--gif-frames", type=int, default=60, show_default=True, help="Frames in the clip.")
@click.option("--gif-step", type=int, default=2, show_default=True, help="Take every n-th frame for the clip.")
@click.option("--view", type=click.Choice(["front", "back", "side", "top"]), default="front", show_default=True,
              help="View of the GIF clip.")
@click.option("--dpi", type=int, default=120, show_default=True)
@force_option
@user_errors
def render(path, sequence, frame, out, gif, gif_frames, gif_step, view, dpi, force):
    """Render a frame (and optionally a GIF clip) of a generated sequence."""
    from occlu.core.errors import InputError
    from occlu.viz.render_dataset import render_frame, render_gif

    if out is None and gif is None:
        raise InputError(None, "--out", "give --out frame.png and/or --gif clip.gif")
    refuse_overwrite(force, out, option="--out")
    refuse_overwrite(force, gif, option="--gif")
    if out is not None:
        render_frame(path, sequence, frame, out, dpi=dpi)
        click.echo(f"wrote {out}")
    if gif is not None:
        render_gif(path, sequence, gif, start=frame, count=gif_frames, step=gif_step, view=view,
                   dpi=max(40, dpi * 2 // 3))
        click.echo(f"wrote {gif}")
