"""kl-select with several references (pooled + per take), region-level references, leave-one-reference-out, and
the comparison plots (stats_plot) with their CLIs. Small: built-in motions, low fps, short windows."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.occlu_cli import main
from occlu.analysis.kl_select import (BASELINE_NAME, SelectConfig, compare_stats, leave_one_out, run_selection,
                                      score_simulation, simulate, stats_like)
from occlu.analysis.reference import load_reference, load_references
from occlu.analysis.stats import compute_stats
from occlu.core.capture import Capture
from occlu.core.errors import InputError
from occlu.core.marker_names import body_region

SMALL = dict(candidates=["rig4", "rig8", "rig16"], motions=["builtin:walk", "builtin:squat"], fps=20, window=40,
             bodies=1, top=2, worst=0)
SIM_NAMES = ["LFHD", "RFHD", "C7", "STRN", "LELB", "RELB", "LIWR", "RIWR", "LFWT", "RFWT", "LKNE", "RKNE", "LTOE",
             "RTOE"]


def synthetic(rng, per_marker_p, gap, names, frames=3000, fps=120.0):
    vis = np.ones((frames, len(names)), bool)
    for j, p in enumerate(per_marker_p):
        for s in rng.integers(1, frames - gap - 1, size=rng.poisson(p * frames / gap)):
            vis[s:s + gap, j] = False
    pos = np.where(vis[..., None], 0.0, np.nan) * np.ones(3)
    return Capture(marker_names=list(names), positions=pos, visible=vis, fps=fps, source="")


@pytest.fixture(scope="module")
def sim():
    return simulate(SelectConfig(**SMALL))


def test_region_reference_compares_body_regions():
    # another lab's labels: the lost samples are in the legs; region map from the "lab's" own table
    lab = ["HEADTOP", "CHEST", "KNEE_L", "KNEE_R", "TOE_L"]
    rmap = {"HEADTOP": "head", "CHEST": "torso", "KNEE_L": "legs", "KNEE_R": "legs", "TOE_L": "feet"}
    ref = compute_stats(synthetic(np.random.default_rng(0), [0.0, 0.01, 0.1, 0.1, 0.01], 4, lab), region_map=rmap)
    ref["provenance"] = {"name": "lab", "level": "region"}
    legs_p = [0.1 if body_region(n) == "legs" else 0.01 for n in SIM_NAMES]
    arms_p = [0.1 if body_region(n) in ("arms", "hands") else 0.01 for n in SIM_NAMES]
    good = synthetic(np.random.default_rng(1), legs_p, 4, SIM_NAMES)
    bad = synthetic(np.random.default_rng(2), arms_p, 4, SIM_NAMES)
    rg, rb = compare_stats(ref, stats_like(ref, [good])), compare_stats(ref, stats_like(ref, [bad]))
    assert rg["marker_level"] == "region" and rg["kl_marker"] == rg["kl_region"]
    assert rg["kl_marker"] < 0.5 * rb["kl_marker"]
    # only the regions the reference has: the simulated arms/hands do not count
    assert set(rg["regions"]) == {"head", "torso", "legs", "feet"}
    assert not {"LELB", "RELB", "LIWR", "RIWR"} & set(rg["marker_names"])


def test_several_references_pooled_and_per_take(sim):
    refs = load_references(["sfu", "squat,rolling"])
    single = score_simulation(sim, refs[:1])
    many = score_simulation(sim, refs, reference_name="three")
    assert many["reference"]["name"] == "three" and [b["name"] for b in many["references"]] == ["sfu", "squat",
                                                                                                  "rolling"]
    assert [b["level"] for b in many["references"]] == ["marker", "marker", "region"]
    by = {r["name"]: r for r in single["candidates"]}
    for row in many["candidates"] + [many["mix"], many["baseline"]]:
        assert sorted(row["per_reference"]) == ["rolling", "sfu", "squat"]
        assert all(np.isfinite(v["kl_total"]) for v in row["per_reference"].values())
    for row in many["candidates"]:  # a take's own score does not depend on what it is pooled with
        assert row["per_reference"]["sfu"]["kl_total"] == pytest.approx(by[row["name"]]["kl_total"])
    assert many["reference"]["level"] == "mixed"
    scores = [r["score"] for r in many["candidates"]]
    assert scores == sorted(scores)


def test_leave_one_out_selects_on_the_others(sim):
    refs = load_references(["sfu", "squat", "flicker_gait"])
    rows = leave_one_out(sim, refs, top=2)
    assert [r["held_out"] for r in rows] == ["sfu", "squat", "flicker_gait"]
    for r in rows:
        assert r["held_out"] not in r["selected_on"] and len(r["selected_on"]) == 2 and len(r["selected"]) == 2
        ref = dict(refs)[r["held_out"]]
        from occlu.analysis.kl_select import score_captures
        want = score_captures(ref, sim.captures[BASELINE_NAME])["kl_total"]
        assert r["random"]["kl_total"] == pytest.approx(want)
        assert r["ratio_total"] == pytest.approx(r["selected_mix"]["kl_total"] / r["random"]["kl_total"])
    with pytest.raises(InputError):
        leave_one_out(sim, refs[:1])


def test_cli_several_references_leave_one_out_and_compare_plot(tmp_path):
    out, png = tmp_path / "sel.json", tmp_path / "cmp.png"
    r = CliRunner().invoke(main, ["kl-select", "--reference", "sfu,rolling", "--reference", "flicker_gait",
                                  "--leave-one-out", "--candidates", "rig4", "rig16", "--motions", "builtin:walk",
                                  "--fps", "20", "--window", "40", "--bodies", "1", "--top", "1", "--quiet",
                                  "--out", str(out), "--plot-compare", str(png)])
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["config"]["reference"] == ["sfu", "rolling", "flicker_gait"] and len(data["leave_one_out"]) == 3
    assert "KL total per reference" in r.output and "held out" in r.output
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 30_000
    bad = CliRunner().invoke(main, ["kl-select", "--reference", "sfu", "--leave-one-out", "--out",
                                    str(tmp_path / "x.json")])
    assert bad.exit_code == 2 and "--leave-one-out" in bad.output and not (tmp_path / "x.json").exists()
    bad = CliRunner().invoke(main, ["kl-select", "--reference", "sfu,nope", "--out", str(tmp_path / "x.json")])
    assert bad.exit_code == 2 and "unknown reference 'nope'" in bad.output
    assert len(bad.output.strip().splitlines()) == 1


def test_comparison_plots_and_stats_cli(tmp_path, sim):
    from occlu.viz.stats_plot import body_order, plot_before_after, plot_real_vs_sim

    names = ["RTOE", "LFHD", "STRN", "RFHD", "LTOE", "C7", "CUSTOM"]
    ordered = [names[i] for i in body_order(names)]
    assert ordered == ["LFHD", "RFHD", "C7", "STRN", "LTOE", "RTOE", "CUSTOM"]
    before, after = (compute_stats(sim.captures[n]) for n in ("rig4", "rig16"))
    rnd = compute_stats(sim.captures[BASELINE_NAME])
    refs = load_references(["sfu", "rolling"])
    a = plot_real_vs_sim(refs, after, tmp_path / "a.png", random=rnd)
    b = plot_before_after(load_reference("sfu"), before, after, tmp_path / "b.png")
    for p in (a, b):
        assert p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 30_000
    files = {}
    for k, st in (("before", before), ("after", after), ("rnd", rnd)):
        files[k] = tmp_path / f"{k}.json"
        files[k].write_text(json.dumps(st))
    png = tmp_path / "ba.png"
    r = CliRunner().invoke(main, ["stats", str(files["after"]), "--reference", "sfu,rolling", "--before",
                                  str(files["before"]), "--baseline", str(files["rnd"]), "--plot", str(png), "-q"])
    assert r.exit_code == 0, r.output
    assert "KL vs reference" in r.output and "rolling" in r.output and png.stat().st_size > 30_000
    line = next(x for x in r.output.splitlines() if x.startswith("sfu "))
    want = compare_stats(load_reference("sfu"), after)["kl_total"]
    assert f"={want:.2f}" in line.split()[3]  # columns: name, level, before, after, baseline
    bad = CliRunner().invoke(main, ["stats", str(files["after"]), "--before", str(files["before"])])
    assert bad.exit_code == 2 and "--reference" in bad.output
    bad = CliRunner().invoke(main, ["stats", str(files["after"]), str(files["rnd"])])
    assert bad.exit_code == 2 and "only input" in bad.output


def test_a_region_level_reference_alone_plots(tmp_path):
    from occlu.viz.kl_plot import plot_selection
    from occlu.viz.stats_plot import plot_selection_comparison

    res = run_selection(SelectConfig(**{**SMALL, "reference": "rolling", "candidates": ["rig4", "rig8"], "top": 1}))
    assert res["reference"]["level"] == "region" and res["candidates"][0]["marker_level"] == "region"
    assert len(res["reference"]["marker_names"]) == 64  # its own labels, not the simulation's
    assert set(res["candidates"][0]["regions"]) == set(res["reference"]["regions"])
    for fn, p in ((plot_selection, tmp_path / "a.png"), (plot_selection_comparison, tmp_path / "b.png")):
        fn(res, p)
        assert p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 30_000


def test_body_silhouette_plot(tmp_path, sim):
    from occlu.viz.stats_plot import _body_points, _front_or_back, plot_body_occlusion, series_from_stats

    names, pts, tris = _body_points()
    front = dict(zip(names, _front_or_back(pts, tris)))
    assert front["LFHD"] and front["STRN"] and front["LFWT"] and not front["LBHD"] and not front["T10"]
    assert not front["LBWT"] and front["LTOE"] and not front["LHEL"]
    st = compute_stats(sim.captures["rig4"])
    p = plot_body_occlusion([series_from_stats(load_reference("sfu"), "sfu", "real"),
                             series_from_stats(st, "rig4", "sim")], tmp_path / "body.png")
    assert p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 20_000
    with pytest.raises(ValueError):  # a region-level reference has no markers to place
        plot_body_occlusion([series_from_stats(load_reference("rolling"), "rolling", "real")], tmp_path / "x.png")
