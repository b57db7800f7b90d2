"""Small matplotlib renderers for documentation pictures and quick looks (no click, no files unless asked).

Orthographic views of the Z-up world: ``front`` looks along +Y (the subject faces -Y, so their left, +X, is on
the picture's right), ``side`` looks along -X, ``top`` looks down -Z. Meshes are drawn as flat-shaded triangles,
back faces culled, painter-sorted (far first).
"""
from __future__ import annotations

import numpy as np

# view name -> (screen-x axis, screen-y axis, towards-viewer axis), as world unit vectors
VIEWS = {
    "front": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])),
    "back": (np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])),
    "side": (np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([-1.0, 0.0, 0.0])),
    "top": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
}


def project(points: np.ndarray, view: str = "front") -> tuple[np.ndarray, np.ndarray]:
    """Orthographic projection: (…,2) screen coordinates and (…,) depth towards the viewer."""
    sx, sy, toward = VIEWS[view]
    p = np.asarray(points, dtype=np.float64)
    return np.stack([p @ sx, p @ sy], axis=-1), p @ toward


def draw_body(ax, vertices: np.ndarray, faces: np.ndarray, view: str = "front", offset: tuple[float, float] = (0, 0),
              color=(0.80, 0.62, 0.50), light=(0.35, -1.0, 0.6), ambient: float = 0.25, **kwargs):
    """Draw a triangle mesh on a 2D matplotlib ``ax`` in an orthographic ``view``; returns the PolyCollection.

    ``offset`` shifts the picture in screen units (to set bodies side by side); ``light`` is a world direction
    pointing towards the light. Extra keyword arguments go to the PolyCollection.
    """
    from matplotlib.collections import PolyCollection

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]  # (F,3,3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    _, _, toward = VIEWS[view]
    front = n @ toward > 0.0
    tri, n = tri[front], n[front]
    xy, depth = project(tri, view)
    order = np.argsort(depth.mean(axis=1))  # far (small depth towards viewer) first
    lvec = np.asarray(light, dtype=np.float64)
    lvec /= np.linalg.norm(lvec)
    shade = ambient + (1.0 - ambient) * np.clip(n @ lvec, 0.0, 1.0)
    rgb = np.clip(np.asarray(color, dtype=np.float64)[None] * shade[:, None], 0.0, 1.0)
    polys = xy[order] + np.asarray(offset, dtype=np.float64)
    pc = PolyCollection(polys, facecolors=rgb[order], edgecolors="none", antialiased=False, **kwargs)
    ax.add_collection(pc)
    return pc


def draw_floor(ax, x0: float, x1: float, z: float = 0.0, **kwargs):
    """A floor line at height ``z`` (front/side views)."""
    kw = dict(color="0.4", lw=1.0)
    kw.update(kwargs)
    return ax.plot([x0, x1], [z, z], **kw)


def render_bodies(bodies: list, path=None, view: str = "front", spacing: float = 0.95, labels: bool = True,
                  dpi: int = 110):
    """Bodies (``occlu.body.model.Body``, rest pose) side by side, standing on the floor line; saves a PNG
    when ``path`` is given. Returns the matplotlib Figure."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    width = spacing * len(bodies)
    fig, ax = plt.subplots(figsize=(max(3.0, 1.6 * (width + 0.4)), 1.6 * 2.3))
    lo, hi = 0.0, 0.0
    for k, body in enumerate(bodies):
        x = k * spacing
        sx = project(body.rest_vertices, view)[0][:, 0]
        centre = 0.5 * (sx.min() + sx.max())
        lo, hi = min(lo, x + sx.min() - centre), max(hi, x + sx.max() - centre)
        draw_body(ax, body.rest_vertices, body.faces, view=view, offset=(x - centre, 0.0))
        if labels:
            h = float(body.rest_vertices[:, 2].max() - body.rest_vertices[:, 2].min())
            m = body.shape.get("mass_kg")
            text = f"{body.name}\n{h:.2f} m" + (f", {m:.0f} kg" if m is not None else "")
            ax.text(x, -0.06, text, ha="center", va="top", fontsize=6.5)
    lo, hi = min(lo, -spacing / 2) - 0.05, max(hi, width - spacing / 2) + 0.05
    draw_floor(ax, lo, hi)
    ax.set_xlim(lo, hi)
    ax.set_ylim(-0.2, 2.05)
    ax.set_aspect("equal")
    ax.axis("off")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig


# ------------------------------------------------------------------------------------- cameras and markers

def frustum_corners(camera, depth: float) -> np.ndarray:
    """World positions (4, 3) of the image corners at ``depth`` metres along the camera's z axis."""
    w, h = camera.width, camera.height
    px = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
    xc = np.stack([(px[:, 0] - camera.cx) / camera.fx, (px[:, 1] - camera.cy) / camera.fy, np.ones(4)], axis=1)
    return (xc * depth) @ camera.R + camera.position  # R^T x_cam + C


def draw_rig(ax, rig, view: str = "top", frustum_depth: float = 1.0, color="tab:blue", labels: bool = True,
             obstacle_color=(0.55, 0.55, 0.6)):
    """Cameras of ``rig`` as points with their frusta (lines to the image corners at ``frustum_depth``) and the
    rig's obstacles as flat-shaded meshes, in an orthographic ``view``."""
    for ob in rig.obstacles:
        draw_body(ax, ob.vertices, ob.faces, view=view, color=obstacle_color)
    for cam in rig.cameras:
        c2, _ = project(cam.position, view)
        corners, _ = project(frustum_corners(cam, frustum_depth), view)
        for k in range(4):
            ax.plot([c2[0], corners[k, 0]], [c2[1], corners[k, 1]], color=color, lw=0.6, alpha=0.7)
        loop = np.vstack([corners, corners[:1]])
        ax.plot(loop[:, 0], loop[:, 1], color=color, lw=0.6, alpha=0.7)
        ax.plot(*c2, "s", color=color, ms=4)
        if labels:
            ax.annotate(cam.name, c2, fontsize=6, xytext=(3, 3), textcoords="offset points", color=color)


def camera_count_colors(counts: np.ndarray, min_cameras: int = 2, max_count: int | None = None) -> np.ndarray:
    """RGBA per marker: red = seen by no camera, orange = too few to triangulate, green shades = reconstructable
    (darker with more cameras)."""
    counts = np.asarray(counts)
    top = max(int(max_count if max_count is not None else counts.max(initial=min_cameras)), min_cameras + 1)
    out = np.empty(counts.shape + (4,))
    out[:] = (0.85, 0.1, 0.1, 1.0)
    few = (counts > 0) & (counts < min_cameras)
    out[few] = (1.0, 0.6, 0.0, 1.0)
    ok = counts >= min_cameras
    s = np.clip((counts[ok] - min_cameras) / max(top - min_cameras, 1), 0.0, 1.0)  # more than max_count: darkest
    out[ok] = np.stack([0.55 - 0.45 * s, 0.85 - 0.35 * s, 0.45 - 0.35 * s, np.ones_like(s)], axis=-1)
    return out


def draw_markers(ax, markers: np.ndarray, counts: np.ndarray, view: str = "front", min_cameras: int = 2,
                 size: float = 16, numbers: bool = False, max_count: int | None = None):
    """Markers (M, 3) coloured by camera count (see :func:`camera_count_colors`), drawn above everything."""
    xy, _ = project(markers, view)
    ok = np.all(np.isfinite(xy), axis=1)
    cols = camera_count_colors(counts, min_cameras, max_count)
    ax.scatter(xy[ok, 0], xy[ok, 1], c=cols[ok], s=size, edgecolors="k", linewidths=0.4, zorder=5)
    if numbers:
        for p, n in zip(xy[ok], np.asarray(counts)[ok]):
            ax.annotate(str(int(n)), p, fontsize=5, ha="center", va="center", zorder=6)


def render_visibility_frame(vertices: np.ndarray, faces: np.ndarray, rig, markers: np.ndarray, counts: np.ndarray,
                            path=None, title: str = "", dpi: int = 120):
    """One frame: the rig seen from above (body, frusta, markers) beside a front and a back view of the body with
    its markers coloured by camera count. Saves a PNG when ``path`` is given; returns the Figure."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(1, 3, figsize=(13, 5), gridspec_kw=dict(width_ratios=[1.3, 1, 1]))
    ax = axes[0]
    draw_rig(ax, rig, "top", frustum_depth=1.2)
    draw_body(ax, vertices, faces, "top")
    draw_markers(ax, markers, counts, "top", rig.min_cameras, size=8, max_count=rig.num_cameras)
    pos = np.stack([c.position for c in rig.cameras])
    r = np.abs(pos[:, :2]).max() + 0.6
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_title("rig from above", fontsize=9)
    for ax, view, light in zip(axes[1:], ("front", "back"), ((0.35, -1.0, 0.6), (-0.35, 1.0, 0.6))):
        draw_body(ax, vertices, faces, view, light=light)
        _, depth = project(markers, view)
        _, vdepth = project(vertices, view)
        near = depth >= np.median(vdepth)  # the markers on the viewer's side of the body
        draw_markers(ax, markers[near], np.asarray(counts)[near], view, rig.min_cameras, size=22, numbers=True,
                     max_count=rig.num_cameras)
        xy, _ = project(vertices, view)
        lo, hi = xy.min(0) - 0.15, xy.max(0) + 0.15
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_title(f"{view}: near-side markers (number = cameras seeing it)", fontsize=9)
    for ax in axes:
        ax.set_aspect("equal")
        ax.axis("off")
    handles = [Line2D([], [], marker="o", ls="", mfc=c, mec="k", label=t) for c, t in (
        ((0.85, 0.1, 0.1), "no camera"), ((1.0, 0.6, 0.0), f"< {rig.min_cameras} cameras (lost)"),
        ((0.55, 0.85, 0.45), f"{rig.min_cameras} cameras"), ((0.1, 0.5, 0.1), f"{rig.num_cameras} cameras"))]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig
