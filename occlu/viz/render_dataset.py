"""Pictures of a generated dataset: re-pose a sequence's body from the HDF5 file and draw it with its rig and
markers (``cmu-occlu render``).

What the file holds and how the body is rebuilt from it:

* the sequence's ``body`` JSON names the bank body (``name``) it was generated with;
* ``joint_rotations`` are stored relative to the body's rest pose, ``R_global(t) @ R_rest^T``, and ``joints`` are
  global joint positions, so the bones' world transforms are ``G(t) = [joint_rotations @ R_rest | joints]``;
  skinning the bank body with them reproduces the generated mesh;
* the rig is the ``rig_yaml`` attribute's text for the sequence's layout (``min_cameras`` overridden by the
  generate config when it was).

No click here; :func:`render_frame` and :func:`render_gif` write files only when given a path.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError


@dataclass
class FrameScene:
    """Everything one picture needs, for frames ``frames`` of one sequence."""

    sequence: str
    frames: np.ndarray  # (T,) frame numbers inside the sequence
    vertices: np.ndarray  # (T, V, 3) float32 posed body
    faces: np.ndarray  # (F, 3)
    markers: np.ndarray  # (T, M, 3) clean marker positions
    observed: np.ndarray  # (T, M, 3) NaN where not reconstructable
    camera_count: np.ndarray  # (T, M) uint8
    visible: np.ndarray  # (T, M) bool
    rig: object  # occlu.cameras.rig.Rig
    body_name: str
    fps: float


def world_transforms(joint_rotations: np.ndarray, joints: np.ndarray, rest_rotations: np.ndarray) -> np.ndarray:
    """``G(t) = [joint_rotations(t) @ R_rest | joints(t)]`` as (T, J, 4, 4) float64 (the inverse of what
    ``occlu.pipeline.generate.run_sequence`` stores)."""
    r = np.asarray(joint_rotations, np.float64) @ np.asarray(rest_rotations, np.float64)[None]
    g = np.zeros(r.shape[:-2] + (4, 4))
    g[..., :3, :3] = r
    g[..., :3, 3] = np.asarray(joints, np.float64)
    g[..., 3, 3] = 1.0
    return g


def sequence_rig(dataset, seq):
    """The Rig a sequence was traced with, parsed from the file's ``rig_yaml`` attribute."""
    import yaml

    from occlu.cameras.rig import rig_from_dict

    text = dataset.rig_yaml.get(seq.layout)
    if text is None:
        raise InputError(dataset.path, "rig_yaml", f"no rig text for layout {seq.layout!r} of sequence {seq.name!r}"
                         f" (the file has: {', '.join(sorted(dataset.rig_yaml)) or 'none'})")
    try:
        cfg = json.loads(dataset.config) if dataset.config else {}
    except json.JSONDecodeError:
        cfg = {}
    cfg = cfg if isinstance(cfg, dict) else {}
    try:
        rig = rig_from_dict(yaml.safe_load(text), f"{dataset.path}:rig_yaml[{seq.layout}]",
                            base_dir=_rig_dir(cfg.get("layouts") or [], seq.layout))
    except yaml.YAMLError as err:
        raise InputError(dataset.path, f"rig_yaml[{seq.layout}]", f"invalid YAML ({err})") from None
    rig.name = seq.layout
    if cfg.get("min_cameras"):
        rig.min_cameras = int(cfg["min_cameras"])
    return rig


def _rig_dir(layout_specs, name: str) -> str:
    """Folder of the rig file a layout came from (mesh obstacles are relative to it), if it still exists."""
    from occlu.cameras.rig import resolve_layout

    for spec in layout_specs:
        try:
            path = resolve_layout(spec)
        except InputError:
            continue
        if path.stem == name:
            return str(path.parent)
    return "."


def sequence_body(dataset, seq):
    """The bank body named by the sequence's ``body`` record."""
    from occlu.body.bank import list_bodies, load_body

    name = seq.body.get("name")
    if name not in list_bodies():
        raise InputError(dataset.path, f"sequences/body[{seq.name}]",
                         f"body {name!r} is not in the embedded bank; cannot re-pose it")
    return load_body(name)


def load_scene(path: str | os.PathLike, sequence: str, frames) -> FrameScene:
    """Re-pose ``sequence`` of the dataset at ``path`` for the given frame numbers (ints, within the sequence)."""
    from occlu.body.skinning import skin
    from occlu.formats.hdf5 import open_dataset

    with open_dataset(path) as ds:
        seq = ds.sequence(sequence)
        idx = np.atleast_1d(np.asarray(frames, dtype=np.int64))
        bad = idx[(idx < 0) | (idx >= seq.length)]
        if len(bad):
            raise InputError(path, "--frame", f"frame {int(bad[0])} outside sequence {seq.name!r} "
                             f"(0..{seq.length - 1})")
        rows = seq.start + idx
        lo, hi = int(rows.min()), int(rows.max()) + 1

        def take(name):  # one contiguous read, then the wanted rows
            return ds.read_field(name, slice(lo, hi))[rows - lo]

        body = sequence_body(ds, seq)
        rig = sequence_rig(ds, seq)
        rot, joints = take("joint_rotations"), take("joints")
        for name, arr, limit in (("joint_rotations", rot, 1.5), ("joints", joints, 1.0e4)):  # |R_ij| <= 1; metres
            with np.errstate(invalid="ignore"):
                if not (np.abs(arr) <= limit).all():
                    raise InputError(path, name, f"non-finite or impossible values in sequence {seq.name!r}; "
                                                 "cannot re-pose the body")
        g = world_transforms(rot, joints, body.skeleton.rest_global()[:, :3, :3])
        verts = skin(body, g)
        return FrameScene(seq.name, idx, verts, np.asarray(body.faces), take("markers"), take("observed"),
                          take("camera_count"), take("visible"), rig, body.name, seq.fps)


def render_frame(path: str | os.PathLike, sequence: str, frame: int, out: str | os.PathLike | None = None,
                 dpi: int = 120):
    """One frame as the visibility figure (rig from above, front and back views, markers coloured by camera
    count). Saves a PNG when ``out`` is given; returns the matplotlib Figure."""
    from occlu.viz.render import render_visibility_frame

    sc = load_scene(path, sequence, [frame])
    occl = 100.0 * float(1 - sc.visible[0].mean())
    title = (f"{sc.sequence}  frame {frame}  ({frame / sc.fps:.2f} s)  body {sc.body_name}  rig {sc.rig.name}  "
             f"{occl:.0f} % of markers lost")
    fig = render_visibility_frame(sc.vertices[0], sc.faces, sc.rig, sc.markers[0], sc.camera_count[0],
                                  path=None, title=title, dpi=dpi)
    if out is not None:
        _save_atomic(fig, out, dpi)
    return fig


def clip_frames(length: int, start: int, count: int, step: int) -> np.ndarray:
    """Frame numbers of a clip: ``count`` frames from ``start`` every ``step``, cut at the sequence's end."""
    if step < 1 or count < 1:
        raise InputError(None, "--gif-frames", "frame count and step must be at least 1")
    idx = np.arange(start, start + count * step, step)
    return idx[idx < length]


def render_gif(path: str | os.PathLike, sequence: str, out: str | os.PathLike, start: int = 0, count: int = 60,
               step: int = 2, view: str = "front", dpi: int = 80) -> Path:
    """A short clip (``count`` frames from ``start``, every ``step``) as an animated GIF with matplotlib's
    PillowWriter: the body in one orthographic ``view`` with its markers coloured by camera count."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.animation import PillowWriter

    from occlu.formats.hdf5 import open_dataset
    from occlu.viz.render import draw_body, draw_markers, project

    try:
        import PIL  # noqa: F401
    except ImportError:
        raise InputError(out, "--gif", "GIF output needs the pillow package (pip install pillow)") from None
    with open_dataset(path) as ds:
        length = ds.sequence(sequence).length
    idx = clip_frames(length, start, count, step)
    if not len(idx):
        raise InputError(path, "--frame", f"start frame {start} outside sequence {sequence!r} (0..{length - 1})")
    sc = load_scene(path, sequence, idx)
    xy = project(sc.vertices.reshape(-1, 3), view)[0]
    lo, hi = xy.min(0) - 0.15, xy.max(0) + 0.15
    fig, ax = plt.subplots(figsize=(4.0 * (hi[0] - lo[0]) / (hi[1] - lo[1]) + 0.4, 4.4))
    writer = PillowWriter(fps=max(1.0, sc.fps / step))
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp.gif")
    try:
        with writer.saving(fig, str(tmp), dpi):
            for k, fr in enumerate(sc.frames):
                ax.clear()
                draw_body(ax, sc.vertices[k], sc.faces, view)
                draw_markers(ax, sc.markers[k], sc.camera_count[k], view, sc.rig.min_cameras, size=14,
                             max_count=sc.rig.num_cameras)
                ax.set_xlim(lo[0], hi[0])
                ax.set_ylim(lo[1], hi[1])
                ax.set_aspect("equal")
                ax.axis("off")
                ax.set_title(f"{sc.sequence}  frame {int(fr)}  lost {int((~sc.visible[k]).sum())}", fontsize=8)
                writer.grab_frame()
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)
    return out


def _save_atomic(fig, out, dpi: int) -> Path:
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp" + (out.suffix or ".png"))
    try:
        fig.savefig(tmp, dpi=dpi, format=(out.suffix.lstrip(".") or "png"))
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return out
