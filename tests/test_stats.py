"""Occlusion statistics, the stats CLI, and the shipped reference statistics."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from occlu.core.errors import InputError
from occlu.core.capture import Capture
from occlu.analysis.reference import list_references, load_reference
from occlu.analysis.stats import STATS_VERSION, compute_stats, default_gap_edges, gap_runs, stats_from_files


def capture(missing, names=None, fps=120.0, source=""):
    missing = np.asarray(missing, bool)
    T, M = missing.shape
    pos = np.zeros((T, M, 3))
    pos[missing] = np.nan
    return Capture(marker_names=names or [f"M{i}" for i in range(M)], positions=pos, visible=~missing, fps=fps,
                   source=source)


def test_gap_runs_and_edge_classification():
    miss = np.zeros((10, 3), bool)
    miss[0:2, 0] = True       # edge gap at start
    miss[4:7, 0] = True       # interior
    miss[9, 0] = True         # edge gap at end
    miss[:, 1] = True         # never seen: one edge gap of the whole take
    m, s, n = gap_runs(miss)
    assert list(zip(m, s, n)) == [(0, 0, 2), (0, 4, 3), (0, 9, 1), (1, 0, 10)]
    st = compute_stats(capture(miss))
    assert st["totals"]["n_interior_gaps"] == 1 and st["totals"]["n_edge_gaps"] == 3
    assert st["markers"]["n_interior_gaps"] == [1, 0, 0] and st["markers"]["n_edge_gaps"] == [2, 1, 0]
    assert st["markers"]["occlusion_probability"] == pytest.approx([0.6, 1.0, 0.0])
    assert st["inputs"][0]["markers_never_seen"] == 1


def test_gap_histogram_is_in_seconds():
    rng = np.random.default_rng(3)
    miss60 = rng.random((400, 4)) < 0.05
    miss120 = np.repeat(miss60, 2, axis=0)           # the same take sampled twice as fast
    a = compute_stats(capture(miss60, fps=60.0))
    b = compute_stats(capture(miss120, fps=120.0))
    assert a["gap_duration"]["interior"]["counts"] == b["gap_duration"]["interior"]["counts"]
    assert a["totals"]["interior_gap_s"] == pytest.approx(b["totals"]["interior_gap_s"])
    edges = np.asarray(a["gap_duration"]["bin_edges"])
    assert np.allclose(edges, default_gap_edges()) and np.allclose(edges[1:] / edges[:-1], np.sqrt(2))
    assert sum(a["gap_duration"]["interior"]["probabilities"]) == pytest.approx(1.0)


def test_occluded_ratio_and_regions_and_matching_by_name():
    miss = np.zeros((20, 4), bool)
    miss[5:10, 0] = True                       # LFHD occluded 5 frames: ratio 0.25 in those frames
    miss[12, :] = True                         # one frame fully occluded
    c1 = capture(miss, names=["LFHD", "RFWT", "LTOE", "STRN"])
    c2 = capture(np.zeros((10, 2), bool), names=["RFWT", "CUSTOM"], fps=60.0)
    st = compute_stats([c1, c2])
    json.dumps(st)                              # JSON-able
    assert st["version"] == STATS_VERSION
    assert st["markers"]["names"] == ["LFHD", "RFWT", "LTOE", "STRN", "CUSTOM"]
    assert st["markers"]["samples"] == [20, 30, 20, 20, 10]
    assert st["markers"]["regions"][:4] == ["head", "waist", "feet", "torso"]
    assert st["regions"]["head"]["occlusion_probability"] == pytest.approx(6 / 20)
    assert st["regions"]["waist"]["occlusion_probability"] == pytest.approx(1 / 30)
    assert "other" in st["regions"] and st["regions"]["other"]["markers"] == ["CUSTOM"]
    r = st["occluded_ratio"]
    assert sum(r["counts"]) == 30 and r["frames_without_occlusion"] == 24
    edges = np.asarray(r["bin_edges"])
    assert r["counts"][int(np.searchsorted(edges, 0.25, side="right")) - 1] == 5
    assert r["counts"][-1] == 1                 # ratio 1.0 falls in the last bin
    assert [i["frames"] for i in st["inputs"]] == [20, 10]


def test_bad_inputs():
    with pytest.raises(InputError):
        compute_stats([])
    with pytest.raises(InputError, match="gap_edges_s"):
        compute_stats(capture(np.zeros((3, 2), bool)), gap_edges_s=[1.0, 0.5])
    with pytest.raises(InputError, match="no input files"):
        stats_from_files([])


def test_reference_loader(tmp_path):
    names = list_references()
    assert {"sfu", "squat"} <= set(names)
    for name in names:
        ref = load_reference(name)
        assert ref["version"] == STATS_VERSION
        prov = ref["provenance"]
        assert prov["md5"] and prov["source"] and prov["licence"]
        assert ref["inputs"][0]["md5"] == prov["md5"]
    with pytest.raises(InputError, match="unknown reference"):
        load_reference("nope")
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 99}')
    with pytest.raises(InputError, match="bad.json: version"):
        load_reference(bad)


def test_cli_stats_writes_json_and_png(tmp_path):
    from cli.occlu_cli import main

    miss = np.random.default_rng(0).random((200, 56)) < 0.03
    m1 = np.where(miss[..., None], 0.0, 1.0) * np.array([0.1, 0.2, 1.0])
    np.savez(tmp_path / "seq.npz", M1=m1)
    out, png = tmp_path / "s.json", tmp_path / "s.png"
    res = CliRunner().invoke(main, ["stats", str(tmp_path / "seq.npz"), "--out", str(out), "--plot", str(png), "-q"])
    assert res.exit_code == 0, res.output
    st = json.loads(out.read_text())
    assert st["totals"]["missing_frac"] == pytest.approx(miss.mean())
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert load_reference(out)["markers"]["names"][0] == "ARIEL"
    res = CliRunner().invoke(main, ["stats", str(tmp_path / "nothing.c3d")])
    assert res.exit_code == 2 and "nothing.c3d" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "s.json.tmp").exists()


def test_sfu_stats_and_shipped_reference_current(shared_data):
    st = stats_from_files([shared_data / "sfu" / "0005_Jogging001.txt"])
    t = st["totals"]
    assert round(100 * t["missing_frac"], 1) == 2.9 and t["n_interior_gaps"] == 360
    assert t["interior_gap_s"]["median"] == pytest.approx(3 / 120) and t["interior_gap_s"]["max"] == pytest.approx(54 / 120)
    probs = dict(zip(st["markers"]["names"], st["markers"]["occlusion_probability"]))
    assert max(probs, key=probs.get) == "RFWT" and round(100 * probs["RFWT"], 1) == 26.9
    ref = load_reference("sfu")
    ref.pop("provenance")
    assert json.loads(json.dumps(st)) == ref, "shipped sfu.json is stale: rerun scripts/make_reference_stats.py"


def test_squat_reference_current(shared_data):
    st = stats_from_files([shared_data / "c3d" / "nimblephysics" / "squat.c3d"])
    assert st["totals"]["n_interior_gaps"] == 146 and round(st["totals"]["missing_frac"], 4) == 0.0173
    ref = load_reference("squat")
    ref.pop("provenance")
    assert json.loads(json.dumps(st)) == ref
