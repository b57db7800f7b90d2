"""`mocap-solve eval --mode capture`: held-out synthetic sequences through the same capture-level solve users get."""
from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from cli import solve_cli
from occlu.pipeline.generate import GenerateConfig, generate


def test_eval_capture_mode_with_the_packaged_model(tmp_path):
    data = tmp_path / "test.h5"
    generate(GenerateConfig(layouts=["rig8"], motions=["builtin:walk"], fps=60, window=120, seed=1), data,
             quiet=True)
    js = {}
    for mode in ("frame", "capture"):
        out = tmp_path / f"{mode}.json"
        r = CliRunner().invoke(solve_cli.main, ["eval", str(data), "--mode", mode, "--json", str(out), "--quiet"])
        assert r.exit_code == 0, r.output
        assert "marker-constrained joints" in r.output
        js[mode] = json.loads(out.read_text())
    for m in js.values():
        assert np.isfinite(m["jpe_cm"]) and np.isfinite(m["joe_constrained_deg"])
        cj = m["constrained_joints"]
        assert "LeftUpLeg" in cj and "Head" in cj
        assert not any("Finger" in n or "Thumb" in n or "Index" in n for n in cj)
    assert js["capture"]["mode"] == "capture" and js["frame"]["mode"] == "frame"
    # the capture-level solve keeps measured samples: clean visible markers come back exactly
    assert js["capture"]["visible_marker_error_cm"] < 1e-6
    # the network's number format: recorded, and bf16 blocks change the metrics only by their rounding
    out = tmp_path / "bf16.json"
    r = CliRunner().invoke(solve_cli.main, ["eval", str(data), "--precision", "bf16", "--json", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    bf = json.loads(out.read_text())
    assert js["frame"]["precision"] == "fp32" and bf["precision"] == "bf16"
    assert abs(bf["jpe_cm"] - js["frame"]["jpe_cm"]) < 0.1 and bf["jpe_cm"] != js["frame"]["jpe_cm"]
    r = CliRunner().invoke(solve_cli.main, ["eval", str(data), "--precision", "fp8", "--quiet"])
    assert r.exit_code == 2 and "fp8" in r.output
    # the body-shape prior: recorded; on generated takes (markers placed as the layouts place them, on bank bodies)
    # it puts the joints where the bodies have them (here 1.53 -> 0.78 cm, constrained JOE 11.2 -> 7.8 degrees)
    res = {}
    for opt in ("off", "on"):
        out = tmp_path / f"shape_{opt}.json"
        r = CliRunner().invoke(solve_cli.main, ["eval", str(data), "--mode", "capture", "--shape-prior", opt,
                                                "--json", str(out), "--quiet"])
        assert r.exit_code == 0, r.output
        res[opt] = json.loads(out.read_text())
    off, sp = res["off"], res["on"]
    assert sp["shape_prior"] == "on" and off["shape_prior"] == "off"
    assert sp["jpe_cm"] < 0.75 * off["jpe_cm"], (sp["jpe_cm"], off["jpe_cm"])
    assert sp["joe_constrained_deg"] < off["joe_constrained_deg"]
    assert sp["visible_marker_error_cm"] < 1e-6  # measured samples still kept
    # auto (the default) keeps the prior where the take's landmarks conform to it, as generated takes do: the same
    # numbers as on
    au = js["capture"]
    assert au["shape_prior"] == "auto" and au["jpe_cm"] == sp["jpe_cm"]
    r = CliRunner().invoke(solve_cli.main, ["eval", str(data), "--shape-prior", "--quiet"])
    assert r.exit_code == 2 and "--mode capture" in r.output
