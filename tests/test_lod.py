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
        assert GenerateConfig(**SMALL).occluder == "low"  # the default (99.54 % on the CMU takes, docs)


def test_bodies_without_a_low_res_mesh_are_traced_at_full_resolution():
    res = Resources(GenerateConfig(layouts=["rig8"], occluder="low"), {})
    bank = load_body(3)
    assert res.occluder(bank).num_vertices == load_body(3, lowres=True).num_vertices < bank.num_vertices
    other = bank.__class__(name="smpl-x", skeleton=bank.skeleton, rest_vertices=bank.rest_vertices,
                           faces=bank.faces, skin_indices=bank.skin_indices, skin_weights=bank.skin_weights,
                           source="smpl:model.npz")
    assert res.occluder(other) is None
    assert Resources(GenerateConfig(layouts=["rig8"], occluder="full"), {}).occluder(bank) is None
