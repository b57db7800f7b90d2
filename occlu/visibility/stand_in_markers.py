"""Stand-in markers for visibility benchmarks and tests until the named marker layouts are used: a fixed set
of skin vertices (farthest-point sampled on the rest mesh, deterministic) carried 9.5 mm along the posed
vertex normal, labelled by their dominant skin bone."""
from __future__ import annotations

import numpy as np

from occlu.body.model import Body

MARKER_OFFSET = 0.0095  # m, marker radius + base


def farthest_point_vertices(vertices: np.ndarray, n: int, start: int | None = None) -> np.ndarray:
    """Indices of ``n`` vertices spread over the mesh (greedy farthest-point sampling, deterministic)."""
    v = np.asarray(vertices, np.float64)
    i = int(np.argmax(v[:, 2])) if start is None else start
    chosen = [i]
    d = np.linalg.norm(v - v[i], axis=1)
    for _ in range(n - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(v - v[i], axis=1))
    return np.asarray(chosen)


def stand_in_markers(body: Body, vertices: np.ndarray, n: int = 56) -> tuple[np.ndarray, list[str]]:
    """Markers (T, n, 3) float32 for posed ``vertices`` (T, V, 3) and a label per marker (``<bone>#k``)."""
    from occlu.body.skinning import vertex_normals

    idx = farthest_point_vertices(body.rest_vertices, n)
    normals = vertex_normals(vertices, body.faces)[:, idx]
    markers = vertices[:, idx] + MARKER_OFFSET * normals
    names = body.skeleton.names
    bone = body.skin_indices[idx, np.argmax(body.skin_weights[idx], axis=1)]
    labels, seen = [], {}
    for b in bone:
        nm = names[int(b)]
        seen[nm] = seen.get(nm, 0) + 1
        labels.append(f"{nm}#{seen[nm]}")
    return markers.astype(np.float32), labels
