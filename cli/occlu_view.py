"""`cmu-occlu view` and `mocap-solve view`: a generated sequence, or a capture with its solution, as one
self-contained HTML page (occlu/viz/webview.py does the work; docs/viewer.md)."""
from __future__ import annotations

import click

from cli.common import force_option, refuse_overwrite, user_errors

frame_options = [
    click.option("--html", "html_out", type=click.Path(dir_okay=False), required=True,
                 help="The HTML page to write (self-contained: open it in any browser, no server)."),
    click.option("--start", type=int, default=0, show_default=True, help="First frame embedded."),
    click.option("--max-frames", type=int, default=None, help="Embed at most this many frames."),
    click.option("--stride", type=int, default=None,
                 help="Embed every n-th frame (default 1, more when the data would pass 40 MB)."),
]


def with_frame_options(fn):
    """The options both view commands share."""
    for opt in reversed(frame_options):
        fn = opt(fn)
    return fn


def report(scene, out) -> None:
    """What was written, and what was cut."""
    import os

    for note in scene.notes:
        click.echo(f"note: {note}")
    size = os.path.getsize(out)
    click.echo(f"wrote {out} ({scene.num_frames} frames, {scene.num_markers} markers, {size / 1e6:.1f} MB)")


@click.command("view")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--sequence", default=None, help="Sequence name (see `cmu-occlu info`; default: the first).")
@with_frame_options
@force_option
@user_errors
def view(path, sequence, html_out, start, max_frames, stride, force):
    """A generated sequence (markers by state, skeleton, the rig's cameras) as an HTML viewer page."""
    from occlu.viz.webview import dataset_scene, write_html

    refuse_overwrite(force, html_out, option="--html")
    scene = dataset_scene(path, sequence, start=start, max_frames=max_frames, stride=stride)
    write_html(scene, html_out)
    report(scene, html_out)


@click.command("view")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--solution", type=click.Path(dir_okay=False), default=None,
              help="The solution of PATH from `mocap-solve ... --npz out.npz`: markers coloured measured / filled "
                   "by method, the solved skeleton.")
@click.option("--sequence", default=None, help="Sequence name or index in an HDF5 input.")
@with_frame_options
@force_option
@user_errors
def solve_view(path, solution, sequence, html_out, start, max_frames, stride, force):
    """A capture (and its solution) as an HTML viewer page."""
    from occlu.viz.webview import capture_scene, write_html

    refuse_overwrite(force, html_out, option="--html")
    scene = capture_scene(path, solution, start=start, max_frames=max_frames, stride=stride, sequence=sequence)
    write_html(scene, html_out)
    report(scene, html_out)
