"""Training metrics (solver/metrics.py): the CSV beside the checkpoint (per epoch and per N steps), appended on
--resume, the PNG at the end and from `mocap-solve train-plot`, TensorBoard only when installed, rank 0 only under
torchrun; validation's constrained JOE; fine-tuning from another checkpoint (--init) with subject augmentation."""
from __future__ import annotations

import builtins
import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

import solver_synth
from cli import solve_cli
from solver.checkpoint import load_checkpoint, read_checkpoint
from solver.data import FrameStream, read_info
from solver.distributed import from_env
from solver.metrics import FIELDS, MetricsLog, metrics_paths, plot_metrics, read_metrics
from solver.model import SolverConfig
from solver.train import TrainConfig, train, validate

SMALL = SolverConfig(d_model=16, heads=2, pos_layers=1, rot_layers=1)
PNG = b"\x89PNG\r\n\x1a\n"


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("metrics") / "d.h5"
    solver_synth.write_h5(path, n_seq=6, frames=40, seed=0)
    return path


def _train(data, out, epochs, resume=False, **kw):
    cfg = TrainConfig(data=str(data), out=str(out), epochs=epochs, batch_size=32, workers=0, resume=resume,
                      model=SMALL, **kw)
    return train(cfg, progress=False, dist=from_env({}))


def _rows(out):
    with open(metrics_paths(out)["csv"], newline="") as f:
        return list(csv.DictReader(f))


def test_metrics_csv_png_and_resume_appends(tmp_path, data):
    out = tmp_path / "m.pt"
    _train(data, out, 2, log_every=2)
    paths = metrics_paths(out)
    assert paths["csv"] == str(tmp_path / "m.metrics.csv")
    rows = _rows(out)
    assert list(rows[0]) == list(FIELDS)
    ep = [r for r in rows if r["kind"] == "epoch"]
    st = [r for r in rows if r["kind"] == "step"]
    assert [int(r["epoch"]) for r in ep] == [0, 1]
    ck = read_checkpoint(out)
    assert int(ep[-1]["step"]) == ck["step"]
    assert st and all(int(r["step"]) % 2 == 0 for r in st)
    for r in ep:  # every epoch row has the loss terms, lr, speed and the validation errors
        for k in ("loss_total", "loss_pos", "loss_rot", "lr", "frames_per_s", "time_s", "val_jpe_cm",
                  "val_joe_deg"):
            assert float(r[k]) > 0, k
    h = ck["training"]["history"]
    assert float(ep[-1]["val_jpe_cm"]) == pytest.approx(h[-1]["jpe_cm"], rel=1e-4)
    assert float(ep[-1]["loss_total"]) == pytest.approx(h[-1]["loss"], rel=1e-4)
    assert Path(paths["png"]).read_bytes()[:8] == PNG

    # a row the interrupted run logged after its last checkpoint is dropped on resume; the rest is kept
    with open(paths["csv"], "a", newline="") as f:
        csv.writer(f).writerow(["step", 9, 999] + [""] * (len(FIELDS) - 3))
    before = _rows(out)[:-1]
    _train(data, out, 3, resume=True, log_every=2)
    after = _rows(out)
    assert after[:len(before)] == before
    steps = [int(r["step"]) for r in after]
    assert 999 not in steps and steps == sorted(steps)
    assert [int(r["epoch"]) for r in after if r["kind"] == "epoch"] == [0, 1, 2]
    times = [float(r["time_s"]) for r in after]
    assert times == sorted(times)  # resumed time continues from the first run's


def test_train_plot_cli_draws_a_running_jobs_csv(tmp_path, data):
    out = tmp_path / "m.pt"
    _train(data, out, 1, log_every=1)
    csv_path = metrics_paths(out)["csv"]
    png = tmp_path / "now.png"
    res = CliRunner().invoke(solve_cli.main, ["train-plot", csv_path, "--out", str(png)])
    assert res.exit_code == 0, res.output
    assert png.read_bytes()[:8] == PNG and png.stat().st_size > 5000
    res = CliRunner().invoke(solve_cli.main, ["train-plot", str(tmp_path / "missing.csv")])
    assert res.exit_code == 2
    rows = read_metrics(csv_path)
    assert isinstance(rows[0]["step"], int) and "val_jpe_cm" not in rows[0]  # empty cells left out


def test_tensorboard_only_when_installed(tmp_path, monkeypatch):
    real_import = builtins.__import__

    def no_tb(name, *a, **kw):
        if name.startswith("torch.utils.tensorboard") or name == "tensorboard":
            raise ImportError("no tensorboard")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_tb)
    log = MetricsLog(tmp_path / "a.pt")
    log.log({"kind": "epoch", "epoch": 0, "step": 1, "loss_total": 1.0})
    log.close()
    assert not os.path.exists(metrics_paths(tmp_path / "a.pt")["tensorboard"])
    monkeypatch.setattr(builtins, "__import__", real_import)
    pytest.importorskip("tensorboard")
    log = MetricsLog(tmp_path / "b.pt")
    log.log({"kind": "epoch", "epoch": 0, "step": 1, "loss_total": 1.0, "val_jpe_cm": 2.0})
    log.close()
    tb = metrics_paths(tmp_path / "b.pt")["tensorboard"]
    assert any(n.startswith("events.out.tfevents") for n in os.listdir(tb))


def test_disabled_log_writes_nothing(tmp_path):
    log = MetricsLog(tmp_path / "r1.pt", enabled=False)
    log.log({"kind": "epoch", "epoch": 0, "step": 1})
    log.close()
    assert os.listdir(tmp_path) == []


def test_validate_constrained_joe(tmp_path, data):
    out = tmp_path / "m.pt"
    _train(data, out, 1)
    model, _ = load_checkpoint(out)
    info = read_info(data)
    stream = FrameStream(data, info.ranges(), 64, shuffle=False)
    dev = torch.device("cpu")
    all_j = validate(model, stream, dev, constrained=list(range(len(info.joint_names))))
    assert all_j["joe_constrained_deg"] == pytest.approx(all_j["joe_deg"], rel=1e-5)
    one = [validate(model, stream, dev, constrained=[j])["joe_constrained_deg"] for j in range(len(info.joint_names))]
    assert sum(one) / len(one) == pytest.approx(all_j["joe_deg"], rel=1e-4)
    assert max(one) > 1.2 * min(one)  # the joints differ: the mean over a subset is not the mean over all
    assert "joe_constrained_deg" not in validate(model, stream, dev)


def test_init_fine_tunes_with_subject_augmentation(tmp_path, data):
    from solver.augment import SubjectAugment

    base = tmp_path / "base.pt"
    _train(data, base, 1)
    b = read_checkpoint(base)
    out = tmp_path / "ft.pt"
    res = _train(data, out, 3, init=str(base), subject_augment=SubjectAugment(), lr=1e-4, max_steps=b["step"])
    ck = read_checkpoint(out)
    assert res["epochs"] == ck["training"]["epochs"] == 1  # max_steps ended it after one epoch of three
    assert ck["normalisation"] == b["normalisation"]  # the statistics come from the initial checkpoint
    torch.testing.assert_close(ck["reference_shape"], b["reference_shape"])
    assert ck["training"]["train_config"]["init"] == str(base)
    assert ck["training"]["train_config"]["subject_augment"]["placement_max"] == 0.03
    assert ck["epoch"] == 0 and ck["step"] == b["step"]  # a fresh schedule, not a resume
    moved = max(float((ck["state_dict"][k].float() - v.float()).abs().max()) for k, v in b["state_dict"].items())
    assert moved > 0


def test_ddp_rank_zero_writes_one_row_per_epoch(tmp_path):
    data, val = tmp_path / "d.h5", tmp_path / "v.h5"
    solver_synth.write_h5(data, n_seq=4, frames=24, seed=0)
    solver_synth.write_h5(val, n_seq=2, frames=24, seed=1)
    out = tmp_path / "ddp.pt"
    exe = Path(sys.executable).parent / "mocap-solve"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "--no-python",
           str(exe), "train", str(data), "--out", str(out), "--val", str(val), "--batch-size", "24",
           "--epochs", "2", "--workers", "0", "--quiet", "--log-every", "1", "--d-model", "16", "--pos-layers", "1",
           "--rot-layers", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stdout + r.stderr
    rows = _rows(out)
    assert [(r["kind"], int(r["step"])) for r in rows] == [("step", 1), ("step", 2), ("epoch", 2),
                                                            ("step", 3), ("step", 4), ("epoch", 4)]
    ck = read_checkpoint(out)
    assert float(rows[-1]["loss_total"]) == pytest.approx(ck["training"]["history"][-1]["loss"], rel=1e-4)
    assert float(rows[-1]["val_jpe_cm"]) == pytest.approx(ck["training"]["validation"]["jpe_cm"], rel=1e-4)
    assert os.path.exists(metrics_paths(out)["png"])


def test_subject_aug_param_cli(tmp_path, data):
    r = CliRunner()
    out = tmp_path / "s.pt"
    res = r.invoke(solve_cli.main, ["train", str(data), "--out", str(out), "--subject-aug-param", "bogus=1",
                                    "--quiet"])
    assert res.exit_code == 2 and "bogus" in res.output and not out.exists()
    res = r.invoke(solve_cli.main, ["train", str(data), "--out", str(out), "--subject-aug-param", "drop_max=0",
                                    "--max-steps", "1", "--epochs", "1", "--d-model", "16", "--pos-layers", "1",
                                    "--rot-layers", "1", "--workers", "0", "--quiet"])
    assert res.exit_code == 0, res.output
    sa = read_checkpoint(out)["training"]["train_config"]["subject_augment"]
    assert sa["drop_max"] == 0 and sa["placement_max"] == 0.03
