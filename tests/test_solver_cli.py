import json

import pytest
import torch
from click.testing import CliRunner

import solver_synth
from cli import solve_cli
from solver.checkpoint import read_checkpoint


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_train_eval_resume_end_to_end(tmp_path):
    data = tmp_path / "train.h5"
    solver_synth.write_h5(data, n_seq=6, frames=60, seed=0, all_ref_occluded_every=7)
    out = tmp_path / "model.pt"
    r = CliRunner()
    common = ["--d-model", "32", "--pos-layers", "2", "--rot-layers", "1", "--batch-size", "64", "--workers", "0",
              "--quiet"]
    res = r.invoke(solve_cli.main, ["train", str(data), "--out", str(out), "--epochs", "2", *common])
    assert res.exit_code == 0, res.output
    ck = read_checkpoint(out)
    assert ck["epoch"] == 1 and ck["training"]["data"]["train_frames"] < 360  # whole sequences held out
    assert ck["training"]["validation"]["jpe_cm"] > 0
    res = r.invoke(solve_cli.main, ["train", str(data), "--out", str(out), "--epochs", "3", "--resume", *common])
    assert res.exit_code == 0, res.output
    ck2 = read_checkpoint(out)
    assert ck2["epoch"] == 2 and len(ck2["training"]["history"]) == 3 and ck2["step"] > ck["step"]

    js = tmp_path / "metrics.json"
    res = r.invoke(solve_cli.main, ["eval", str(data), "--model", str(out), "--json", str(js), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "JPE cm" in res.output
    m = json.loads(js.read_text())
    for key in ("frames", "jpe_cm", "joe_deg", "occluded_marker_error_cm", "shifted_marker_error_cm", "by_severity"):
        assert key in m
    assert m["frames"] == 360 and set(m["by_severity"]) == {"over_5pct", "over_10pct", "over_15pct", "over_20pct"}
    assert m["by_severity"]["over_5pct"]["sequences"] <= m["sequences"]


def test_train_in_bf16_records_it_and_keeps_fp32_weights(tmp_path):
    data = tmp_path / "train.h5"
    solver_synth.write_h5(data, n_seq=4, frames=40, seed=1)
    out = tmp_path / "bf16.pt"
    args = ["train", str(data), "--out", str(out), "--max-steps", "3", "--d-model", "32", "--pos-layers", "1",
            "--rot-layers", "1", "--batch-size", "32", "--workers", "0", "--quiet"]
    res = CliRunner().invoke(solve_cli.main, args + ["--precision", "bf16"])
    assert res.exit_code == 0, res.output
    ck = read_checkpoint(out)
    tc = ck["training"]["train_config"]
    assert tc["precision_used"] == "bf16" and tc["precision"] == "bf16"
    assert all(v.dtype == torch.float32 for v in ck["state_dict"].values() if v.is_floating_point())
    res = CliRunner().invoke(solve_cli.main, args + ["--precision", "auto", "--force"])
    assert res.exit_code == 2 and "auto" in res.output


def test_eval_without_model_uses_the_packaged_one(tmp_path, monkeypatch):
    import solver.capture.solve as solve_module

    data = tmp_path / "d.h5"
    solver_synth.write_h5(data, n_seq=2, frames=10)
    monkeypatch.setattr(solve_module, "DEFAULT_MODEL", tmp_path / "packaged.pt")
    res = CliRunner().invoke(solve_cli.main, ["eval", str(data), "--quiet"])
    assert res.exit_code == 2 and "packaged.pt" in res.output and "--model" in res.output, res.output
    out = tmp_path / "m.pt"
    r = CliRunner().invoke(solve_cli.main, ["train", str(data), "--out", str(out), "--epochs", "1", "--d-model", "16",
                                           "--pos-layers", "1", "--rot-layers", "1", "--workers", "0", "--quiet"])
    assert r.exit_code == 0, r.output
    monkeypatch.setattr(solve_module, "DEFAULT_MODEL", out)
    res = CliRunner().invoke(solve_cli.main, ["eval", str(data), "--quiet"])
    assert res.exit_code == 0 and "JPE cm" in res.output, res.output


def test_user_errors_exit_2(tmp_path):
    r = CliRunner()
    res = r.invoke(solve_cli.main, ["eval", str(tmp_path / "none.h5"), "--model", str(tmp_path / "m.pt")])
    assert res.exit_code == 2 and "error:" in res.output
    bad = tmp_path / "bad.pt"
    bad.write_text("not a model")
    data = tmp_path / "d.h5"
    solver_synth.write_h5(data, n_seq=2, frames=10)
    res = r.invoke(solve_cli.main, ["eval", str(data), "--model", str(bad)])
    assert res.exit_code == 2 and "checkpoint" in res.output


def test_unknown_first_argument_routes_to_default_command(monkeypatch):
    import click

    seen = {}

    @click.command("solve")
    @click.argument("src")
    @click.argument("dst")
    def fake(src, dst):
        seen["args"] = (src, dst)

    monkeypatch.setattr(solve_cli, "fake_solve", fake, raising=False)
    monkeypatch.setitem(solve_cli.COMMANDS, "solve", "cli.solve_cli:fake_solve")
    res = CliRunner().invoke(solve_cli.main, ["in.c3d", "out.bvh"])
    assert res.exit_code == 0, res.output
    assert seen["args"] == ("in.c3d", "out.bvh")


@pytest.mark.parametrize("flag", ["--no-chain", "--no-decouple"])
def test_ablation_switches_train_and_are_recorded(tmp_path, flag):
    data = tmp_path / "d.h5"
    solver_synth.write_h5(data, n_seq=4, frames=40, seed=2)
    out = tmp_path / "m.pt"
    res = CliRunner().invoke(solve_cli.main, ["train", str(data), "--out", str(out), "--epochs", "1", "--d-model", "32",
                                              "--pos-layers", "1", "--rot-layers", "1", "--workers", "0", "-q", flag])
    assert res.exit_code == 0, res.output
    cfg = read_checkpoint(out)["config"]
    assert cfg["chain"] is (flag != "--no-chain") and cfg["decouple"] is (flag != "--no-decouple")
    res = CliRunner().invoke(solve_cli.main, ["eval", str(data), "--model", str(out), "-q"])
    assert res.exit_code == 0, res.output


def test_export_for_inference_drops_training_state_and_keeps_outputs(tmp_path):
    import numpy as np
    import torch

    from solver.checkpoint import export_for_inference, load_checkpoint, read_checkpoint

    data = tmp_path / "d.h5"
    solver_synth.write_h5(data, n_seq=3, frames=30, seed=4)
    full = tmp_path / "full.pt"
    res = CliRunner().invoke(solve_cli.main, ["train", str(data), "--out", str(full), "--epochs", "1", "-q"])
    assert res.exit_code == 0, res.output
    slim = tmp_path / "slim.pt"
    export_for_inference(full, slim)
    assert "optimizer" in read_checkpoint(full) and "optimizer" not in read_checkpoint(slim)
    assert slim.stat().st_size < full.stat().st_size
    (a, ck), (b, _) = load_checkpoint(full), load_checkpoint(slim)
    obs = torch.randn(5, len(ck["marker_names"]), 3)
    vis = torch.rand(5, len(ck["marker_names"])) > 0.2
    with torch.no_grad():
        np.testing.assert_array_equal(a(obs, vis)["joints"].numpy(), b(obs, vis)["joints"].numpy())
