"""Visibility: hand-built scenes with known answers, the geometric tests, and numba == embree agreement
(synthetic deforming mesh always; the real body on a CMU walk when ../shared/data is there)."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from occlu.cameras.rig import Camera, Obstacle, Rig, load_rig, rig_from_dict
from occlu.visibility import (BACKENDS as REGISTRY, Visibility, VisibilityBackend, backend_class, in_view,
                              make_visibility, reconstructable, visibility)

BACKENDS = ["numba", "embree"]


def two_camera_rig(obstacles=()):
    cams = [Camera.look_at("east", [4, 0, 1], [0, 0, 1]), Camera.look_at("west", [-4, 0, 1], [0, 0, 1])]
    return Rig(cams, obstacles=list(obstacles))


def box(center, size):
    m = trimesh.creation.box(extents=size, transform=trimesh.transformations.translation_matrix(center))
    return Obstacle("box", m.vertices, m.faces)


def far_sphere():
    s = trimesh.creation.icosphere(2, radius=0.1)
    return np.asarray(s.vertices) + [0, 5, 5], np.asarray(s.faces)


@pytest.mark.parametrize("backend", BACKENDS)
def test_marker_behind_box_then_moved_out(backend):
    rig = two_camera_rig([box([1.5, 0, 1], [0.4, 0.4, 0.4])])  # box between the marker and the east camera
    v, f = far_sphere()
    markers = np.array([[[0.0, 0, 1]], [[0.0, 1.2, 1]]])  # frame 0 behind the box, frame 1 moved out of its shadow
    counts, flags = visibility(rig, markers, np.stack([v, v]), f, backend=backend, per_camera=True)
    assert flags[0, 0].tolist() == [False, True]
    assert counts[0, 0] == 1 and not reconstructable(rig, counts)[0, 0]
    assert flags[1, 0].tolist() == [True, True]
    assert counts[1, 0] == 2 and reconstructable(rig, counts)[1, 0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_body_occludes_and_start_offset_ignores_own_skin(backend):
    rig = two_camera_rig()
    s = trimesh.creation.icosphere(4, radius=0.3)
    v = np.asarray(s.vertices) + [0, 0, 1]
    # marker 9.5 mm off the sphere's east side: the east camera sees it, the sphere hides it from the west one
    m = np.array([[[0.3095, 0, 1.0]]])
    c, fl = visibility(rig, m, v[None], s.faces, backend=backend, per_camera=True)
    assert fl[0, 0].tolist() == [True, False]
    # a marker exactly on the skin still sees out thanks to the start offset
    m = np.array([[[0.0, 0.0, 1.3]]])
    rig_up = Rig([Camera.look_at("top", [0, 0.01, 4], [0, 0, 1], up=[0, 1, 0])])
    assert visibility(rig_up, m, v[None], s.faces, backend=backend)[0, 0] == 1
    assert visibility(rig_up, m, v[None], s.faces, backend=backend, start_offset=0.0)[0, 0] in (0, 1)


def test_backends_share_one_class_shape():
    from occlu.visibility.embree import EmbreeVisibility
    from occlu.visibility.numba_bvh import NumbaVisibility

    assert list(REGISTRY) == BACKENDS
    assert backend_class("numba") is NumbaVisibility and backend_class("embree") is EmbreeVisibility
    rig = two_camera_rig([box([1.5, 0, 1], [0.4, 0.4, 0.4])])
    v, f = far_sphere()
    m = np.array([[[0.0, 0, 1], [0.0, 1.2, 1]]])
    got = []
    for name in BACKENDS:
        vis = make_visibility(name, rig, v, f)
        assert isinstance(vis, VisibilityBackend) and vis.name == vis.backend == name
        flags = vis.flags(m, v)  # one mesh (V, 3) for every frame
        assert flags.dtype == np.uint8 and flags.shape == (1, 2, 2)
        np.testing.assert_array_equal(vis(m, v), flags.sum(-1))
        np.testing.assert_array_equal(Visibility(rig, v, f, backend=name)(m, v), flags.sum(-1))
        with pytest.raises(ValueError, match="points, the mesh has"):
            vis.flags(m, v[:-1])
        got.append(flags)
    np.testing.assert_array_equal(got[0], got[1])
    with pytest.raises(ValueError, match="choose from numba, embree"):
        make_visibility("optix", rig, v, f)


def test_rig_arrays_are_named_and_importing_needs_no_backend():
    import subprocess
    import sys

    rig = load_rig("rig8")
    arr = rig.packed()
    assert arr.R.shape == (8, 3, 3) and arr.intrinsics.shape == (8, 4) and arr.size.shape == (8, 2)
    for k, c in enumerate(rig.cameras):
        assert (arr.near[k], arr.far[k], arr.min_marker_px[k]) == (c.near, c.far, c.min_marker_px)
        np.testing.assert_allclose(arr.position[k], c.position)
        assert arr.intrinsics[k].tolist() == [c.fx, c.fy, c.cx, c.cy]
    code = "import sys, occlu.visibility; assert 'embreex' not in sys.modules and 'numba' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_frustum_range_pixel_size_and_nan():
    d = {"cameras": [{"name": "a", "position": [5, 0, 1], "look_at": [0, 0, 1], "resolution": [1000, 1000],
                      "fov_deg": {"horizontal": 40}, "range": {"near": 1, "far": 6}, "min_marker_px": 3.0}],
         "visibility": {"marker_diameter": 0.014}}
    rig = rig_from_dict(d)
    cam = rig.cameras[0]
    pts = np.array([[[0, 0, 1.0],  # centre, 5 m: 1374 px * 0.014 / 5 = 3.8 px -> seen
                     [0, 3, 1.0],  # outside the 40 degree frustum
                     [4.5, 0, 1],  # nearer than near
                     [-2, 0, 1],  # 7 m, beyond far
                     [np.nan, 0, 1],  # missing marker
                     [8, 0, 1]]])  # behind the camera
    got = in_view(rig, pts)[0, :, 0]
    assert got.tolist() == [True, False, False, False, False, False]
    assert cam.fx * 0.014 / 5 >= 3.0
    d["cameras"][0]["min_marker_px"] = 4.0  # now 3.8 px is too small
    assert not in_view(rig_from_dict(d), pts)[0, 0, 0]
    v, f = far_sphere()
    for be in BACKENDS:
        assert visibility(rig, pts, v[None], f, backend=be)[0].tolist() == [1, 0, 0, 0, 0, 0]


def test_mesh_file_obstacle(tmp_path):
    wall = trimesh.creation.box(extents=[0.05, 2, 2])
    wall.apply_translation([2, 0, 1])
    wall.export(tmp_path / "wall.obj")
    d = {"cameras": [{"name": "e", "position": [4, 0, 1], "look_at": [0, 0, 1], "resolution": [1000, 1000],
                      "fov_deg": 60}, {"name": "w", "position": [-4, 0, 1], "look_at": [0, 0, 1],
                                       "resolution": [1000, 1000], "fov_deg": 60}],
         "obstacles": [{"type": "mesh", "file": "wall.obj"},
                       {"type": "cylinder", "center": [-2, 0, 1], "radius": 0.2, "height": 2}]}
    rig = rig_from_dict(d, "rig.yaml", base_dir=tmp_path)
    v, f = far_sphere()
    for be in BACKENDS:
        c, fl = visibility(rig, np.array([[[0, 0, 1.0], [0, 2.2, 1.0]]]), v[None], f, backend=be, per_camera=True)
        assert c[0].tolist() == [0, 2]


def deforming_scene(T=30, seed=0):
    rng = np.random.default_rng(seed)
    parts = [trimesh.creation.capsule(height=0.5, radius=0.12, count=[12, 12]) for _ in range(4)]
    offs = [[0, 0, 1.0], [0.35, 0, 1.1], [-0.35, 0, 1.1], [0, 0.3, 0.5]]
    verts, faces, base = [], [], 0
    for p, o in zip(parts, offs):
        verts.append(np.asarray(p.vertices) + o)
        faces.append(np.asarray(p.faces) + base)
        base += len(p.vertices)
    v0 = np.concatenate(verts)
    f = np.concatenate(faces)
    ph = np.linspace(0, 2 * np.pi, T)[:, None, None]
    vt = v0[None] + 0.15 * np.sin(ph + 3 * v0[None, :, 2:3]) * np.array([1.0, 0.6, 0.1])
    idx = rng.choice(len(v0), 40, replace=False)
    mesh = trimesh.Trimesh(v0, f, process=False)
    markers = vt[:, idx] + 0.0095 * mesh.vertex_normals[idx]
    return v0, f, vt, markers


def test_numba_matches_embree_on_deforming_mesh_and_is_deterministic():
    v0, f, vt, m = deforming_scene()
    rig = load_rig("rig8_table")
    a = Visibility(rig, v0, f, backend="numba")(m, vt, per_camera=True)
    b = Visibility(rig, v0, f, backend="embree")(m, vt, per_camera=True)
    assert 0.1 < a[1].mean() < 0.95  # some occlusion, not all
    differ = (a[1] != b[1]).sum()
    assert differ <= 2, differ
    again = Visibility(rig, v0, f, backend="numba", leaf_size=2)(m, vt, per_camera=True)
    np.testing.assert_array_equal(again[1], a[1])
    np.testing.assert_array_equal(a[0], a[1].sum(-1))


def test_merge_px_through_interface():
    rig = two_camera_rig()
    v, f = far_sphere()
    m = np.array([[[0, 0, 1.0], [0, 0.002, 1.0], [0, 0.5, 1.0]]])
    assert visibility(rig, m, v[None], f)[0].tolist() == [2, 2, 2]
    assert visibility(rig, m, v[None], f, merge_px=3.0)[0].tolist() == [0, 0, 2]


# ------------------------------------------------------------------------------------------ real body

def _edge_margin(o, d, tmax, tri):
    """Per triangle: signed distance (m) of the segment's crossing point from the triangle boundary (>0 inside),
    -inf where the segment does not cross the plane within (0, tmax)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    denom = n @ d
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("ij,ij->i", n, a - o) / denom
    p = o + t[:, None] * d
    out = np.full(len(tri), -np.inf)
    ok = np.isfinite(t) & (t > -1e-6) & (t < tmax + 1e-6)
    dist = np.full(len(tri), np.inf)
    inside = np.ones(len(tri), bool)
    for e0, e1 in ((a, b), (b, c), (c, a)):
        e = e1 - e0
        s = np.clip(np.einsum("ij,ij->i", p - e0, e) / np.einsum("ij,ij->i", e, e), 0, 1)
        dist = np.minimum(dist, np.linalg.norm(p - (e0 + s[:, None] * e), axis=1))
        inside &= np.einsum("ij,ij->i", np.cross(e, p - e0), n) >= 0
    out[ok] = np.where(inside, dist, -dist)[ok]
    return out


def test_numba_matches_embree_on_real_body_walk(shared_data):
    bank = pytest.importorskip("occlu.body.bank")
    from occlu.body.posing import pose_body
    from occlu.formats import load_motion
    from occlu.motion.retarget import retarget
    from occlu.markers.layout import bind_layout, load_layout, place_markers

    body = bank.load_body(0)
    motion = load_motion(shared_data / "bvh" / "cmu" / "131_02.bvh").slice(0, 1200, 10)  # 120 frames of a walk
    motion, _ = retarget(motion, body.skeleton)
    verts, _ = pose_body(body, motion)
    markers = place_markers(bind_layout(load_layout("production56"), body), verts, body.faces)
    rig = load_rig("rig8")
    ca, fa = Visibility(rig, body.rest_vertices, body.faces, backend="numba")(markers, verts, per_camera=True)
    cb, fb = Visibility(rig, body.rest_vertices, body.faces, backend="embree")(markers, verts, per_camera=True)
    assert 0.05 < 1 - fa.mean() < 0.9  # the body hides a fair share of marker-camera pairs
    cams = np.stack([c.position for c in rig.cameras])
    grazing = 0
    for t, m, c in zip(*np.nonzero(fa != fb)):
        p = markers[t, m].astype(np.float64)
        d = cams[c] - p
        dist = np.linalg.norm(d)
        d /= dist
        o = p + 0.002 * d
        margin = _edge_margin(o, d, dist - 0.002, verts[t][body.faces].astype(np.float64))
        robust_hit = (margin > 1e-6).any()
        robust_miss = (margin < -1e-6).all()
        assert not robust_hit and not robust_miss, f"frame {t} marker {m} camera {c} differs and is not grazing"
        grazing += 1
    print(f"numba vs embree: {fa.size} marker-camera pairs, {grazing} grazing rays differ")
    assert grazing <= fa.size * 1e-3


def _brute_hits(o, d, tmax, verts, faces):
    """Möller–Trumbore against every triangle (numpy, float64): does segment o + t d, 0 < t < tmax, hit any?"""
    a, b, c = (verts[faces[:, k]].astype(np.float64) for k in range(3))
    e1, e2 = b - a, c - a
    p = np.cross(d[:, None], e2[None])
    det = (e1[None] * p).sum(-1)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o[:, None] - a[None]
    u = (s * p).sum(-1) * inv
    q = np.cross(s, e1[None])
    v = (d[:, None] * q).sum(-1) * inv
    t = (e2[None] * q).sum(-1) * inv
    hit = ok & (u >= 0) & (u <= 1) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < tmax[:, None])
    return hit.any(1)


@pytest.mark.parametrize("leaf", [1, 4, 8])
def test_sah_bvh_structure_and_any_hit_equal_brute_force(leaf):
    from occlu.visibility.numba_bvh import build_bvh, segment_hits

    v0, f, vt, _ = deforming_scene()
    b = build_bvh(v0, f, leaf)
    # every triangle in exactly one leaf, leaves no larger than asked, children numbered as documented
    assert sorted(b.order.tolist()) == list(range(len(f)))
    np.testing.assert_array_equal(b.faces, f[b.order])
    leaves = b.count > 0
    assert b.count[leaves].max() <= leaf and b.count.sum() == len(f)
    inner = np.flatnonzero(~leaves)
    assert (b.right[inner] > inner + 1).all() and (b.right[leaves] == -1).all()
    rng = np.random.default_rng(3)
    for frame in (0, 17):  # the rest pose the tree was built on, and a deformed frame (refit)
        verts = np.ascontiguousarray(vt[frame], np.float32)
        bounds = b.bounds(verts)
        kids = np.stack([inner + 1, b.right[inner]], 1)
        assert (bounds[kids, :3] >= bounds[inner, None, :3]).all()
        assert (bounds[kids, 3:] <= bounds[inner, None, 3:]).all()
        o = rng.uniform([-0.8, -0.5, 0.0], [0.8, 0.8, 1.6], (3000, 3))
        d = rng.normal(size=(3000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        tmax = rng.uniform(0.05, 2.0, 3000)
        got = np.zeros(3000, np.uint8)
        segment_hits(o, d, tmax, bounds, b.right, b.start, b.count, b.faces, verts, got)
        want = _brute_hits(o, d, tmax, verts, b.faces)
        assert 0.1 < want.mean() < 0.9
        np.testing.assert_array_equal(got.astype(bool), want)
