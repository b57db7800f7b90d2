"""Rest-pose bone and landmark offsets of the body bank's bodies: the numbers the solver's body-shape prior is
made of (solver/capture/shape_prior.py reads them from ``solver/shape_prior.npz``, which
``scripts/export_shape_prior.py`` writes with :func:`bank_rest_offsets`).

For every bank body at rest, in the convention of the generated ground truth and of the solver's rotations (global
rotations relative to the rest pose, so a bone's frame is world-aligned at rest):

* ``bone_offsets`` (B, J, 3): each joint's offset from its parent's joint (``head_child - head_parent``; root zero);
* per packaged marker layout ``L``: ``L/offsets`` (B, M, 3), each landmark's rest position minus the joint of the
  bone its rule binds it to; ``L/normals`` (B, M, 3), the unit skin normal there; ``L/names``, ``L/bones`` (bone
  names) and ``L/sigmas`` (the rule's per-subject placement spread, m).
"""
from __future__ import annotations

import numpy as np

from occlu.body.bank import list_bodies, load_body
from occlu.markers.layout import bind_layout, list_marker_layouts, load_layout

__all__ = ["bank_rest_offsets"]


def bank_rest_offsets() -> dict[str, np.ndarray]:
    """The arrays of the module docstring (float64), plus ``body_names``, ``joint_names``, ``parents`` and
    ``layouts``. About 3 s for the 37 bodies and 4 layouts."""
    bodies = list_bodies()
    layouts = list_marker_layouts()
    laid = {name: load_layout(name) for name in layouts}
    joint_names = parents = None
    offs = []
    m_off = {k: [] for k in layouts}
    m_nrm = {k: [] for k in layouts}
    for name in bodies:
        body = load_body(name)
        sk = body.skeleton
        if joint_names is None:
            joint_names, parents = list(sk.names), np.asarray(sk.parents, np.int64)
        elif list(sk.names) != joint_names:
            raise ValueError(f"bank body {name!r} has another joint set")
        head = sk.rest_global()[:, :3, 3]
        o = head - head[np.maximum(parents, 0)]
        o[parents < 0] = 0.0
        offs.append(o)
        verts = np.asarray(body.rest_vertices, np.float64)
        for lay in layouts:
            placed = bind_layout(laid[lay], body)
            bone = np.array([joint_names.index(b) for b in placed.bones])
            m_off[lay].append(placed.rest_positions(body) - head[bone])
            m_nrm[lay].append(np.asarray(placed.normals(verts[None], body.faces)[0], np.float64))
    out = {"body_names": np.array(bodies), "joint_names": np.array(joint_names), "parents": parents,
           "bone_offsets": np.stack(offs), "layouts": np.array(layouts)}
    for lay in layouts:
        out[f"{lay}/names"] = np.array(laid[lay].names)
        out[f"{lay}/bones"] = np.array([r.bone for r in laid[lay].rules])
        out[f"{lay}/offsets"] = np.stack(m_off[lay])
        out[f"{lay}/normals"] = np.stack(m_nrm[lay])
        out[f"{lay}/sigmas"] = laid[lay].sigmas.astype(np.float64)
    return out
