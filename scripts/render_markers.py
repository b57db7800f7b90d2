#!/usr/bin/env python
"""Documentation pictures of the marker layouts (docs/markers.md).

    python scripts/render_markers.py                       # bank bodies + presets (no data needed)
    python scripts/render_markers.py --data ../shared/data # also a CMU walk frame and a ballet frame

Writes docs/img/markers_bank.png (several bank bodies at rest, production56, front and back), docs/img/
markers_presets.png (one body, every preset, labelled) and, with --data, docs/img/pose_walk.png and
docs/img/pose_ballet.png. A marker is drawn only when its skin normal faces the viewer.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from occlu.body.bank import load_body  # noqa: E402
from occlu.body.posing import pose_body  # noqa: E402
from occlu.markers.layout import bind_layout, list_marker_layouts, load_layout, place_markers  # noqa: E402
from occlu.viz.render import VIEWS, draw_body, draw_floor, project  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BODIES = ["neutral_m", "neutral_f", "child00_f", "heavy_m", "tall_m", "short_f", "elderly00_f"]


def _light(view: str):
    return tuple(VIEWS[view][2] + np.array([0.3, 0.0, 0.6]))


def draw_markers_on(ax, vertices, faces, placed, view, offset=(0.0, 0.0), labels=False, size=9.0, fontsize=5.0):
    """Markers of ``placed`` on a mesh (V,3): dots where the skin under them faces the viewer."""
    x = place_markers(placed, vertices, faces).astype(np.float64)
    base = placed.surface_points(vertices, faces)
    facing = (x - base) @ VIEWS[view][2] > 0
    s, _ = project(x, view)
    s = s + np.asarray(offset)
    ax.scatter(s[facing, 0], s[facing, 1], s=size, c="#1040ff", edgecolors="white", linewidths=0.4, zorder=5)
    if labels:
        for n, q in zip(np.array(placed.names)[facing], s[facing]):
            ax.annotate(n, q, xytext=(2, 1), textcoords="offset points", fontsize=fontsize, color="#001a80", zorder=6)


def bank_figure(path: Path, layout: str = "production56") -> None:
    lay = load_layout(layout)
    fig, axes = plt.subplots(2, 1, figsize=(1.35 * len(BODIES) + 0.5, 6.4))
    for ax, view in zip(axes, ("front", "back")):
        for k, name in enumerate(BODIES):
            body = load_body(name)
            placed = bind_layout(lay, body)
            sx = project(body.rest_vertices, view)[0][:, 0]
            off = (k * 1.25 - 0.5 * (sx.min() + sx.max()), 0.0)
            draw_body(ax, body.rest_vertices, body.faces, view=view, offset=off, light=_light(view))
            draw_markers_on(ax, body.rest_vertices, body.faces, placed, view, offset=off, size=5)
            if view == "front":
                h = float(body.rest_vertices[:, 2].max())
                ax.text(k * 1.25, -0.05, f"{name} {h:.2f} m", ha="center", va="top", fontsize=6)
        draw_floor(ax, -0.7, 1.25 * len(BODIES) - 0.55)
        ax.set_xlim(-0.7, 1.25 * len(BODIES) - 0.55)
        ax.set_ylim(-0.15, 1.95)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.set_title(f"{layout} ({lay.num_markers} markers), {view}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def presets_figure(path: Path, body_name: str = "neutral_m") -> None:
    body = load_body(body_name)
    names = list_marker_layouts()
    fig, axes = plt.subplots(len(names), 3, figsize=(13, 6.2 * len(names)))
    for row, layout in zip(axes, names):
        placed = bind_layout(load_layout(layout), body)
        for ax, view in zip(row, ("front", "back", "side")):
            draw_body(ax, body.rest_vertices, body.faces, view=view, light=_light(view))
            draw_markers_on(ax, body.rest_vertices, body.faces, placed, view, labels=True, size=12, fontsize=6)
            ax.set_aspect("equal")
            ax.axis("off")
            ax.set_title(f"{layout}: {view}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def pose_figure(path: Path, motion_path: Path, frames: list[int], title: str, body_name: str = "neutral_f") -> None:
    from occlu.formats import load_motion
    from occlu.motion.retarget import retarget

    body = load_body(body_name)
    motion, _ = retarget(load_motion(motion_path), body.skeleton)
    placed = bind_layout(load_layout("production56"), body)
    verts, _ = pose_body(body, motion.slice(min(frames), max(frames) + 1))
    fig, axes = plt.subplots(1, 2 * len(frames), figsize=(3.2 * 2 * len(frames), 4.4))
    col = 0
    for f in frames:
        v = verts[f - min(frames)]
        for view in ("front", "side"):
            ax = axes[col]
            col += 1
            centre = v.mean(axis=0)
            draw_body(ax, v, body.faces, view=view, light=_light(view))
            draw_markers_on(ax, v, body.faces, placed, view, size=8)
            c2 = project(centre[None], view)[0][0]
            ax.set_xlim(c2[0] - 1.0, c2[0] + 1.0)
            ax.set_ylim(-0.1, 2.1)
            draw_floor(ax, c2[0] - 1.0, c2[0] + 1.0)
            ax.set_aspect("equal")
            ax.axis("off")
            ax.set_title(f"{title}, frame {f}, {view}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "img")
    ap.add_argument("--data", type=Path, default=None, help="the shared data folder (for the walk / ballet frames)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    bank_figure(args.out / "markers_bank.png")
    presets_figure(args.out / "markers_presets.png")
    if args.data is not None:
        iclone = args.data / "bvh" / "cmu-iclone"
        pose_figure(args.out / "pose_walk.png", iclone / "007_01.bvh", [60, 80], "CMU 07_01 walk")
        pose_figure(args.out / "pose_ballet.png", iclone / "005_03.bvh", [100, 160], "CMU 05_03 ballet")


if __name__ == "__main__":
    main()
