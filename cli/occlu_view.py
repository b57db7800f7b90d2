"""`cmu-occlu view` and `mocap-solve view`: a generated sequence, or a capture with its solution, as one
self-contained HTML page and/or a live viser view (occlu/viz/webview.py does the work; docs/viewer.md)."""
from __future__ import annotations

import click

from cli.common import force_option, refuse_overwrite, user_errors

frame_options = [
    click.option("--html", "html_out", type=click.Path(dir_okay=False), default=None,
                 help="The HTML page to write (self-contained: open it in any browser, no server)."),
    click.option("--serve", is_flag=True, help="Serve a live view (needs viser: pip install 'cmu-occlu[view]')."),
    click.option("--host", default="127.0.0.1", show_default=True, help="With --serve: the address to listen on."),
    click.option("--port", type=int, default=8080, show_default=True, help="With --serve: the port."),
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


def check_outputs(html_out, serve, force) -> None:
    """One of --html / --serve; --serve's optional dependency checked before any reading."""
    from occlu.core.errors import InputError

    if html_out is None and not serve:
        raise InputError(None, "--html", "give --html page.html (a static page) and/or --serve (a live view)")
    refuse_overwrite(force, html_out, option="--html")
    if serve:
        from occlu.viz.webview_serve import import_viser

        import_viser()


def finish(scene, html_out, serve, host, port) -> None:
    """Write the page, then serve if asked."""
    from occlu.viz.webview import write_html

    if html_out is not None:
        write_html(scene, html_out)
        report(scene, html_out)
    if serve:
        from occlu.viz.webview_serve import serve as serve_scene

        for note in scene.notes if html_out is None else ():
            click.echo(f"note: {note}")
        serve_scene(scene, host, port, announce=click.echo)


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
@click.option("--mesh/--no-mesh", default=True, show_default=True,
              help="Embed the body mesh (the bank's low-res mesh, skinned in the browser: ~2 kB per frame).")
@with_frame_options
@force_option
@user_errors
def view(path, sequence, mesh, html_out, serve, host, port, start, max_frames, stride, force):
    """A generated sequence (markers by state, body mesh, skeleton, the rig's cameras, a selected marker's camera
    rays) as an HTML viewer page or a live view."""
    from occlu.viz.webview import dataset_scene

    check_outputs(html_out, serve, force)
    scene = dataset_scene(path, sequence, start=start, max_frames=max_frames, stride=stride, mesh=mesh)
    finish(scene, html_out, serve, host, port)


@click.command("view")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--solution", type=click.Path(dir_okay=False), default=None,
              help="The solution of PATH from `mocap-solve ... --npz out.npz`: markers coloured measured / filled "
                   "by method, the solved skeleton.")
@click.option("--sequence", default=None, help="Sequence name or index in an HDF5 input.")
@with_frame_options
@force_option
@user_errors
def solve_view(path, solution, sequence, html_out, serve, host, port, start, max_frames, stride, force):
    """A capture (and its solution) as an HTML viewer page or a live view."""
    from occlu.viz.webview import capture_scene

    check_outputs(html_out, serve, force)
    scene = capture_scene(path, solution, start=start, max_frames=max_frames, stride=stride, sequence=sequence)
    finish(scene, html_out, serve, host, port)
