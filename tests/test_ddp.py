"""Data-parallel training: `torchrun --nproc_per_node 2 --no-python mocap-solve train` (gloo, CPU) takes the same
steps as one process with twice the batch on the same frames, records its world size and resumes."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import solver_synth
from occlu.core.errors import InputError
from solver.checkpoint import read_checkpoint
from solver.distributed import from_env, shard_sequences
from solver.model import SolverConfig
from solver.train import TrainConfig, train

B = 24  # frames per sequence = the per-rank batch: rank r's batch k is sequence 2k+r, one process's is both
SMALL = ["--d-model", "16", "--heads", "2", "--pos-layers", "1", "--rot-layers", "1"]


def _torchrun(data, val, out, epochs, resume=False):
    exe = Path(sys.executable).parent / "mocap-solve"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "--no-python",
           str(exe), "train", str(data), "--out", str(out), "--val", str(val), "--batch-size", str(B),
           "--epochs", str(epochs), "--no-augment", "--no-shuffle", "--workers", "0", "--quiet", *SMALL]
    if resume:
        cmd.append("--resume")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def _one_process(data, val, out, epochs, batch, resume=False):
    cfg = TrainConfig(data=str(data), out=str(out), val=str(val), epochs=epochs, batch_size=batch, augment=False,
                      shuffle=False, workers=0, resume=resume,
                      model=SolverConfig(d_model=16, heads=2, pos_layers=1, rot_layers=1))
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return train(cfg, progress=False, dist=from_env({}))
    finally:
        torch.set_num_threads(n)


def test_two_ranks_batch_b_match_one_process_batch_2b_and_resume(tmp_path):
    data, val = tmp_path / "d.h5", tmp_path / "v.h5"
    solver_synth.write_h5(data, n_seq=4, frames=B, seed=0)
    solver_synth.write_h5(val, n_seq=2, frames=B, seed=1)
    ddp, one, half = tmp_path / "ddp.pt", tmp_path / "one.pt", tmp_path / "half.pt"

    # 2 ranks x batch B: one epoch, then resumed for a second
    out = _torchrun(data, val, ddp, epochs=1)
    assert "x 2 ranks" in out and out.count("wrote") == 1  # rank 0 reports
    ck1 = read_checkpoint(ddp)
    assert ck1["training"]["world_size"] == 2 and ck1["step"] == 2
    assert ck1["training"]["data"]["frames_per_rank"] == [2 * B, 2 * B]
    _torchrun(data, val, ddp, epochs=2, resume=True)
    d = read_checkpoint(ddp)
    assert d["epoch"] == 1 and d["step"] == 4 and len(d["training"]["history"]) == 2

    # 1 process x batch 2B, the same procedure
    _one_process(data, val, one, 1, 2 * B)
    _one_process(data, val, one, 2, 2 * B, resume=True)
    o = read_checkpoint(one)
    assert o["training"]["world_size"] == 1 and o["step"] == 4
    for hd, ho in zip(d["training"]["history"], o["training"]["history"]):
        assert hd["loss"] == pytest.approx(ho["loss"], rel=1e-5)
        assert hd["jpe_cm"] == pytest.approx(ho["jpe_cm"], rel=1e-4)
        assert hd["joe_deg"] == pytest.approx(ho["joe_deg"], rel=1e-4)
    # the averaged gradients (Adam's first moments) agree to float rounding; the weights to a few 1e-5: Adam turns
    # gradients that are zero but for rounding (the attention keys' bias) into steps of up to lr, either sign
    for i, st in o["optimizer"]["state"].items():
        torch.testing.assert_close(d["optimizer"]["state"][i]["exp_avg"], st["exp_avg"], atol=1e-7, rtol=1e-4)
    worst = max(float((d["state_dict"][k].float() - v.float()).abs().max()) for k, v in o["state_dict"].items())
    assert worst < 1e-4

    # the comparison has teeth: one process with batch B (other batches) is far off
    _one_process(data, val, half, 2, B)
    h = read_checkpoint(half)
    far = max(float((h["state_dict"][k].float() - v.float()).abs().max()) for k, v in o["state_dict"].items())
    assert far > 20 * max(worst, 1e-6)


def test_shares_are_whole_sequences_balanced_by_frames():
    assert shard_sequences([0, 1, 2, 3, 4], [10] * 5, 2) == [[0, 2, 4], [1, 3]]
    assert shard_sequences([0, 1, 2, 3], [100, 10, 10, 10], 2) == [[0], [1, 2, 3]]
    assert shard_sequences([3, 5], [0, 0, 0, 7, 0, 7], 2) == [[3], [5]]
    with pytest.raises(InputError, match="only 2 training sequence"):
        shard_sequences([0, 1], [5, 5], 3)


def test_rank_environment():
    assert not from_env({}).enabled
    d = from_env({"RANK": "1", "WORLD_SIZE": "2", "LOCAL_RANK": "1"})
    assert (d.rank, d.world_size, d.local_rank, d.enabled, d.is_main) == (1, 2, 1, True, False)
    assert d.device(torch.device("cuda")) == torch.device("cuda", 1)
    assert d.device(torch.device("cpu")) == torch.device("cpu")
    for bad in ({"LOCAL_RANK": "0"}, {"RANK": "2", "WORLD_SIZE": "2"}, {"RANK": "x", "WORLD_SIZE": "2"}):
        with pytest.raises(InputError):
            from_env(bad)
