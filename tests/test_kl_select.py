"""KL layout selection: divergence properties, comparison of statistics, ranking, JSON and the CLI end to end
(built-in motions, 3 presets, low fps, short windows)."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.occlu_cli import main
from occlu.core.errors import InputError
from occlu.core.capture import Capture
from occlu.analysis.kl_select import (BASELINE_NAME, SelectConfig, compare_stats, js_distance, kl_divergence,
                             rank_candidates, run_selection, smooth_distribution, stats_like)
from occlu.analysis.stats import compute_stats

NAMES = ["LFHD", "RFHD", "C7", "STRN", "LELB", "RELB", "LIWR", "RIWR", "LFWT", "RFWT", "LKNE", "RKNE", "LTOE", "RTOE"]


def synthetic_capture(rng, marker_p, gap_len, frames=1200, fps=120.0, names=NAMES):
    """Gaps of ``gap_len`` frames start at random frames with a per-marker rate giving occlusion ~ marker_p."""
    m = len(names)
    vis = np.ones((frames, m), bool)
    for j in range(m):
        n_gaps = rng.poisson(marker_p[j] * frames / gap_len)
        for s in rng.integers(1, frames - gap_len - 1, size=n_gaps):
            vis[s:s + gap_len, j] = False
    pos = np.where(vis[..., None], rng.normal(size=(frames, m, 3)), np.nan)
    return Capture(marker_names=list(names), positions=pos, visible=vis, fps=fps, source="")


# ------------------------------------------------------------------------------------------ divergences
def test_kl_is_zero_for_identical_and_positive_otherwise():
    p = np.array([3.0, 1.0, 0.0, 6.0])
    assert kl_divergence(p, p) == pytest.approx(0.0, abs=1e-12)
    assert kl_divergence(p, 2.5 * p) == pytest.approx(0.0, abs=1e-12)  # only the shape counts
    assert js_distance(p, p) == pytest.approx(0.0, abs=1e-7)
    q = np.array([1.0, 1.0, 1.0, 1.0])
    assert kl_divergence(p, q) > 0.05 and 0 < js_distance(p, q) <= 1.0
    # KL is asymmetric, JS symmetric
    assert kl_divergence(p, q) != pytest.approx(kl_divergence(q, p))
    assert js_distance(p, q) == pytest.approx(js_distance(q, p))


def test_kl_is_finite_with_empty_bins_and_empty_histograms():
    ref = np.array([10.0, 0.0, 0.0, 5.0])
    cand = np.array([0.0, 7.0, 9.0, 0.0])  # disjoint support: infinite without smoothing
    v = kl_divergence(ref, cand)
    assert np.isfinite(v) and v > 1.0
    assert np.isfinite(kl_divergence(ref, np.zeros(4)))  # no gaps at all -> uniform
    s = smooth_distribution(cand, 1e-3)
    assert s.sum() == pytest.approx(1.0) and (s > 0).all()
    # a larger epsilon smooths more, so the divergence shrinks
    assert kl_divergence(ref, cand, eps=1e-2) < kl_divergence(ref, cand, eps=1e-4)


def test_compare_matches_markers_by_name_and_reports_the_rate():
    rng = np.random.default_rng(0)
    p = np.linspace(0.01, 0.1, len(NAMES))
    ref = compute_stats(synthetic_capture(rng, p, 3, frames=12000))
    # the candidate has the same markers in another order plus two the reference lacks
    names2 = ["EXTRA1"] + NAMES[::-1] + ["L4"]
    p2 = np.concatenate([[0.5], p[::-1], [0.5]])
    cand_caps = [synthetic_capture(np.random.default_rng(1), p2, 3, frames=12000, names=names2)]
    cand = stats_like(ref, cand_caps)
    assert cand["markers"]["names"] == NAMES[::-1]  # restricted to the shared markers
    row = compare_stats(ref, cand)
    assert row["shared_markers"] == len(NAMES)
    assert row["kl_marker"] < 0.05 and row["kl_gap"] < 0.05
    # the same rates on the wrong markers are far more divergent
    wrong = compare_stats(ref, stats_like(ref, [synthetic_capture(np.random.default_rng(1), p, 3, frames=12000,
                                                                  names=NAMES[::-1])]))
    assert wrong["kl_marker"] > 5 * row["kl_marker"] and wrong["kl_region"] > row["kl_region"]
    assert row["rate_diff"] == pytest.approx(row["missing_frac"] - row["reference_missing_frac"])
    assert abs(row["rate_diff"]) < 0.02
    assert row["kl_total"] == pytest.approx(row["kl_marker"] + row["kl_gap"])
    none_shared = compute_stats(synthetic_capture(rng, [0.1, 0.1], 3, names=["AAA", "BBB"]))
    with pytest.raises(InputError):
        compare_stats(ref, none_shared)


def test_ranking_picks_the_candidate_that_matches_a_synthetic_reference():
    p = np.where(np.arange(len(NAMES)) % 3 == 0, 0.12, 0.01)
    ref = compute_stats(synthetic_capture(np.random.default_rng(5), p, 4))
    cands = {
        "match": synthetic_capture(np.random.default_rng(6), p, 4),
        "wrong_markers": synthetic_capture(np.random.default_rng(7), p[::-1], 4),
        "long_gaps": synthetic_capture(np.random.default_rng(8), p, 60),
        "flat": synthetic_capture(np.random.default_rng(9), np.full(len(NAMES), 0.05), 1),
    }
    rows = []
    for name, cap in cands.items():
        rows.append({"name": name, **compare_stats(ref, stats_like(ref, [cap]))})
    ranked, best, worst = rank_candidates(rows, "total", top=1, worst=1)
    assert best[0]["name"] == "match"
    assert worst[0]["name"] != "match" and worst[0]["score" if "score" in worst[0] else "kl_total"] >= 0
    assert [r["name"] for r in ranked][0] == "match"
    # ranking by the gap histogram alone puts the long-gap candidate below the match
    ranked_gap, _, _ = rank_candidates(rows, "gap", top=1)
    assert ranked_gap.index(next(r for r in ranked_gap if r["name"] == "long_gaps")) > 0


# ------------------------------------------------------------------------------------------ end to end
SMALL = dict(candidates=["rig4", "rig8", "rig16"], motions=["builtin:walk", "builtin:squat"], fps=20, window=40,
             bodies=1, top=2, worst=1)


def test_selection_json_contents_and_determinism():
    a = run_selection(SelectConfig(**SMALL))
    b = run_selection(SelectConfig(**SMALL))
    a.pop("seconds"), b.pop("seconds")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert [r["name"] for r in a["candidates"]] and len(a["candidates"]) == 3
    scores = [r["score"] for r in a["candidates"]]
    assert scores == sorted(scores)
    assert [r["name"] for r in a["selected"]] == [r["name"] for r in a["candidates"][:2]]
    assert a["worst"][0]["name"] == a["candidates"][-1]["name"]
    for r in a["selected"]:
        assert r["layout"] in ("rig4", "rig8", "rig16")  # what generate --layout accepts
        for k in ("kl_marker", "kl_gap", "kl_region", "js_marker", "js_gap", "missing_frac"):
            assert np.isfinite(r[k])
    assert a["baseline"]["name"] == BASELINE_NAME and np.isfinite(a["baseline"]["kl_total"])
    assert a["mix"]["layouts"] == [r["layout"] for r in a["selected"]]
    assert a["reference"]["name"] == "sfu" and len(a["reference"]["marker_names"]) == 53
    assert a["sample"]["frames"] > 0
    # fewer cameras lose more markers on the same motion sample
    rate = {r["name"]: r["missing_frac"] for r in a["candidates"]}
    assert rate["rig4"] > rate["rig16"]
    json.dumps(a)  # JSON-able


def test_a_random_part_adds_occlusion_and_bad_options_are_input_errors():
    base = run_selection(SelectConfig(**{**SMALL, "candidates": ["rig8"], "top": 1, "worst": 0}))
    more = run_selection(SelectConfig(**{**SMALL, "candidates": ["rig8"], "top": 1, "worst": 0,
                                         "random_part": 0.1}))
    assert more["candidates"][0]["missing_frac"] > base["candidates"][0]["missing_frac"]
    # a stats JSON path works as the reference as well as a shipped name
    from occlu.analysis.reference import reference_dir
    squat = run_selection(SelectConfig(**{**SMALL, "candidates": ["rig8"], "top": 1, "worst": 0,
                                          "reference": str(reference_dir() / "squat.json")}))
    assert squat["reference"]["provenance"]["name"] == "squat"
    assert squat["reference"]["missing_frac"] != base["reference"]["missing_frac"]
    with pytest.raises(InputError):
        run_selection(SelectConfig(**{**SMALL, "rank_by": "nonsense"}))
    with pytest.raises(InputError):
        run_selection(SelectConfig(**{**SMALL, "candidates": ["no_such_rig"]}))


def test_cli_end_to_end_writes_json_and_plot(tmp_path):
    out, png = tmp_path / "selection.json", tmp_path / "selection.png"
    # a shell-expanded glob after one --candidates flag works as well as repeated flags
    r = CliRunner().invoke(main, ["kl-select", "--reference", "sfu", "--candidates", "camera_layouts/rig4.yaml",
                                  "camera_layouts/rig8.yaml", "--candidates", "rig16", "--motions", "builtin:walk", "--fps", "20",
                                  "--window", "40", "--bodies", "1", "--top", "2", "--worst", "1", "--quiet",
                                  "--out", str(out), "--plot", str(png)])
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert len(data["selected"]) == 2 and len(data["worst"]) == 1
    assert sorted(r["name"] for r in data["candidates"]) == ["rig16", "rig4", "rig8"]
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "holden-random" in r.output and "selected:" in r.output
    assert not list(tmp_path.glob("*.tmp*"))
    bad = CliRunner().invoke(main, ["kl-select", "--reference", "nope", "--out", str(tmp_path / "x.json")])
    assert bad.exit_code == 2 and "unknown reference" in bad.output
    assert not (tmp_path / "x.json").exists()


def test_sample_rigs_then_select_from_the_folder(tmp_path):
    rigs = tmp_path / "rigs"
    r = CliRunner().invoke(main, ["sample-rigs", str(rigs), "-n", "3", "--seed", "4"])
    assert r.exit_code == 0, r.output
    files = sorted(rigs.glob("*.yaml"))
    assert len(files) == 3
    again = tmp_path / "again"
    CliRunner().invoke(main, ["sample-rigs", str(again), "-n", "3", "--seed", "4"])
    assert [f.read_text() for f in files] == [f.read_text() for f in sorted(again.glob("*.yaml"))]
    res = run_selection(SelectConfig(**{**SMALL, "candidates": [str(rigs)], "motions": ["builtin:squat"],
                                        "top": 1, "worst": 0}))
    assert len(res["candidates"]) == 3
    assert res["selected"][0]["layout"].endswith(".yaml")
    bad = CliRunner().invoke(main, ["sample-rigs", str(tmp_path / "b"), "--cameras", "9", "3"])
    assert bad.exit_code == 2


def test_sim_params_simulate_the_candidates_under_the_physical_model(tmp_path):
    from occlu.visibility.physical import SimParams

    one = {**SMALL, "candidates": ["rig8"], "top": 1, "worst": 0}
    centre = run_selection(SelectConfig(**one))
    flick = SimParams.physical().with_flicker(rate=2.0, median_s=0.05, sigma=0.3)
    phys = run_selection(SelectConfig(**one, sim_params=flick.to_dict()))
    c, p = centre["candidates"][0], phys["candidates"][0]
    assert p["missing_frac"] > c["missing_frac"]  # the angle limit and the flicker lose more
    assert p["kl_gap"] != c["kl_gap"]
    assert phys["config"]["sim_params"]["flicker"]["rate"] == 2.0 and centre["config"]["sim_params"] is None
    # the CLI reads a parameter file (its layouts ignored: the candidates are what is selected)
    from occlu.visibility.physical import save_sim_params

    yaml_path = save_sim_params(SimParams.physical().with_flicker(rate=2.0), tmp_path / "p.yaml")
    out = tmp_path / "sel.json"
    args = ["kl-select", "--reference", "sfu", "--candidates", "rig4", "--motions", "builtin:walk", "--fps", "20",
            "--window", "40", "--bodies", "1", "--top", "1", "--quiet", "--out", str(out)]
    r = CliRunner().invoke(main, args + ["--sim-params", str(yaml_path)])
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["config"]["sim_params"]["flicker"]["rate"] == 2.0 and data["selected"][0]["layout"] == "rig4"
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nmarker: {rays: 0}\n")
    r = CliRunner().invoke(main, args + ["--sim-params", str(bad), "--force"])
    assert r.exit_code == 2 and "marker.rays" in r.output and len(r.output.strip().splitlines()) == 1
