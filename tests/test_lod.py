"""The occluder level of detail (``--occluder low``): rays traced against the bank's low-res mesh while the markers
stay on the full-resolution surface, skinned only where they are read."""
from __future__ import annotations

import h5py
import numpy as np

from occlu.body.bank import load_body
from occlu.body.posing import pose_vertices
from occlu.markers.layout import bind_layout, jitter_layout, load_layout, place_markers
from occlu.motion.builtin import builtin_motion
from occlu.motion.retarget import retarget
from occlu.pipeline.generate import GenerateConfig, generate
from occlu.pipeline.resources import Resources
from occlu.pipeline.sequence import marker_patch

SMALL = dict(layouts=["rig8"], motions=["builtin:walk", "builtin:reach_across", "builtin:kneel"], fps=30, seed=5)


def test_markers_on_the_skinned_patch_are_the_markers_on_the_whole_mesh():
    body = load_body(7)
    placed = jitter_layout(bind_layout(load_layout("production56"), body), body, np.random.default_rng(0))
    target, _ = retarget(builtin_motion("twist").slice(0, 40), body.skeleton)
    g = target.global_transforms()
    whole = place_markers(placed, pose_vertices(body, g), body.faces)
    ids, faces, on_patch = marker_patch(placed, body)
    assert len(ids) < body.num_vertices // 10  # ~700 of 13k vertices are skinned
    patch = body.__class__(name=body.name, skeleton=body.skeleton, rest_vertices=body.rest_vertices[ids],
                           faces=faces, skin_indices=body.skin_indices[ids], skin_weights=body.skin_weights[ids])
    np.testing.assert_array_equal(place_markers(on_patch, pose_vertices(patch, g), faces), whole)


def test_low_and_full_occluders_give_the_same_markers_and_nearly_the_same_flags(tmp_path):
    generate(GenerateConfig(**SMALL, occluder="low"), tmp_path / "low.h5", quiet=True)
    generate(GenerateConfig(**SMALL, occluder="full"), tmp_path / "full.h5", quiet=True)
    with h5py.File(tmp_path / "low.h5") as a, h5py.File(tmp_path / "full.h5") as b:
        for k in ("markers", "joints", "joint_rotations"):
            np.testing.assert_array_equal(a[k][:], b[k][:])
        ca, cb = a["camera_count"][:], b["camera_count"][:]
        same = ((ca >= 2) == (cb >= 2)).mean()
        assert 0.99 < same < 1.0, same  # the flags differ (another mesh), rarely
        assert GenerateConfig(**SMALL).occluder == "low"  # the default (99.58 % on the CMU takes, docs)


def test_bodies_without_a_low_res_mesh_are_traced_at_full_resolution():
    res = Resources(GenerateConfig(layouts=["rig8"], occluder="low"), {})
    bank = load_body(3)
    occ, inflate = res.occluder(bank)
    assert load_body(3, lowres=True).num_vertices < occ.num_vertices < bank.num_vertices // 5
    assert res.occluder(bank)[0] is occ                        # built once per body
    other = bank.__class__(name="smpl-x", skeleton=bank.skeleton, rest_vertices=bank.rest_vertices,
                           faces=bank.faces, skin_indices=bank.skin_indices, skin_weights=bank.skin_weights,
                           source="smpl:model.npz")
    assert res.occluder(other) == (None, None)
    assert Resources(GenerateConfig(layouts=["rig8"], occluder="full"), {}).occluder(bank) == (None, None)


def test_the_hybrid_occluder_has_the_full_mesh_feet_and_the_low_mesh_elsewhere():
    from occlu.body.lod import FOOT_JOINTS, hybrid_occluder

    full, low = load_body(5), load_body(5, lowres=True)
    feet = [full.skeleton.index(j) for j in FOOT_JOINTS]
    on_feet = lambda b: (np.where(np.isin(b.skin_indices, feet), b.skin_weights, 0).sum(1) >= 0.5)  # noqa: E731
    n_low = low.num_vertices
    as_rows = lambda v: np.ascontiguousarray(v, np.float32).view("f4,f4,f4")  # noqa: E731
    # undecimated: every full-mesh foot vertex is in the occluder, at its place
    whole, _ = hybrid_occluder(full, low, reduction=0.0)
    assert np.isin(as_rows(full.rest_vertices[on_feet(full)]), as_rows(whole.rest_vertices[n_low:])).all()
    occ, inflate = hybrid_occluder(full, low)
    np.testing.assert_array_equal(occ.rest_vertices[:n_low], low.rest_vertices)
    assert inflate[:n_low].all() and not inflate[n_low:].any()   # only the low part is pushed out
    # decimated: fewer foot vertices, each a full-mesh vertex (on its surface, skinned as it)
    assert n_low < occ.num_vertices < whole.num_vertices
    assert np.isin(as_rows(occ.rest_vertices[n_low:]), as_rows(full.rest_vertices)).all()
    # no low face lies wholly on the feet; the triangles are about the low mesh's count, 9x fewer than the full
    assert not on_feet(low)[occ.faces[occ.faces.max(1) < n_low]].all(1).any()
    assert len(occ.faces) < len(full.faces) // 8
    # every bank body gets the same triangles (one tracer), at its own vertices
    other, _ = hybrid_occluder(load_body(9), load_body(9, lowres=True))
    np.testing.assert_array_equal(other.faces, occ.faces)
    assert not np.array_equal(other.rest_vertices, occ.rest_vertices)
    # joints the skeleton lacks: the low mesh as it is
    same, ones = hybrid_occluder(full, low, joints=("NoSuchJoint",))
    assert same is low and ones.all()
