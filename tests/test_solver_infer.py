"""solver.infer.solve: frames go through the network in chunks (CPU_CHUNK on a CPU, side by side in one thread per
torch thread); the chunk changes nothing but float rounding, the threads nothing at all, every frame lands in its
own row, and the shipped model's output matches the one-pass result."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from solver import infer
from solver.checkpoint import load_checkpoint
from solver.capture.solve import DEFAULT_MODEL
from solver.infer import solve


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _inputs(model, t, seed=0):
    rng = np.random.default_rng(seed)
    obs = (rng.normal(0, 0.3, (t, model.n_markers, 3)) + [0, 0, 1.0]).astype(np.float32)
    vis = rng.random((t, model.n_markers)) > 0.15
    obs[~vis] = np.nan
    return obs, vis


@pytest.mark.skipif(not DEFAULT_MODEL.exists(), reason="no packaged model")
def test_chunks_change_only_float_rounding(monkeypatch):
    model, _ = load_checkpoint(DEFAULT_MODEL)
    obs, vis = _inputs(model, 300)
    one = solve(model, obs, vis, chunk=300, fps=60.0)  # the whole input in one pass (how solve ran before chunking)
    default = solve(model, obs, vis, fps=60.0)
    odd = solve(model, obs, vis, chunk=7, batch_size=50, fps=60.0)
    for a, b, c in zip(one, default, odd):
        np.testing.assert_allclose(b, a, atol=2e-5, rtol=0)
        np.testing.assert_allclose(c, a, atol=2e-5, rtol=0)
    # each row is its own frame's answer (with its temporal context, for a model that reads one): frame 123 with
    # the frames within 0.5 s of it gives the same
    lo, hi = 123 - 30, 123 + 31
    alone = solve(model, obs[lo:hi], vis[lo:hi], fps=60.0)
    for a, b in zip(alone, one):
        np.testing.assert_allclose(a[123 - lo], b[123], atol=2e-5, rtol=0)
    # and the chunk really is what runs: count the forward passes
    calls = []
    real = type(model).forward
    monkeypatch.setattr(type(model), "forward",
                        lambda self, o, v, *context: calls.append(len(o)) or real(self, o, v, *context))
    monkeypatch.setattr(infer, "CPU_CHUNK", 64)
    solve(model, obs, vis, fps=60.0)  # one thread (the fixture): 64 frames a pass
    assert calls == [64, 64, 64, 64, 44]
    calls.clear()
    one_thread = solve(model, obs, vis, fps=60.0)
    calls.clear()
    torch.set_num_threads(2)
    try:
        two = solve(model, obs, vis, fps=60.0)  # 64-frame chunks, two side by side
        assert torch.get_num_threads() == 2  # torch's thread count is restored
    finally:
        torch.set_num_threads(1)
    assert sorted(calls) == [44, 64, 64, 64, 64]
    for a, b in zip(two, one_thread):  # each chunk is a one-thread pass: bit for bit
        np.testing.assert_array_equal(a, b)
    calls.clear()
    three = solve(model, obs, vis, workers=3, fps=60.0)
    assert sorted(calls) == [44, 64, 64, 64, 64]
    for a, b in zip(three, one_thread):
        np.testing.assert_array_equal(a, b)
    calls.clear()
    solve(model, obs, vis, batch_size=32, fps=60.0)  # a smaller batch is never enlarged
    assert max(calls) == 32


@pytest.mark.skipif(not DEFAULT_MODEL.exists(), reason="no packaged model")
def test_a_failing_chunk_restores_threads_and_mode(monkeypatch):
    model, _ = load_checkpoint(DEFAULT_MODEL)
    obs, vis = _inputs(model, 300)
    model.train()

    def boom(self, o, v, *context):
        raise RuntimeError("boom")

    monkeypatch.setattr(type(model), "forward", boom)
    torch.set_num_threads(2)
    try:
        with pytest.raises(RuntimeError, match="boom"):
            solve(model, obs, vis, fps=60.0)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)
    assert model.training


@pytest.mark.skipif(not DEFAULT_MODEL.exists(), reason="no packaged model")
def test_bf16_blocks_run_in_bf16_close_to_fp32_and_leave_the_model_as_it_was():
    model, _ = load_checkpoint(DEFAULT_MODEL)
    obs, vis = _inputs(model, 64)
    ref = solve(model, obs, vis, fps=60.0)
    seen = []  # the dtype the first block's attention input projection computes in
    hook = model.pos_net.blocks[0].qkv.register_forward_hook(lambda mod, inp, out: seen.append(out.dtype))
    bf = solve(model, obs, vis, precision="bf16", fps=60.0)
    assert seen and set(seen) == {torch.bfloat16}  # the blocks ran in bf16 ...
    assert all(a.dtype == np.float32 for a in bf)  # ... and the outputs are float32 as always
    assert model.pos_net.compute_dtype is None  # restored
    seen.clear()
    again = solve(model, obs, vis, fps=60.0)  # the next call is fp32 again, bit for bit
    assert set(seen) == {torch.float32}
    hook.remove()
    for a, b in zip(again, ref):
        np.testing.assert_array_equal(a, b)
    # bf16 rounds the blocks' numbers (8-bit mantissa): close to fp32, not equal
    dj = np.linalg.norm(bf[0] - ref[0], axis=-1)
    assert 0 < dj.mean() < 0.01  # metres


def test_precision_choice():
    cpu = torch.device("cpu")
    assert infer.resolve_precision("fp32", cpu) == "fp32" and infer.resolve_precision("bf16", cpu) == "bf16"
    assert infer.resolve_precision("auto", cpu) == ("bf16" if infer.native_bf16() else "fp32")
    with pytest.raises(ValueError, match="precision must be one of fp32, bf16, auto"):
        infer.resolve_precision("fp8", cpu)
