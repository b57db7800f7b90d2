"""cmu-occlu calibrate: the search space, a seeded budgeted fit, resuming from the state file, the CLI and the
YAML it writes for generate --sim-params (a tiny built-in-motion sample: seconds, not minutes)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from occlu.analysis.calibrate import (SPACE, CalibrateConfig, Sample, decode, encode, fit, mutate, random_point,
                                      run_calibration, score_many, targets)
from occlu.core.errors import InputError
from occlu.visibility.physical import SimParams, load_sim_params

RIGS = ["rig6", "rig8"]


def tiny(**kw):
    base = dict(references=["sfu", "squat"], rigs=RIGS, motions=["builtin:walk", "builtin:squat"], max_motions=2,
                window=48, fps=60.0, bodies=1, budget=5, population=3)
    return CalibrateConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def sample():
    return Sample(tiny())


def test_space_decode_encode_mutate():
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = random_point(rng, len(RIGS))
        p = decode(x, RIGS)
        assert isinstance(p, SimParams) and set(p.layouts) <= set(RIGS) and p.layouts
        y = encode(p, RIGS)
        for k in ("rays", "min_fraction", "max_normal_angle_deg", "merge_px", "rig"):
            assert y[k] == x[k], k
        for k in ("flicker_rate", "flicker_median_s", "flicker_sigma", "flicker_boost"):
            assert y[k] == pytest.approx(x[k], rel=1e-3), k
        z = mutate(x, rng, len(RIGS), scale=0.5)
        for k, spec in SPACE.items():
            if spec[0] != "choice":
                assert spec[1] <= z[k] <= spec[2]
    a = mutate(x, np.random.default_rng(5), len(RIGS))
    assert a == mutate(x, np.random.default_rng(5), len(RIGS))
    assert decode({**x, "rig": len(RIGS)}, RIGS).layouts == tuple(RIGS)


def test_fit_is_seeded_and_resumes_where_it_stopped(sample, tmp_path):
    full = fit(tiny(), sample)
    again = fit(tiny(), sample)
    assert [e["x"] for e in full["evaluations"]] == [e["x"] for e in again["evaluations"]]
    assert [e["score"] for e in full["evaluations"]] == [e["score"] for e in again["evaluations"]]
    assert full["best"]["score"] == min(e["score"] for e in full["evaluations"])
    # the first candidates are the search's fixed start and the centre-ray model
    from occlu.analysis.calibrate import SEARCH_START

    assert full["evaluations"][0]["x"]["rays"] == SEARCH_START["marker"]["rays"]
    assert full["evaluations"][1]["x"]["rays"] == 1
    state = tmp_path / "state.json"
    part = fit(tiny(budget=2), sample, state=state)
    assert len(json.loads(state.read_text())["evaluations"]) == 2
    rest = fit(tiny(), sample, state=state, resume=True)
    assert [e["x"] for e in rest["evaluations"]] == [e["x"] for e in full["evaluations"]]
    assert [e["score"] for e in rest["evaluations"]] == pytest.approx([e["score"] for e in full["evaluations"]])
    assert part["evaluations"][0]["score"] == pytest.approx(full["evaluations"][0]["score"])
    with pytest.raises(InputError, match="other settings"):
        fit(tiny(seed=3), sample, state=state, resume=True)


def test_scores_flicker_changes_the_gap_term(sample):
    from occlu.analysis.calibrate import _load_refs

    refs = _load_refs(["sfu", "shoulder"])
    p = SimParams(layouts=("rig8",))
    no = score_many(refs, sample.visible(p))
    yes = score_many(refs, sample.visible(p.with_flicker(rate=2.0, median_s=0.02, sigma=0.3)))
    assert no["shoulder"]["marker_level"] == "region" and no["sfu"]["marker_level"] == "marker"
    for name in refs:
        assert yes[name]["kl_gap"] != no[name]["kl_gap"]
        assert yes[name]["missing_frac"] > no[name]["missing_frac"]
    # common random numbers: the same parameters, the same masks
    a, b = sample.visible(p.with_flicker(rate=2.0)), sample.visible(p.with_flicker(rate=2.0))
    assert all(np.array_equal(x.visible, y.visible) for x, y in zip(a, b))


def test_run_calibration_leave_one_out(sample):
    rep = run_calibration(tiny(budget=3, holdout=["rolling"]), loro=True)
    assert set(rep["assessment"]) == {"sfu", "squat", "rolling"}
    assert rep["assessment"]["rolling"]["role"] == "held out"
    assert set(rep["leave_one_out"]) == {"sfu", "squat"}
    assert rep["leave_one_out"]["sfu"]["fitted_on"] == ["squat"]
    t = targets(rep)
    assert set(t) == {"sfu", "squat"} and all(isinstance(v["total_half_of_random"], bool) for v in t.values())
    for row in rep["leave_one_out"].values():
        assert {"holden", "centre_ray", "calibrated"} <= set(row)


def test_calibrate_cli_writes_what_generate_reads(tmp_path):
    from cli.occlu_cli import main

    out = tmp_path / "params.yaml"
    args = ["calibrate", "--reference", "sfu", "--rigs", "rig8", "--motions", "builtin:walk", "--max-motions", "1",
            "--window", "40", "--fps", "60", "--bodies", "1", "--budget", "2", "--population", "2", "-q",
            "--out", str(out), "--state", str(tmp_path / "st.json")]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    p = load_sim_params(out)
    assert p.layouts == ("rig8",)
    assert "fit" in out.read_text()
    r = CliRunner().invoke(main, args)  # exists, no --force
    assert r.exit_code == 2 and "--force" in r.output
    r = CliRunner().invoke(main, ["calibrate", "--reference", "nosuch", "--out", str(tmp_path / "x.yaml"), "-q"])
    assert r.exit_code == 2 and not (tmp_path / "x.yaml").exists() and len(r.output.strip().splitlines()) == 1
    r = CliRunner().invoke(main, ["calibrate", "--reference", "sfu", "--resume", "--out", str(tmp_path / "y.yaml")])
    assert r.exit_code == 2 and "--state" in r.output


def test_rig_family_from_a_sample_rigs_folder(tmp_path):
    from occlu.analysis.rig_sampling import write_candidate_rigs

    paths = write_candidate_rigs(tmp_path / "rigs", 2, np.random.default_rng(0))
    cfg = tiny(references=["sfu"], rigs=[str(tmp_path / "rigs")], motions=["builtin:walk"], max_motions=1,
               budget=3, population=2)
    r = fit(cfg, Sample(cfg))
    fam = set(r["params"].layouts)
    assert fam and fam <= {str(p.resolve()) for p in paths}  # absolute paths: what generate --layout reads


def test_rate_objective_adds_the_log_rate_ratio(sample):
    import math

    from occlu.analysis.calibrate import _load_refs, abs_log_rate, objective

    refs = _load_refs(["sfu", "squat"])
    rows = score_many(refs, sample.visible(SimParams(layouts=("rig8",))))
    for name, row in rows.items():
        want = abs(math.log(max(row["missing_frac"], 1e-3) / refs[name]["totals"]["missing_frac"]))
        assert row["abs_log_rate"] == pytest.approx(want)
        assert objective(row, "rate") == pytest.approx(objective(row, "all") + want)
    assert abs_log_rate(0.0, {"totals": {"missing_frac": 0.0}}) == 0.0  # both floored: no infinity
    with pytest.raises(InputError, match="--objective"):
        tiny(objective="nosuch").validate()


def test_reference_motions_score_a_reference_on_its_own_sequences():
    cfg = tiny(motions=["builtin:walk"], max_motions=1, reference_motions={"squat": ["builtin:squat"]})
    s = Sample(cfg)
    assert s.groups == ["squat"]
    assert [p.group for p in s.posed] == [None, "squat"]
    p = SimParams(layouts=("rig8",))
    common, own = s.visible(p), s.visible(p, group="squat")
    assert [c.name for c in common] == [s.posed[0].sid] and [c.name for c in own] == [s.posed[1].sid]
    assert s.visible(p, group="sfu")[0].name == s.posed[0].sid  # no motions of its own: the common sample
    from occlu.analysis.calibrate import _load_refs

    refs = _load_refs(["squat"])
    a = score_many(refs, lambda rate, name: s.visible(p, rate, name), grouped=True)["squat"]
    b = score_many(refs, lambda rate: s.visible(p, rate))["squat"]
    assert a["kl_marker"] != b["kl_marker"]
    with pytest.raises(InputError, match="--reference-motions"):
        tiny(reference_motions={"rolling": ["builtin:walk"]}).validate()  # not a reference of this run


def test_arm_abduction_turns_the_arms_away_from_the_trunk():
    from occlu.analysis.placement import sample_summaries

    arms = {}
    for deg in (0.0, 15.0):
        s = Sample(tiny(motions=["builtin:walk"], max_motions=1, arm_abduction_deg=deg))
        arms[deg] = sample_summaries(s.posed, s.names)["arms"]
    for side in "RL":
        d = arms[15.0][side]["arm_out_of_trunk_plane_deg"] - arms[0.0][side]["arm_out_of_trunk_plane_deg"]
        assert 10.0 < d < 16.0, (side, d)
    with pytest.raises(InputError, match="--arm-abduction"):
        tiny(arm_abduction_deg=90.0).validate()


def test_rate_weight_scales_the_rate_term():
    from occlu.analysis.calibrate import objective

    row = {"kl_marker": 0.5, "kl_gap": 0.25, "kl_ratio": 0.125, "abs_log_rate": 1.0}
    assert objective(row, "rate", 3.0) == pytest.approx(0.875 + 3.0)
    assert objective(row, "all", 3.0) == pytest.approx(0.875)  # the weight only matters with the rate term
    with pytest.raises(InputError, match="--rate-weight"):
        tiny(rate_weight=-1.0).validate()


def test_calibrate_cli_reference_motions_and_bad_values(tmp_path):
    from cli.occlu_cli import main

    base = ["calibrate", "--reference", "sfu", "--rigs", "rig8", "--motions", "builtin:walk", "--max-motions", "1",
            "--window", "40", "--fps", "60", "--bodies", "1", "--budget", "2", "--population", "2", "-q"]
    out = tmp_path / "p.yaml"
    rep = tmp_path / "r.json"
    r = CliRunner().invoke(main, base + ["--reference-motions", "sfu=builtin:squat", "--objective", "rate",
                                         "--out", str(out), "--json", str(rep)])
    assert r.exit_code == 0, r.output
    data = json.loads(rep.read_text())
    assert data["sample"]["groups"] == ["sfu"] and data["config"]["reference_motions"] == {"sfu": ["builtin:squat"]}
    assert "abs_log_rate" in data["best"]["per_reference"]["sfu"]
    for extra, field in ((["--reference-motions", "sfu"], "--reference-motions"),
                         (["--reference-motions", "squat=builtin:walk"], "--reference-motions"),
                         (["--arm-abduction", "60"], "--arm-abduction"),
                         (["--objective", "rate", "--rate-weight", "-2"], "--rate-weight")):
        bad = tmp_path / "bad.yaml"
        r = CliRunner().invoke(main, base + extra + ["--out", str(bad)])
        assert r.exit_code == 2 and field in r.output, (extra, r.output)
        assert len(r.output.strip().splitlines()) == 1 and not bad.exists()
