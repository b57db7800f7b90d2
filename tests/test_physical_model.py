"""The physical model of issue 14: the marker sphere's rays, the normal-angle limit, the floor, flicker, the
parameter YAML and generate --sim-params; numba == embree on the model."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from occlu.cameras.rig import Camera, Obstacle, Rig
from occlu.corruption import flicker_mask
from occlu.core.errors import InputError
from occlu.visibility import make_visibility, visibility
from occlu.visibility.physical import MarkerModel, SimParams, fit_flicker, load_sim_params, save_sim_params

BACKENDS = ["numba", "embree"]


def east_rig(obstacles=()):
    return Rig([Camera.look_at("east", [4, 0, 1], [0, 0, 1])], obstacles=list(obstacles))


def box(center, size):
    m = trimesh.creation.box(extents=size, transform=trimesh.transformations.translation_matrix(center))
    return Obstacle("box", m.vertices, m.faces)


def far_mesh():
    s = trimesh.creation.icosphere(1, radius=0.05)
    return np.asarray(s.vertices) + [0, 5, 5], np.asarray(s.faces)


@pytest.mark.parametrize("backend", BACKENDS)
def test_thin_obstacle_hides_the_centre_ray_but_not_the_sphere(backend):
    # a 4 mm rod across the line of sight: it stops the one centre ray, most of the 14 mm disc stays in view
    rig = east_rig([box([1.0, 0, 1], [0.004, 0.2, 0.004])])
    v, f = far_mesh()
    m = np.array([[[0.0, 0, 1]]])
    n = np.array([[[1.0, 0, 0]]])
    assert visibility(rig, m, v[None], f, backend=backend)[0, 0] == 0
    seen = visibility(rig, m, v[None], f, backend=backend, model=MarkerModel(rays=7, min_fraction=0.5), normals=n)
    assert seen[0, 0] == 1
    # ... unless all of the disc must be seen
    assert visibility(rig, m, v[None], f, backend=backend, model=MarkerModel(rays=7, min_fraction=1.0),
                      normals=n)[0, 0] == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_normal_angle_limit(backend):
    rig = east_rig()
    v, f = far_mesh()
    m = np.zeros((1, 3, 3)) + [0, 0, 1]
    ang = np.radians([0.0, 70.0, 100.0])  # skin normal turned away from the camera direction (+x)
    n = np.stack([np.cos(ang), np.sin(ang), 0 * ang], -1)[None]
    got = visibility(rig, m, v[None], f, backend=backend, model=MarkerModel(max_normal_angle_deg=80.0), normals=n)
    assert got[0].tolist() == [1, 1, 0]
    got = visibility(rig, m, v[None], f, backend=backend, model=MarkerModel(max_normal_angle_deg=60.0), normals=n)
    assert got[0].tolist() == [1, 0, 0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_floor_blocks_a_marker_below_it(backend):
    rig = east_rig()
    v, f = far_mesh()
    m = np.array([[[0.0, 0, 0.05], [0.0, 0, -0.02]]])
    n = np.array([[[1.0, 0, 0], [1.0, 0, 0]]])
    on = MarkerModel(floor=True)
    assert visibility(rig, m, v[None], f, backend=backend, model=on, normals=n)[0].tolist() == [1, 0]
    off = MarkerModel(floor=False, max_normal_angle_deg=179.0)
    assert visibility(rig, m, v[None], f, backend=backend, model=off, normals=n)[0].tolist() == [1, 1]


def test_backends_agree_on_the_physical_model():
    rng = np.random.default_rng(3)
    cams = [Camera.look_at(f"c{i}", [4 * np.cos(a), 4 * np.sin(a), 1.0 + 1.2 * (i % 2)], [0, 0, 1])
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 8, endpoint=False))]
    rig = Rig(cams, obstacles=[box([1.2, 0.5, 0.9], [0.05, 0.05, 2.0])])
    s = trimesh.creation.icosphere(3, radius=0.3)
    frames = [np.asarray(s.vertices) * [1.0, 1.0 + 0.1 * k, 1.0] + [0, 0, 1] for k in range(3)]
    d = rng.normal(size=(30, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    markers = np.stack([d * [0.31, 0.31 * (1 + 0.1 * k), 0.31] + [0, 0, 1] for k in range(3)])
    normals = np.repeat(d[None], 3, 0)
    for model in (MarkerModel(rays=5, min_fraction=0.6, max_normal_angle_deg=80, floor=True),
                  MarkerModel(rays=7, min_fraction=0.3), MarkerModel(rays=3, min_fraction=1.0, radius=0.02)):
        a = make_visibility("numba", rig, frames[0], s.faces, model=model).flags(markers, np.stack(frames),
                                                                                  normals=normals)
        b = make_visibility("embree", rig, frames[0], s.faces, model=model).flags(markers, np.stack(frames),
                                                                                   normals=normals)
        assert a.sum() > 0 and (a == 0).sum() > 0
        np.testing.assert_array_equal(a, b)


def test_model_needs_normals_and_centre_ray_is_the_old_tracer():
    rig = east_rig()
    v, f = far_mesh()
    vis = make_visibility("numba", rig, v, f, model=MarkerModel(rays=3))
    with pytest.raises(ValueError, match="normals"):
        vis(np.zeros((1, 1, 3)), v)
    assert make_visibility("numba", rig, v, f, model=MarkerModel()).model is None  # the centre-ray setting


def test_flicker_mask_rates_durations_and_seed():
    T, M, fps = 12000, 20, 120.0
    seen = np.ones((T, M), bool)
    a = flicker_mask(seen, np.random.default_rng(1), fps=fps, rate=0.5, median_s=0.02, sigma=0.3, max_s=0.25)
    b = flicker_mask(seen, np.random.default_rng(1), fps=fps, rate=0.5, median_s=0.02, sigma=0.3, max_s=0.25)
    np.testing.assert_array_equal(a, b)
    from occlu.analysis.stats import gap_runs

    _, _, n = gap_runs(a)
    assert 0.5 * 0.8 < len(n) / (T * M / fps) < 0.5 * 1.2  # starts per marker-second (overlaps merge a few)
    assert 2 <= np.median(n) <= 3  # 20 ms at 120 Hz = 2.4 frames
    assert n.max() <= 30
    # more drop-outs where the marker has just enough cameras
    counts = np.where(np.arange(M) < M // 2, 2, 6)[None].repeat(T, 0)
    c = flicker_mask(seen, np.random.default_rng(2), fps=fps, rate=0.5, median_s=0.01, sigma=0.0, max_s=0.25,
                     counts=counts, min_cameras=2, marginal_boost=5.0)
    assert c[:, :M // 2].mean() > 3 * c[:, M // 2:].mean()
    assert not flicker_mask(seen, np.random.default_rng(1), fps=fps, rate=0.0, median_s=0.02, sigma=0.3,
                            max_s=0.25).any()


def test_fit_flicker_from_a_reference():
    from occlu.analysis.reference import load_reference

    f = fit_flicker([load_reference("sfu")])
    assert 0.05 < f.rate < 1.0 and 0.008 <= f.median_s < 0.05 and f.sigma > 0


def test_sim_params_yaml_round_trip_and_errors(tmp_path):
    p = SimParams.physical().with_flicker(rate=0.7)
    path = save_sim_params(p, tmp_path / "p.yaml", extra={"fit": {"score": 1.0}})
    assert load_sim_params(path) == p
    assert load_sim_params("physical") == SimParams.physical()
    assert load_sim_params("centre-ray").marker.is_centre_ray
    for text, field in [("marker: {rays: 0}\n", "marker.rays"), ("flicker: {rate: -1}\n", "flicker.rate"),
                        ("marker: {colour: red}\n", "marker.colour"), ("floor: {enabled: 3}\n", "floor.enabled"),
                        ("wat: 1\n", "wat"), ("marker: {min_fraction: 1.5}\n", "marker.min_fraction"),
                        ("layouts: 3\n", "layouts")]:
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(InputError) as e:
            load_sim_params(bad)
        assert e.value.field == field and str(bad) in str(e.value)


def test_generate_sim_params_cli(tmp_path):
    from cli.occlu_generate import generate

    runner = CliRunner()
    bad = tmp_path / "bad.yaml"
    bad.write_text("marker:\n  max_normal_angle_deg: 0\n")
    out = tmp_path / "x.h5"
    r = runner.invoke(generate, ["--motions", "builtin:walk", "--out", str(out), "--sim-params", str(bad), "-q"])
    assert r.exit_code == 2 and not out.exists()
    assert "bad.yaml: marker.max_normal_angle_deg:" in r.output and len(r.output.strip().splitlines()) == 1
    good = save_sim_params(SimParams.physical().with_flicker(rate=2.0), tmp_path / "good.yaml")
    args = ["--motions", "builtin:walk", "--window", "60", "--fps", "60", "--occlusion", "raytrace", "-q",
            "--layout", "rig6"]
    r1 = runner.invoke(generate, args + ["--out", str(tmp_path / "a.h5"), "--sim-params", str(good)])
    r2 = runner.invoke(generate, args + ["--out", str(tmp_path / "b.h5"), "--sim-params", str(good)])
    r0 = runner.invoke(generate, args + ["--out", str(tmp_path / "c.h5")])
    assert r1.exit_code == r2.exit_code == r0.exit_code == 0, r1.output + r0.output
    from occlu.formats.hdf5 import open_dataset

    with open_dataset(tmp_path / "a.h5") as a, open_dataset(tmp_path / "b.h5") as b, \
            open_dataset(tmp_path / "c.h5") as c:
        va, vb, vc = (d.read_field("visible", slice(0, d.num_frames)) for d in (a, b, c))
        np.testing.assert_array_equal(va, vb)  # same seed, same file
        assert va.sum() < vc.sum()  # the physical model (and its flicker) loses more than the centre ray


def test_merge_blobs_is_merge_2d():
    from occlu.cameras.rig import load_rig
    from occlu.cameras.triangulation import merge_2d
    from occlu.visibility.merge import merge_blobs

    rig = load_rig("rig8")
    rng = np.random.default_rng(0)
    m = rng.normal([0, 0, 1], [0.05, 0.05, 0.05], size=(20, 40, 3))
    m[3, 4] = np.nan
    f = (rng.random((20, 40, rig.num_cameras)) < 0.8).astype(np.uint8)
    for px in (2.0, 6.0):
        got = merge_blobs(rig, m, f, px)
        assert 0 < got.sum() < f.sum()
        np.testing.assert_array_equal(got, merge_2d(rig, m, f, px))


def test_generate_physical_model_numba_equals_embree(tmp_path):
    from occlu.formats.hdf5 import open_dataset
    from occlu.pipeline.generate import GenerateConfig, generate

    counts = {}
    for backend in ("numba", "embree"):
        cfg = GenerateConfig(layouts=["rig6"], motions=["builtin:walk"], window=24, stride=100_000, fps=30.0, occlusion="raytrace",
                             backend=backend, sim_params=SimParams.physical().with_marker(rays=5).to_dict())
        generate(cfg, tmp_path / f"{backend}.h5", quiet=True)
        with open_dataset(tmp_path / f"{backend}.h5") as ds:
            counts[backend] = ds.read_field("camera_count", slice(0, ds.num_frames))
    assert counts["numba"].sum() > 0
    np.testing.assert_array_equal(counts["numba"], counts["embree"])
