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
