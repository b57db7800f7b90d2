"""The shipped references (occlu/assets/reference_stats): contents, provenance, catalogue, loading errors, pooling;
rebuilt from the real captures when ../shared/data is there."""
import importlib.util
import json

import numpy as np
import pytest

from occlu.analysis.reference import (CATALOGUE, check_usable, list_references, load_catalogue, load_reference,
                                      load_references, pool_references, reference_dir, reference_level, split_specs)
from occlu.analysis.stats import compute_stats
from occlu.core.capture import Capture
from occlu.core.errors import InputError
from occlu.core.marker_names import PRODUCTION53, REGIONS

from conftest import REPO

EXPECTED = {"sfu": "marker", "squat": "marker", "rolling": "region", "shoulder": "region", "coda_gait": "region",
            "flicker_gait": "region"}


def capture(missing, names, fps=120.0):
    missing = np.asarray(missing, bool)
    pos = np.where(missing[..., None], np.nan, 0.0) * np.ones(3)
    return Capture(marker_names=list(names), positions=pos, visible=~missing, fps=fps, source="")


def test_shipped_references_levels_and_provenance():
    assert list_references() == sorted(EXPECTED)
    for name, level in EXPECTED.items():
        st = load_reference(name)
        p = st["provenance"]
        assert p["name"] == name and p["level"] == level == reference_level(st)
        for key in ("source", "md5", "sha256", "licence", "marker_set", "command", "provenance_line"):
            assert p[key], (name, key)
        assert len(p["md5"]) == 32 and len(p["sha256"]) == 64 and p["command"].endswith(f"--only {name}")
        check_usable(st, name)  # every shipped one has occlusion to compare with
        assert st["totals"]["n_interior_gaps"] >= 20
        if level == "marker":
            assert set(st["markers"]["names"]) == set(PRODUCTION53)
        else:  # every marker kept is in a known body region
            assert "other" not in st["markers"]["regions"] and st["markers"]["names"]


def test_catalogue_lists_every_capture_and_agrees_with_the_shipped_files():
    rows = load_catalogue()
    assert len(rows) == 21
    shipped = {r["shipped_as"]: r for r in rows if r["shipped_as"]}
    assert sorted(shipped) == list_references()
    for r in rows:
        if not r["shipped_as"]:
            assert r["why_not"] and (r["n_interior_gaps"] < 20 or r["missing_pct"] == 0)
    for name, r in shipped.items():
        st = load_reference(name)
        assert r["frames"] == st["totals"]["frames"] and r["n_interior_gaps"] == st["totals"]["n_interior_gaps"]
        top = min(zip(st["markers"]["occlusion_probability"], st["markers"]["names"]), key=lambda t: (-t[0], t[1]))
        assert r["top5"][0] == [top[1], round(100 * top[0], 2)]
    assert "catalogue" not in list_references() and (reference_dir() / CATALOGUE).is_file()
    with pytest.raises(InputError, match="unknown reference"):
        load_reference("catalogue")


def test_bad_reference_inputs_name_the_file_and_field(tmp_path):
    with pytest.raises(InputError, match="unknown reference 'nope'"):
        load_reference("nope")
    sel = tmp_path / "selection.json"
    sel.write_text(json.dumps({"kind": "cmu-occlu kl-select", "version": 1}))
    with pytest.raises(InputError) as e:
        load_reference(sel)
    assert e.value.field == "kind" and str(sel) in str(e.value)
    half = tmp_path / "half.json"
    st = load_reference("sfu")
    del st["markers"]["samples"]
    half.write_text(json.dumps(st))
    with pytest.raises(InputError) as e:
        load_reference(half)
    assert e.value.field == "markers.samples"
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_reference(tmp_path / "junk.json")
    # a gap-free capture is no reference
    clean = compute_stats(capture(np.zeros((50, 3)), ["LFHD", "C7", "LTOE"]))
    (tmp_path / "clean.json").write_text(json.dumps(clean))
    with pytest.raises(InputError, match="no occlusion"):
        load_references([str(tmp_path / "clean.json")])


def test_split_specs_and_unique_names(tmp_path):
    assert split_specs(["sfu,squat", " rolling ", "sfu"]) == ["sfu", "squat", "rolling"]
    assert split_specs("sfu") == ["sfu"]
    with pytest.raises(InputError):
        split_specs([" , "])
    copy = tmp_path / "other.json"
    st = load_reference("sfu")
    copy.write_text(json.dumps(st))  # same provenance name: made unique
    names = [n for n, _ in load_references(["sfu", str(copy)])]
    assert names == ["sfu", "sfu_2"]


def test_region_map_and_region_level_inference():
    miss = np.zeros((100, 4), bool)
    miss[10:20, 0] = True
    miss[30:33, 2] = True
    names = ["X_KNEE_LAT", "ABC", "FOO", "BAR"]
    st = compute_stats(capture(miss, names), region_map={"ABC": "torso", "FOO": "feet", "BAR": "hands"})
    assert st["markers"]["regions"] == ["legs", "torso", "feet", "hands"]
    assert st["regions"]["feet"]["occlusion_probability"] == pytest.approx(0.03)
    assert reference_level(st) == "region"
    with pytest.raises(InputError) as e:
        compute_stats(capture(miss, names), region_map={"ABC": "belly"})
    assert e.value.field == "region_map.ABC"
    st53 = compute_stats(capture(np.zeros((10, 53), bool), PRODUCTION53))
    assert reference_level(st53) == "marker"


def test_pool_weights_each_reference_equally():
    sfu, squat, rolling = (load_reference(n) for n in ("sfu", "squat", "rolling"))
    assert pool_references([("sfu", sfu)]) is sfu
    same = pool_references([("a", sfu), ("b", sfu)])
    assert same["provenance"]["level"] == "marker"
    assert np.allclose(same["markers"]["occlusion_probability"], sfu["markers"]["occlusion_probability"])
    g = np.asarray(sfu["gap_duration"]["interior"]["counts"], float)
    assert np.allclose(same["gap_duration"]["interior"]["probabilities"], g / g.sum())
    pool = pool_references([("sfu", sfu), ("squat", squat), ("rolling", rolling)])
    assert pool["provenance"]["level"] == "mixed" and pool["provenance"]["pooled_from"] == ["sfu", "squat", "rolling"]
    i, j = sfu["markers"]["names"].index("RFWT"), squat["markers"]["names"].index("RFWT")
    k = pool["markers"]["names"].index("RFWT")
    want = (sfu["markers"]["occlusion_probability"][i] + squat["markers"]["occlusion_probability"][j]) / 2
    assert pool["markers"]["occlusion_probability"][k] == pytest.approx(want)
    # the gap histogram is the mean of the normalised ones: rolling (181 gaps) counts as much as sfu (360)
    norm = [np.asarray(s["gap_duration"]["interior"]["counts"], float) for s in (sfu, squat, rolling)]
    mean = np.mean([h / h.sum() for h in norm], axis=0)
    assert np.allclose(pool["gap_duration"]["interior"]["probabilities"], mean)
    for reg in REGIONS:
        vals = [s["regions"][reg]["occlusion_probability"] for s in (sfu, squat, rolling) if s["regions"][reg]["samples"]]
        assert pool["regions"][reg]["occlusion_probability"] == pytest.approx(np.mean(vals))
    bad = json.loads(json.dumps(squat))
    bad["gap_duration"]["bin_edges"] = bad["gap_duration"]["bin_edges"][:-1]
    with pytest.raises(InputError) as e:
        pool_references([("sfu", sfu), ("bad", bad)])
    assert e.value.field == "gap_duration.bin_edges"


# ------------------------------------------------------------------------------------------ real data
def _script():
    spec = importlib.util.spec_from_file_location("make_reference_stats", REPO / "scripts" / "make_reference_stats.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_shipped_references_are_current(shared_data):
    mod = _script()
    for rel, entry in mod.CAPTURES.items():
        name = entry[1]
        if name is None:
            continue
        stats, row = mod.build(shared_data, rel)
        shipped = load_reference(name)
        assert json.loads(json.dumps(stats)) == shipped, f"{name}.json is stale: rerun scripts/make_reference_stats.py"


def test_catalogue_is_current(shared_data):
    mod = _script()
    rows = [mod.build(shared_data, rel)[1] for rel in mod.CAPTURES]
    assert json.loads(json.dumps(rows)) == load_catalogue()
    # the region tables leave out what is not on the body, and nothing else
    st, _ = mod.build(shared_data, "c3d/pyomeca/markers_analogs.c3d")
    assert st["provenance"]["left_out"] == ["gauche_ext", "gauche_int", "droite_int", "droite_ext", "avant_gauche",
                                            "avant_droit", "arriere_droit", "arriere_gauche"]
    st, _ = mod.build(shared_data, "c3d/mocaprecovery/03_rolling.c3d")
    assert len(st["markers"]["names"]) == 64 and {r for r in st["markers"]["regions"]} == set(REGIONS)
