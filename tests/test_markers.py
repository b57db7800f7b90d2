"""Marker layouts: presets, binding on every bank body and an SMPL-format body, offset, symmetry, posing, jitter."""
from __future__ import annotations

import numpy as np
import pytest

from occlu.body.bank import list_bodies, load_body
from occlu.body.posing import pose_body
from occlu.core.errors import InputError
from occlu.core.marker_names import PRODUCTION53, PRODUCTION56
from occlu.markers.layout import (DEFAULT_OFFSET, MarkerLayout, Surface, bind_layout, jitter_layout, landmark_rules,
                           list_marker_layouts, load_layout, place_markers)

PRESETS = ["production56", "production53", "plugin-gait39", "cmu41"]


def all_landmarks() -> MarkerLayout:
    """Every built-in landmark: the union of all presets' rules (each preset marker is one of these)."""
    return MarkerLayout("all", tuple(landmark_rules().values()))


def skin_distance(body_vertices, faces, points) -> np.ndarray:
    _, q = Surface(body_vertices, faces).closest(points)
    return np.linalg.norm(points - q, axis=1)


@pytest.fixture(scope="module")
def bound_bank():
    lay = all_landmarks()
    return {name: (load_body(name), bind_layout(lay, load_body(name))) for name in list_bodies()}


def test_presets_load_with_their_names_and_order():
    assert set(PRESETS) <= set(list_marker_layouts())
    assert load_layout("production56").names == list(PRODUCTION56)
    assert load_layout("production53").names == list(PRODUCTION53)
    pig = load_layout("plugin-gait39")
    assert pig.num_markers == 39 and len(set(pig.names)) == 39
    assert {"LASI", "RPSI", "RBAK", "LWRA", "RWRB", "LHEE", "RTIB"} <= set(pig.names)
    assert load_layout("plug-in-gait39").names == pig.names  # alias of marker_names' spelling
    assert load_layout("cmu41").num_markers == 41
    # rules of their own where the set's convention differs from the anatomical landmark (docs/markers.md)
    own = {"production56": {"LFHD", "LBHD", "LHIP", "LTSH"}, "production53": {"LFHD", "LBHD", "LHIP"},
           "cmu41": {"LFHD", "LBHD", "LBWT", "LTHI", "LSHN"}, "plugin-gait39": set()}
    bar = {"cmu41": {"LWRA", "LWRB"}}   # the ends of a wrist bar, 3.5 cm off the skin
    every = set(landmark_rules())
    for name in PRESETS:
        lay = load_layout(name)
        assert np.all(lay.sigmas > 0)
        for r, off in zip(lay.rules, lay.offsets):
            left = "L" + r.name[1:] if r.name[0] == "R" and r.name != "RBAK" else r.name
            assert off == pytest.approx(0.035 if left in bar.get(name, ()) else DEFAULT_OFFSET), (name, r.name)
            assert (r.landmark in every) != (left in own[name]), (name, r.name, r.landmark)


def test_cmu41_order_matches_the_cmu_c3d_labels(shared_data):
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d(str(shared_data / "c3d" / "mocaprecovery" / "85_02.c3d"))
    labels = [lab.split(":")[-1] for lab in c["parameters"]["POINT"]["LABELS"]["value"]]
    assert load_layout("cmu41").names == labels


def test_every_landmark_binds_on_every_bank_body_at_the_offset(bound_bank):
    for name, (body, placed) in bound_bank.items():
        assert np.all(placed.triangles >= 0) and np.all(placed.triangles < body.num_faces)
        assert np.allclose(placed.barycentric.sum(axis=1), 1) and np.all(placed.barycentric >= 0)
        x = placed.rest_positions(body)
        assert np.all(np.isfinite(x))
        d = skin_distance(body.rest_vertices, body.faces, x.astype(np.float64))
        bad = [(n, round(1000 * float(e), 2)) for n, e in zip(placed.names, d) if abs(e - DEFAULT_OFFSET) > 0.001]
        assert not bad, f"{name}: markers not 9.5 +- 1 mm off the skin (mm): {bad}"


def test_left_right_markers_are_mirror_images(bound_bank):
    for name, (body, placed) in bound_bank.items():
        x = placed.rest_positions(body)
        idx = {n: i for i, n in enumerate(placed.names)}
        errs = {}
        for n, i in idx.items():
            if n.startswith("L") and "R" + n[1:] in idx:
                r = x[idx["R" + n[1:]]] * np.array([-1.0, 1.0, 1.0])
                errs[n] = float(np.linalg.norm(x[i] - r))
        assert len(errs) >= 30
        worst = max(errs, key=errs.get)
        assert errs[worst] < 0.02, f"{name}: {worst} and its right twin differ from mirror images by {errs[worst]:.3f} m"


def test_midline_markers_on_the_midline_and_landmarks_in_anatomical_order(bound_bank):
    for name, (body, placed) in bound_bank.items():
        x = dict(zip(placed.names, placed.rest_positions(body)))
        height = float(body.rest_vertices[:, 2].max())
        for n in ("ARIEL", "C7", "CLAV", "STRN", "T10", "L4"):
            assert abs(x[n][0]) < 0.01, (name, n)
        # front markers in front (-Y) of back markers; vertical order head > shoulders > waist > knee > ankle
        for front, back in (("LFHD", "LBHD"), ("CLAV", "C7"), ("STRN", "T10"), ("LFWT", "LBWT"), ("LFSH", "LBSH")):
            assert x[front][1] < x[back][1], (name, front, back)
        chain = ["ARIEL", "LFHD", "C7", "CLAV", "STRN", "LFWT", "LHIP", "LKNE", "LANK", "LTOE"]
        z = [x[n][2] for n in chain]
        assert all(a > b for a, b in zip(z, z[1:])), (name, dict(zip(chain, np.round(z, 3))))
        assert x["ARIEL"][2] > height - 0.02
        assert x["LKNE"][0] > x["LKNI"][0] and x["LELB"][0] > x["LIEL"][0] - 0.02
        assert x["LMT5"][0] > x["LMT1"][0] and x["LHEL"][1] > x["LANK"][1]


def test_outer_wrist_and_hand_markers_are_on_the_thumb_side(bound_bank):
    # OWR / OHAND: radial styloid and 2nd metacarpal head; IWR / IHAND: ulnar styloid and 5th metacarpal head (the
    # real production captures pair IHAND with IWR: test_layout_vs_real.py)
    for name, (body, placed) in bound_bank.items():
        x = dict(zip(placed.names, placed.rest_positions(body)))
        g = body.skeleton.rest_global()
        for side, thumb in (("L", "LThumb"), ("R", "RThumb")):
            t = g[body.skeleton.index(thumb), :3, 3]
            assert np.linalg.norm(x[side + "OWR"] - t) < np.linalg.norm(x[side + "IWR"] - t), name
            assert np.linalg.norm(x[side + "OHAND"] - t) < np.linalg.norm(x[side + "IHAND"] - t), name
            assert np.linalg.norm(x[side + "IHAND"] - x[side + "IWR"]) < np.linalg.norm(x[side + "IHAND"] - x[side + "OWR"])


def test_presets_bind_on_an_smpl_format_body(tmp_path):
    smpl_synth = pytest.importorskip("smpl_synth")
    from occlu.body.smpl import load_smpl_body

    body = load_smpl_body(smpl_synth.write_npz(tmp_path / "m.npz", smpl_synth.make_model(seed=3)))
    for preset in PRESETS:
        lay = load_layout(preset)
        placed = bind_layout(lay, body)
        x = placed.rest_positions(body)
        assert x.shape == (lay.num_markers, 3) and np.all(np.isfinite(x))
        assert np.all(placed.triangles >= 0)
        base = placed.surface_points(body.rest_vertices, body.faces)
        assert np.allclose(np.linalg.norm(x - base, axis=1), lay.offsets, atol=1e-4)
    x = dict(zip(lay.names, x))
    assert x["LFHD"][2] > x["LKNE"][2] and x["LKNE"][0] > 0 > x["RKNE"][0]


@pytest.fixture(scope="module")
def walk_on_body():
    from occlu.motion.builtin import builtin_motion
    from occlu.motion.retarget import retarget

    body = load_body("neutral_f")
    motion, _ = retarget(builtin_motion("walk", fps=60.0), body.skeleton)
    verts, _ = pose_body(body, motion.slice(0, 90))
    return body, verts


def test_markers_follow_the_skin_over_a_posed_clip(walk_on_body):
    body, verts = walk_on_body
    placed = bind_layout(load_layout("production56"), body)
    traj = place_markers(placed, verts, body.faces)
    assert traj.shape == (verts.shape[0], 56, 3) and traj.dtype == np.float32
    for t in range(0, verts.shape[0], 15):
        d = skin_distance(verts[t].astype(np.float64), body.faces, traj[t].astype(np.float64))
        assert np.all(np.abs(d - DEFAULT_OFFSET) < 0.003), (t, d.min(), d.max())
    # smooth: a marker moves no more than the skin under it (plus the normal's swing of the offset)
    step = np.linalg.norm(np.diff(traj, axis=0), axis=2)  # (T-1, M)
    tri_v = verts[:, body.faces[placed.triangles]]  # (T, M, 3, 3)
    skin_step = np.linalg.norm(np.diff(tri_v, axis=0), axis=3).max(axis=2)
    assert np.all(step <= 1.2 * skin_step + 0.002)
    assert step.max() < 0.1  # no jumps at 60 fps
    # the same result with precomputed full-mesh normals
    from occlu.body.normals import vertex_normals

    alt = place_markers(placed, verts[:5], body.faces, normals=vertex_normals(verts[:5], body.faces))
    assert np.allclose(alt, traj[:5], atol=1e-5)


def test_jitter_is_seeded_bounded_and_stays_on_the_skin():
    body = load_body("adult03_m") if "adult03_m" in list_bodies() else load_body(3)
    placed = bind_layout(load_layout("production56"), body)
    a = jitter_layout(placed, body, np.random.default_rng(7))
    b = jitter_layout(placed, body, np.random.default_rng(7))
    c = jitter_layout(placed, body, np.random.default_rng(8))
    assert np.array_equal(a.triangles, b.triangles) and np.array_equal(a.barycentric, b.barycentric)
    base = placed.surface_points(body.rest_vertices, body.faces)
    moved_a = a.surface_points(body.rest_vertices, body.faces)
    moved_c = c.surface_points(body.rest_vertices, body.faces)
    da = np.linalg.norm(moved_a - base, axis=1)
    assert not np.allclose(moved_a, moved_c)
    assert da.max() <= 3 * 0.01 + 0.003  # clipped at 3 sigma, plus the re-snap onto the curved skin
    assert 0.004 < np.median(da) < 0.02  # about sigma * sqrt(pi/2)
    x = a.rest_positions(body)
    d = skin_distance(body.rest_vertices, body.faces, x.astype(np.float64))
    assert np.all(np.abs(d - DEFAULT_OFFSET) < 0.0015)
    small = jitter_layout(placed, body, np.random.default_rng(7), sigma=0.001)
    assert np.linalg.norm(small.surface_points(body.rest_vertices, body.faces) - base, axis=1).max() < 0.0045
    assert placed.names == a.names and np.array_equal(placed.offsets, a.offsets)


def test_bind_cache_returns_independent_copies():
    body = load_body(0)
    lay = load_layout("cmu41")
    p1 = bind_layout(lay, body)
    p1.triangles[:] = 0
    p2 = bind_layout(lay, body)
    assert np.array_equal(p2.triangles, bind_layout(lay, body, cache=False).triangles)
    assert not np.all(p2.triangles == 0)


def test_custom_yaml_layout_and_its_errors(tmp_path):
    good = tmp_path / "mine.yaml"
    good.write_text("version: 1\nname: mine\ndefaults: {offset: 0.012, sigma: 0.005}\nmarkers:\n"
                    "  - LFHD\n  - {name: LKNEE, landmark: LKNE}\n"
                    "  - {name: LTHIGH, bone: LeftUpLeg, t: 0.5, dir: [0, 1, 0.5], sigma: 0.02}\n")
    lay = load_layout(good)
    assert lay.names == ["LFHD", "RFHD", "LKNEE", "RKNEE", "LTHIGH", "RTHIGH"]
    assert np.allclose(lay.offsets, 0.012) and lay.sigmas.tolist() == [0.005] * 4 + [0.02] * 2
    placed = bind_layout(lay, load_body(0))
    assert placed.rest_positions(load_body(0)).shape == (6, 3)

    cases = {
        "markers:\n  - {name: X, bone: LeftElbow, t: 0.5, dir: [0, 1, 0]}\n": "bone",
        "markers:\n  - {name: X, bone: Head, t: 0.5, dir: [0, 0, 0]}\n": "dir",
        "markers:\n  - {name: X, bone: Head, t: 0.5, dir: [0, 1]}\n": "dir",
        "markers:\n  - {name: X, bone: Head, dir: [0, 1, 0], colour: red}\n": "colour",
        "markers:\n  - NOSUCH\n": "landmark",
        "marker: []\n": "marker",
        "markers: [LFHD, LFHD]\n": "markers",
        "markers: [C7]\norder: [C7, T10]\n": "order",
        "markers: [C7]\ndefaults: {offset: -1}\n": "defaults.offset",
        "markers: [C7\n": "yaml",
    }
    for i, (text, field) in enumerate(cases.items()):
        path = tmp_path / f"bad{i}.yaml"
        path.write_text(text)
        with pytest.raises(InputError) as err:
            load_layout(path)
        assert err.value.path == str(path) and field in err.value.field, (text, str(err.value))
        assert "\n" not in str(err.value)
    with pytest.raises(InputError) as err:
        load_layout("no-such-layout")
    assert "production56" in str(err.value)


def test_every_rule_ray_meets_the_skin_on_every_bank_body():
    """The binding ray of every preset marker crosses the skin (no fallback to the nearest surface point). A ray in
    the body's plane of symmetry passes through edges shared by two triangles; before the barycentric bounds got
    their tolerance, STRN's missed both on 16 of the bank's bodies and landed on a wrong skin point."""
    from occlu.markers import layout as lay_mod

    for body_name in list_bodies():
        body = load_body(body_name)
        frames = lay_mod.bone_frames(body)
        surf = lay_mod.body_surface(body)
        for preset in PRESETS:
            lay = load_layout(preset)
            o, d = lay_mod.rule_rays(lay, body, frames)
            face, _ = lay_mod._cast(o, d, surf.tri, surf)
            missed = [r.name for r, f in zip(lay.rules, face) if f < 0]
            assert not missed, (body_name, preset, missed)
