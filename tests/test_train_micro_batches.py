"""Training on a CPU with the batch as micro-batches side by side (solver/train.py, ``micro_batches``): the same
gradient as one pass up to float rounding, the same weights from run to run, torch's thread count restored."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import solver_synth
from solver.checkpoint import read_checkpoint
from solver.distributed import from_env
from solver.model import OpenMoCapSolver, SolverConfig, loss_counts, solver_loss
from solver.train import TrainConfig, micro_batch_count, side_by_side_backward, train

SMALL = SolverConfig(d_model=16, heads=2, pos_layers=1, rot_layers=1)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _batch(b=37, m=12, j=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    vis = torch.rand(b, m, generator=g) > 0.2
    return {"observed": torch.randn(b, m, 3, generator=g) * 0.3, "visible": vis,
            "shifted": (torch.rand(b, m, generator=g) > 0.9) & vis, "markers": torch.randn(b, m, 3, generator=g) * 0.3,
            "joints": torch.randn(b, j, 3, generator=g) * 0.3,
            "joint_rotations": torch.eye(3).expand(b, j, 3, 3).contiguous()}


def _model(m=12, j=5):
    torch.manual_seed(0)
    return OpenMoCapSolver(SMALL, m, j, list(range(4)), torch.randn(4, 3) * 0.1, 0.4).train()


def test_micro_batches_give_the_one_pass_loss_and_gradient():
    from concurrent.futures import ThreadPoolExecutor

    batch = _batch()
    cfg = TrainConfig(data="-", out="-")
    one = _model()
    losses = solver_loss(one(batch["observed"], batch["visible"]), batch, one.scale)
    losses["total"].backward()
    for parts in (2, 3):
        two = _model()
        torch.set_num_threads(2)
        try:
            with ThreadPoolExecutor(parts) as pool:
                split = side_by_side_backward(two, batch, pool, parts, two.scale, cfg)
            assert torch.get_num_threads() == 2                     # restored
        finally:
            torch.set_num_threads(1)
        for k in losses:
            assert torch.allclose(split[k], losses[k].detach(), rtol=1e-5, atol=1e-7), k
        for (name, a), b in zip(one.named_parameters(), two.parameters()):
            assert torch.allclose(a.grad, b.grad, rtol=1e-4, atol=1e-7), name
    # the parts' loss denominators are the whole batch's counts
    assert loss_counts(batch)[3] == 37.0


def test_micro_batch_count():
    dist = from_env()
    cfg = TrainConfig(data="-", out="-")
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert micro_batch_count(cfg, cpu, dist) == 1                 # one torch thread (the fixture)
    torch.set_num_threads(2)
    try:
        assert micro_batch_count(cfg, cpu, dist) == 2
        assert micro_batch_count(cfg, cuda, dist) == 1
        assert micro_batch_count(TrainConfig(data="-", out="-", micro_batches=1), cpu, dist) == 1
    finally:
        torch.set_num_threads(1)
    assert micro_batch_count(TrainConfig(data="-", out="-", micro_batches=3), cpu, dist) == 3
    assert micro_batch_count(TrainConfig(data="-", out="-", micro_batches=9, batch_size=4), cpu, dist) == 4
    with pytest.raises(ValueError, match="micro_batches"):
        micro_batch_count(TrainConfig(data="-", out="-", micro_batches=0), cpu, dist)


def test_training_with_micro_batches_is_deterministic_and_near_one_pass(tmp_path):
    data = tmp_path / "d.h5"
    solver_synth.write_h5(data, n_seq=6, frames=40, seed=0)

    def run(name, micro):
        out = tmp_path / f"{name}.pt"
        train(TrainConfig(data=str(data), out=str(out), epochs=2, batch_size=32, model=SMALL, seed=0,
                          workers=0, metrics=False, micro_batches=micro), progress=False)
        return read_checkpoint(str(out))

    a, b, one = run("a", 2), run("b", 2), run("one", 1)
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k        # the same seed, the same weights
        assert torch.allclose(a["state_dict"][k], one["state_dict"][k], rtol=1e-3, atol=1e-4), k
    assert a["training"]["train_config"]["micro_batches_used"] == 2
    assert np.isfinite(a["training"]["history"][-1]["loss"])
