"""cmu-occlu export / render, re-posing bodies from a dataset, and worker-count independence of generate."""
import hashlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.occlu_cli import main
from occlu.pipeline.generate import GenerateConfig, generate

SMALL = dict(layouts=["rig8"], motions=["builtin:walk", "builtin:reach_across"], fps=30, window=40, seed=3)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "small.h5"
    generate(GenerateConfig(**SMALL), out, quiet=True)
    return out


def _seqs(path):
    from occlu.formats.hdf5 import open_dataset

    with open_dataset(path) as ds:
        return [(s.name, s.read()) for s in ds], list(ds.marker_names)


def test_export_openmocap_npz_contents(dataset, tmp_path):
    r = CliRunner().invoke(main, ["export", str(dataset), "--format", "openmocap-npz", "--out", str(tmp_path), "-q"])
    assert r.exit_code == 0, r.output
    seqs, names = _seqs(dataset)
    files = sorted(tmp_path.glob("*.npz"))
    assert len(files) == len(seqs)
    for name, rec in seqs:
        z = np.load(tmp_path / (name.replace("#", "_") + ".npz"))
        t = rec.num_frames
        assert z["M"].shape == (t, 56, 3) and z["M1"].shape == (t, 56, 3)
        assert z["J_t"].shape == (t, 31, 3) and z["J_R"].shape == (t, 31, 3, 3)
        assert all(z[k].dtype == np.float32 for k in ("M", "M1", "J_t", "J_R"))
        vis = rec.visible
        assert (~vis).any() and vis.any()
        assert (z["M1"][~vis] == 0).all() and not np.isnan(z["M1"]).any()
        np.testing.assert_array_equal(z["M1"][vis], rec.observed[vis])
        np.testing.assert_array_equal(z["M"], rec.markers)
        np.testing.assert_array_equal(z["J_t"], rec.joints)


def test_export_c3d_reads_back_with_ezc3d(dataset, tmp_path):
    import ezc3d

    seqs, names = _seqs(dataset)
    name, rec = seqs[0]
    for which in ("observed", "markers"):
        out = tmp_path / which
        r = CliRunner().invoke(main, ["export", str(dataset), "--format", "c3d", "--out", str(out),
                                      "--sequence", name, "--which", which])
        assert r.exit_code == 0, r.output
        files = list(out.glob("*.c3d"))
        assert len(files) == 1
        c = ezc3d.c3d(str(files[0]))
        assert list(c["parameters"]["POINT"]["LABELS"]["value"]) == names
        assert c["header"]["points"]["frame_rate"] == pytest.approx(rec.fps)
        assert c["parameters"]["POINT"]["UNITS"]["value"][0] == "mm"
        pts = np.transpose(c["data"]["points"][:3], (2, 1, 0)) / 1000.0  # (T, M, 3) metres
        assert pts.shape == rec.markers.shape
        if which == "observed":
            gaps = np.isnan(pts).any(axis=2)
            np.testing.assert_array_equal(gaps, ~rec.visible)
            np.testing.assert_allclose(pts[~gaps], rec.observed[~gaps], atol=1e-5)
        else:
            assert not np.isnan(pts).any()
            np.testing.assert_allclose(pts, rec.markers, atol=1e-5)


def test_render_writes_a_png_and_a_gif(dataset, tmp_path):
    png, gif = tmp_path / "f.png", tmp_path / "c.gif"
    r = CliRunner().invoke(main, ["render", str(dataset), "--sequence", "walk#1", "--frame", "5", "--out", str(png),
                                  "--gif", str(gif), "--gif-frames", "4", "--dpi", "60"])
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    from PIL import Image

    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 4
    assert not list(tmp_path.glob("*.tmp*"))


def test_reposed_body_carries_the_stored_markers(dataset):
    from occlu.viz.render_dataset import load_scene

    seqs, _ = _seqs(dataset)
    for name, rec in seqs[:2]:
        sc = load_scene(dataset, name, [0, rec.num_frames // 2, rec.num_frames - 1])
        for k in range(len(sc.frames)):
            d = np.linalg.norm(sc.markers[k][:, None] - sc.vertices[k][None], axis=2).min(axis=1)
            # markers sit ~9.5 mm off the skin; the nearest vertex of a 13k-vertex mesh is at most a few cm off
            assert d.max() < 0.04 and np.median(d) < 0.025, (name, d.max())
        assert np.isfinite(sc.vertices).all()


@pytest.mark.parametrize("cmd", [
    ["export", "{ds}", "--format", "c3d", "--out", "{tmp}/x", "--sequence", "nope"],
    ["export", "{ds}", "--format", "openmocap-npz", "--out", "{tmp}/x", "--sequence", "walk#0", "--sequence", "no"],
    ["render", "{ds}", "--sequence", "nope", "--out", "{tmp}/x.png"],
    ["render", "{ds}", "--sequence", "walk#0", "--frame", "9999", "--out", "{tmp}/x.png"],
    ["render", "{tmp}/missing.h5", "--sequence", "walk#0", "--out", "{tmp}/x.png"],
])
def test_bad_sequence_or_frame_is_one_line_and_exit_2(dataset, tmp_path, cmd):
    args = [a.format(ds=dataset, tmp=tmp_path) for a in cmd]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2, r.output
    assert r.output.strip().startswith("error:") and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.png").exists()


def test_two_workers_give_the_same_bytes_as_one(tmp_path):
    cfg = dict(layouts=["rig8"], motions=["builtin:squat", "builtin:twist", "builtin:kneel"], fps=20, window=30,
               seed=11)
    generate(GenerateConfig(**cfg), tmp_path / "w1.h5", workers=1, quiet=True)
    generate(GenerateConfig(**cfg), tmp_path / "w2.h5", workers=2, quiet=True)
    digest = [hashlib.sha256(Path(tmp_path / f).read_bytes()).hexdigest() for f in ("w1.h5", "w2.h5")]
    assert digest[0] == digest[1]


def test_fast_place_markers_matches_the_float64_reference_to_a_micrometre():
    from occlu.body.bank import load_body
    from occlu.body.normals import vertex_normals
    from occlu.body.skinning import skin
    from occlu.motion.builtin import builtin_motion
    from occlu.markers.layout import bind_layout, jitter_layout, load_layout, place_markers
    from occlu.motion.retarget import retarget

    body = load_body(5)
    target, _ = retarget(builtin_motion("twist").slice(0, 60), body.skeleton)
    target.root_translation[:, :2] -= target.root_translation[:, :2].mean(axis=0)
    verts = skin(body, target.global_transforms())
    for layout in ("production56", "plugin-gait39"):
        placed = jitter_layout(bind_layout(load_layout(layout), body), body, np.random.default_rng(1))
        fast = place_markers(placed, verts, body.faces)
        # the float64 formula: barycentric base + offset along the interpolated area-weighted vertex normal
        v = verts.astype(np.float64)
        corner = np.asarray(body.faces, np.int64)[placed.triangles]
        base = np.einsum("tmkc,mk->tmc", v[:, corner], placed.barycentric)
        ref = base + placed.normals(v, body.faces) * placed.offsets[None, :, None]
        assert fast.dtype == np.float32 and fast.shape == ref.shape
        assert np.abs(fast - ref).max() < 1e-6
        # the same as with whole-mesh vertex normals given explicitly, and for a single mesh
        full = place_markers(placed, verts, body.faces, normals=vertex_normals(verts, body.faces))
        assert np.abs(fast - full).max() < 1e-6
        np.testing.assert_allclose(place_markers(placed, verts[7], body.faces), fast[7], atol=1e-6)


def test_one_bvh_serves_every_bank_body_with_identical_flags():
    """generate reuses a tree built on one body's rest pose for all bodies of the same topology."""
    from occlu.body.bank import load_body
    from occlu.body.skinning import skin
    from occlu.motion.builtin import builtin_motion
    from occlu.cameras.rig import load_rig
    from occlu.markers.layout import bind_layout, load_layout, place_markers
    from occlu.motion.retarget import retarget
    from occlu.visibility import Visibility

    rig = load_rig("rig8")
    a, b = load_body(0), load_body(9)
    assert a.rest_vertices.shape != b.rest_vertices.shape or not np.allclose(a.rest_vertices, b.rest_vertices)
    target, _ = retarget(builtin_motion("bend_forward").slice(0, 40), b.skeleton)
    verts = skin(b, target.global_transforms())
    markers = place_markers(bind_layout(load_layout("production56"), b), verts, b.faces)
    own = Visibility(rig, b.rest_vertices, b.faces)(markers, verts, per_camera=True)[1]
    other = Visibility(rig, a.rest_vertices, a.faces)(markers, verts, per_camera=True)[1]
    assert own.any() and (~own).any()
    np.testing.assert_array_equal(own, other)


ODD_BVH = """HIERARCHY
ROOT Foo
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Bar
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
""" + "0 0 0 0 0 0 0 0 0\n" * 3


def test_an_error_inside_a_worker_is_reported_not_hung(tmp_path):
    """A file that reads (planning passes) but cannot be retargeted fails inside a worker process; the
    InputError must survive pickling back to the parent (it used not to: the pool hung)."""
    import pickle

    from occlu.core.errors import InputError

    e = pickle.loads(pickle.dumps(InputError("a.bvh", "frames", "bad")))
    assert isinstance(e, InputError) and str(e) == "a.bvh: frames: bad"
    odd = tmp_path / "odd.bvh"
    odd.write_text(ODD_BVH)
    cfg = dict(layouts=["rig8"], motions=[str(odd), "builtin:stand"], fps=20, window=20, seed=1)
    summary = generate(GenerateConfig(**cfg), tmp_path / "o.h5", workers=2, quiet=True)
    assert len(summary["errors"]) == 1 and "odd.bvh" in summary["errors"][0]["error"]
    assert summary["sequences"] >= 1
