"""Oversampling of heavily occluded frames/sequences: weights, index and copies modes, flatter histogram,
determinism, atomic output, the CLI."""
import hashlib
import json

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from cli.occlu_cli import main
from occlu.core.errors import InputError
from occlu.formats.hdf5 import open_dataset
from occlu.pipeline.generate import GenerateConfig, generate
from occlu.analysis.oversample import (OversampleConfig, balance_weights, flatness, histogram, oversample, parse_bins)


@pytest.fixture(scope="module")
def small_h5(tmp_path_factory):
    out = tmp_path_factory.mktemp("os") / "in.h5"
    generate(GenerateConfig(layouts=["rig4", "rig16"], motions=["builtin:walk", "builtin:squat", "builtin:kneel"],
                            fps=20, window=30, seed=3, layout_mode="all", occluder="full"), out, quiet=True)
    # occluder="full": the data these tests were written on. On the low-res occluder's data (0.5 % other flags) the
    # copies-mode run below ends slightly less flat than it starts (0.819 < 0.825): copies are re-corrupted at
    # random, so "flatter after" is a property of this data, not a guarantee of oversample
    return out


def test_balance_weights_flatten_a_skewed_histogram():
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.uniform(0, 0.05, 900), rng.uniform(0.1, 0.15, 90), rng.uniform(0.3, 0.35, 10)])
    edges = np.linspace(0, 1, 21)
    w = balance_weights(values, edges, "uniform", max_weight=1000)
    assert w.mean() == pytest.approx(1.0)
    h = histogram(values, edges, w)
    occupied = h[h > 0]
    np.testing.assert_allclose(occupied, occupied[0], rtol=1e-9)  # uniform: every bin the same mass
    ws = balance_weights(values, edges, "sqrt", max_weight=1000)
    hs = histogram(values, edges, ws)
    assert flatness(histogram(values, edges)) < flatness(hs) < flatness(h) == pytest.approx(1.0)
    capped = balance_weights(values, edges, "uniform", max_weight=5)
    assert capped.max() <= 5 + 1e-9 and capped.mean() == pytest.approx(1.0)
    np.testing.assert_array_equal(balance_weights(values, edges, "none"), np.ones(len(values)))


def test_parse_bins():
    assert parse_bins("4") == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert parse_bins("0,0.1,1") == [0.0, 0.1, 1.0]
    with pytest.raises(InputError):
        parse_bins("a,b")
    with pytest.raises(InputError):
        OversampleConfig(bins=[0.1, 0.5]).validate()  # does not cover [0, 1]


def test_weights_mode_adds_datasets_and_flattens(small_h5, tmp_path):
    out = tmp_path / "w.h5"
    rep = oversample(small_h5, out, OversampleConfig(bins=parse_bins("20"), seed=1))
    assert rep["flatness_after"] > rep["flatness_before"]
    with h5py.File(small_h5) as f0, h5py.File(out) as f:
        vis = f0["visible"][()]
        w, idx = f["sample_weights"][()], f["frame_index"][()]
        assert w.shape == (len(vis),) and w.dtype == np.float32 and w.mean() == pytest.approx(1.0, rel=1e-5)
        assert idx.shape == (len(vis),) and (np.diff(idx) >= 0).all() and idx.max() < len(vis)
        np.testing.assert_array_equal(f["visible"][()], vis)  # data untouched
        # heavily occluded frames weigh more
        ratio = 1 - vis.mean(axis=1)
        assert w[ratio >= np.quantile(ratio, 0.9)].mean() > w[ratio <= np.quantile(ratio, 0.5)].mean()
        stored = json.loads(f.attrs["oversample"])
        assert stored["before"] == rep["before"] and stored["after"] == rep["after"]
        assert sum(rep["after"]) == len(idx)
    assert open_dataset(out).num_frames == len(vis)  # still a valid dataset
    assert not list(tmp_path.glob("*.tmp"))


def test_same_seed_same_output_other_seed_other_index(small_h5, tmp_path):
    cfg = OversampleConfig(seed=5)
    oversample(small_h5, tmp_path / "a.h5", cfg)
    oversample(small_h5, tmp_path / "b.h5", cfg)
    oversample(small_h5, tmp_path / "c.h5", OversampleConfig(seed=6))
    with h5py.File(tmp_path / "a.h5") as a, h5py.File(tmp_path / "b.h5") as b, h5py.File(tmp_path / "c.h5") as c:
        np.testing.assert_array_equal(a["frame_index"][()], b["frame_index"][()])
        assert not np.array_equal(a["frame_index"][()], c["frame_index"][()])
        np.testing.assert_array_equal(a["sample_weights"][()], c["sample_weights"][()])  # weights do not depend on it


def test_copies_mode_adds_recorrupted_sequences(small_h5, tmp_path):
    cfg = OversampleConfig(by="sequence-occluded-ratio", mode="copies", bins=parse_bins("0,0.05,0.1,0.2,0.4,1"),
                           max_weight=4, seed=2)
    rep = oversample(small_h5, tmp_path / "c1.h5", cfg)
    oversample(small_h5, tmp_path / "c2.h5", cfg)
    sha = [hashlib.sha256((tmp_path / n).read_bytes()).hexdigest() for n in ("c1.h5", "c2.h5")]
    assert sha[0] == sha[1]
    assert rep["copies"] > 0 and rep["flatness_after"] >= rep["flatness_before"]
    with open_dataset(small_h5) as d0, open_dataset(tmp_path / "c1.h5") as d:
        assert len(d) == len(d0) + rep["copies"] == rep["sequences_after"]
        copy_name = next(n for n in d.sequence_names if "~os" in n)
        orig = d[copy_name.split("~os")[0]]
        copy = d[copy_name]
        assert copy.source == orig.source and copy.layout == orig.layout
        np.testing.assert_array_equal(copy.markers, orig.markers)
        np.testing.assert_array_equal(copy.camera_count, orig.camera_count)
        vis_c, vis_o = copy.visible, orig.visible
        assert not (vis_c & (copy.camera_count < 2)).any()  # ray-traced occlusion is kept
        assert not np.array_equal(vis_c, vis_o)  # the random part is drawn afresh
        obs = copy.observed
        assert np.isnan(obs[~vis_c]).all() and not np.isnan(obs[vis_c]).any()


def test_cli_reports_histogram_and_refuses_to_overwrite(small_h5, tmp_path):
    out = tmp_path / "cli.h5"
    r = CliRunner().invoke(main, ["oversample", str(small_h5), str(out), "--bins", "10", "--target", "sqrt",
                                  "--quiet", "--json", str(tmp_path / "r.json")])
    assert r.exit_code == 0, r.output
    assert "before" in r.output and "flatness" in r.output
    assert json.loads((tmp_path / "r.json").read_text())["target"] == "sqrt"
    again = CliRunner().invoke(main, ["oversample", str(small_h5), str(out)])
    assert again.exit_code == 2 and "exists" in again.output
    bad = CliRunner().invoke(main, ["oversample", str(tmp_path / "missing.h5"), str(tmp_path / "x.h5")])
    assert bad.exit_code == 2 and not (tmp_path / "x.h5").exists()


def test_copies_keep_the_physical_models_flicker(tmp_path):
    from occlu.visibility.physical import SimParams

    sim = SimParams.physical().with_flicker(rate=1.0, median_s=0.05, sigma=0.3, marginal_boost=1.0)
    files = {}
    for name, sp in (("flicker", sim.to_dict()), ("centre", None)):
        files[name] = tmp_path / f"{name}.h5"
        generate(GenerateConfig(layouts=["rig4", "rig16"], motions=["builtin:walk", "builtin:kneel"], fps=20,
                                window=30, seed=3, layout_mode="all", occlusion="raytrace", sim_params=sp),
                 files[name], quiet=True)
    cfg = OversampleConfig(by="sequence-occluded-ratio", mode="copies", bins=parse_bins("0,0.05,0.1,0.15,0.2,0.3,1"),
                           max_weight=4, seed=1, target="uniform")
    lost = {}
    for name, src in files.items():
        rep = oversample(src, tmp_path / f"{name}-os.h5", cfg)
        with open_dataset(tmp_path / f"{name}-os.h5") as d:
            copies = [n for n in d.sequence_names if "~os" in n]
            assert copies and rep["copies"] == len(copies)  # rig4's sequences lose more than rig16's
            orig_drop, copy_drop = [], []
            for n in copies:
                c, o = d[n], d[n.split("~os")[0]]
                cams = c.camera_count >= 2
                assert not (c.visible & ~cams).any()  # what the cameras lose stays lost
                copy_drop.append((cams & ~c.visible).sum())  # lost although the cameras see it: flicker
                orig_drop.append((cams & ~o.visible).sum())
            lost[name] = (sum(orig_drop), sum(copy_drop))
    assert lost["centre"] == (0, 0)  # no flicker in the file, none in its copies
    o, c = lost["flicker"]
    assert o > 0 and c > 0  # the copies keep the flicker ...
    assert 0.5 < c / o < 2.0  # ... at the original's rate (another draw, not the same one)


@pytest.mark.parametrize("field, edit", [
    ("config", lambda cfg: "{not json"),
    ("config.sim_params.flicker", lambda cfg: json.dumps(dict(json.loads(cfg), sim_params={"flicker": {"rate": "often"}}))),
    ("config.corruption", lambda cfg: json.dumps(dict(json.loads(cfg), corruption={"no_such_field": 1}))),
])
def test_copies_refuse_generator_settings_they_cannot_read(small_h5, tmp_path, field, edit):
    """The copies are redrawn with the file's own settings; settings that cannot be read stop the run with one line
    naming the file and the field, and leave no output (they used to be dropped silently: a copy without the
    original's flicker or corruption)."""
    import shutil

    src = tmp_path / "bad.h5"
    shutil.copy(small_h5, src)
    with h5py.File(src, "r+") as f:
        f.attrs["config"] = edit(f.attrs["config"])
    out = tmp_path / "out.h5"
    cfg = OversampleConfig(by="sequence-occluded-ratio", mode="copies", max_weight=4, seed=1)
    with pytest.raises(InputError) as err:
        oversample(src, out, cfg)
    assert str(src) in str(err.value) and err.value.field.startswith(field) and "\n" not in str(err.value)
    assert not out.exists() and not (tmp_path / "out.h5.copies.h5").exists()


def test_copies_refuse_a_stored_rig_they_cannot_read(small_h5, tmp_path):
    import shutil

    src = tmp_path / "bad_rig.h5"
    shutil.copy(small_h5, src)
    with h5py.File(src, "r+") as f:
        rigs = json.loads(f.attrs["rig_yaml"])
        name = sorted(rigs)[0]
        rigs[name] = "cameras: [unclosed"
        f.attrs["rig_yaml"] = json.dumps(rigs)
    out = tmp_path / "out.h5"
    with pytest.raises(InputError) as err:
        oversample(src, out, OversampleConfig(by="sequence-occluded-ratio", mode="copies", max_weight=4, seed=1))
    assert str(src) in str(err.value) and err.value.field == f"rigs/{name}" and "\n" not in str(err.value)
    assert not out.exists()
