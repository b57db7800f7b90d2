"""Temporal context (solver.context; `mocap-solve train --context`): offsets, gathering, the model's context layer,
the training stream's context frames, inference and training."""
from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch
from click.testing import CliRunner

import solver_synth

from occlu.core.errors import InputError
from solver.checkpoint import load_checkpoint, make_checkpoint, save_checkpoint
from solver.context import CONTEXT_OBSERVED, CONTEXT_VISIBLE, frame_offsets, gather, parse_seconds
from solver.data import Augment, FrameStream, read_frames, read_info
from solver.infer import solve
from solver.model import OpenMoCapSolver, SolverConfig
from solver.train import TrainConfig, with_context, train
from occlu.formats import hdf5 as schema

CTX = (-0.2, -0.05, 0.05, 0.2)


def test_offsets_parse_and_round():
    assert parse_seconds("0.2,0.05") == CTX
    assert frame_offsets(CTX, 60) == (-12, -3, 3, 12)
    assert frame_offsets(CTX, 120) == (-24, -6, 6, 24)
    for bad in ("", "0", "-0.1", "a", "0.1,0.1", "inf"):
        with pytest.raises(ValueError):
            parse_seconds(bad)
    with pytest.raises(ValueError, match="fall on the frames"):
        frame_offsets(CTX, 10)  # 0.05 s rounds to the frame itself
    with pytest.raises(ValueError, match="frame rate"):
        frame_offsets(CTX, None)
    with pytest.raises(ValueError):
        SolverConfig(context=(0.0, 0.1))


def test_gather_marks_edges_and_unseen_missing():
    t, m = 10, 3
    obs = np.arange(t * m * 3, dtype=np.float32).reshape(t, m, 3)
    vis = np.ones((t, m), bool)
    vis[5, 1] = False
    co, cv = gather(obs, vis, np.array([0, 3, 9]), (-2, 2))
    assert co.shape == (3, 2, m, 3) and cv.shape == (3, 2, m)
    assert not cv[0, 0].any() and np.isnan(co[0, 0]).all()  # frame -2 is outside
    np.testing.assert_array_equal(co[0, 1], obs[2])
    np.testing.assert_array_equal(cv[1, 1], [True, False, True])  # frame 5, marker 1 unseen
    assert np.isnan(co[1, 1, 1]).all()
    np.testing.assert_array_equal(co[1, 0], obs[1])
    assert not cv[2, 1].any()  # frame 11 is outside
    # a window [lo, hi) of a longer array: its edges are the sequence's
    co, cv = gather(obs, vis, np.array([4]), (-2, 2), lo=3, hi=6)
    assert not cv[0].any()


def _model(context=CTX, seed=0):
    torch.manual_seed(seed)
    names = sorted(solver_synth.MARKERS)
    from solver.model import reference_indices

    ref = reference_indices(names)
    return OpenMoCapSolver(SolverConfig(context=context), len(names), len(solver_synth.JOINTS), ref,
                           torch.randn(len(ref), 3) * 0.1, 0.5).eval()


def test_context_layer_starts_as_the_per_frame_model():
    torch.manual_seed(1)
    base = _model(context=())
    with_ctx = with_context(base, CTX, "base.pt")
    assert with_ctx.config.context == CTX
    obs = torch.randn(6, base.n_markers, 3) * 0.3
    vis = torch.rand(6, base.n_markers) > 0.3
    co = torch.randn(6, 4, base.n_markers, 3) * 0.3
    cv = torch.rand(6, 4, base.n_markers) > 0.3
    a = base(obs, vis)
    b = with_ctx(obs, vis, co, cv)
    for key in ("markers", "joints", "rotations"):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    with torch.no_grad():
        with_ctx.context_in.weight.normal_()
    c = with_ctx(obs, vis, co, cv)
    assert (c["joints"] - a["joints"]).abs().max() > 1e-3
    # dropping the layer again gives the per-frame model back
    from solver.model import with_offsets

    back = with_offsets(with_ctx, ())
    assert back.config.context == () and not hasattr(back, "context_in")
    torch.testing.assert_close(back(obs, vis)["joints"], a["joints"], rtol=0, atol=0)
    # no context given = every context sample missing
    none = with_ctx(obs, vis)
    missing = with_ctx(obs, vis, torch.full_like(co, float("nan")), torch.zeros_like(cv))
    torch.testing.assert_close(none["joints"], missing["joints"], rtol=0, atol=0)
    # a sample flagged unseen carries no value into the network
    junk = co.clone()
    junk[~cv] = 1e3
    torch.testing.assert_close(with_ctx(obs, vis, junk, cv)["joints"], c["joints"], rtol=0, atol=0)
    other = _model(context=(-0.1, 0.1))
    with pytest.raises(InputError, match="context"):
        with_context(other, CTX, "other.pt")


def test_stream_context_is_the_neighbouring_frames(tmp_path):
    path = tmp_path / "d.h5"
    solver_synth.write_h5(path, n_seq=3, frames=40, seed=2)
    info = read_info(path)
    steps = (-5, -1, 2)
    stream = FrameStream(path, info.ranges(), batch_size=1000, shuffle=False, context=steps)
    batch = next(iter(stream))
    with schema.open_file(str(path)) as f:
        raw = read_frames(f, 0, info.n_frames)
    co, cv = batch[CONTEXT_OBSERVED].numpy(), batch[CONTEXT_VISIBLE].numpy()
    assert co.shape == (120, 3, len(info.marker_names), 3)
    for i in range(120):
        seq_start = (i // 40) * 40
        for k, s in enumerate(steps):
            j = i + s
            if not seq_start <= j < seq_start + 40:  # never across a sequence boundary
                assert not cv[i, k].any()
                continue
            np.testing.assert_array_equal(cv[i, k], raw["visible"][j])
            np.testing.assert_array_equal(co[i, k][cv[i, k]], raw["observed"][j][raw["visible"][j]])
            assert np.isnan(co[i, k][~cv[i, k]]).all()
    np.testing.assert_array_equal(batch["observed"].numpy(), raw["observed"])
    # shuffled and augmented, the frames are the ones a per-frame stream gives, turned by the same rotations (one
    # draw per frame and its context); only the per-frame occlusion and shift draws differ
    kw = dict(batch_size=32, seed=3, augment=Augment())
    plain = next(iter(FrameStream(path, info.ranges(), **kw)))
    ctx = next(iter(FrameStream(path, info.ranges(), context=steps, **kw)))
    np.testing.assert_array_equal(plain["markers"].numpy(), ctx["markers"].numpy())
    np.testing.assert_array_equal(plain["joint_rotations"].numpy(), ctx["joint_rotations"].numpy())
    assert set(ctx) - set(plain) == {CONTEXT_OBSERVED, CONTEXT_VISIBLE}


def test_frame_and_context_share_rotation_and_mirroring(tmp_path):
    path = tmp_path / "d.h5"
    solver_synth.write_h5(path, n_seq=2, frames=60, seed=4, occlusion=0.0, shift=0.0)
    info = read_info(path)
    steps = (-3, 3)
    aug = Augment(rotate_z=True, occlusion_sigma=0.0, shift_sigma=0.0)
    batch = next(iter(FrameStream(path, info.ranges(), batch_size=64, seed=5, augment=aug, context=steps)))
    raw = next(iter(FrameStream(path, info.ranges(), batch_size=64, seed=5, context=steps)))
    # the same frames in the same order (the shuffle does not depend on the augmentation)
    mk, mk0 = batch["markers"].numpy().astype(np.float64), raw["markers"].numpy().astype(np.float64)
    co, co0 = batch[CONTEXT_OBSERVED].numpy(), raw[CONTEXT_OBSERVED].numpy()
    np.testing.assert_array_equal(batch[CONTEXT_VISIBLE].numpy(), raw[CONTEXT_VISIBLE].numpy())
    angles = []
    for i in range(64):
        # the frame's rotation about z, from its markers; its context frames must be turned by the same one
        a = np.arctan2(mk[i, :, 1], mk[i, :, 0]) - np.arctan2(mk0[i, :, 1], mk0[i, :, 0])
        ang = float(np.angle(np.exp(1j * a).mean()))
        c, s = np.cos(ang), np.sin(ang)
        rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        np.testing.assert_allclose(mk[i], mk0[i] @ rz.T, atol=1e-4)
        seen = batch[CONTEXT_VISIBLE].numpy()[i]
        np.testing.assert_allclose(co[i][seen], co0[i][seen] @ rz.T, atol=1e-4)
        angles.append(ang)
    assert np.std(angles) > 0.5  # the rotations differ between frames


def test_mirror_groups_flip_together():
    from solver.augment import Mirror

    m, j = 4, 3
    mirror = Mirror(0.5, np.array([1, 0, 2, 3]), np.array([0, 2, 1]), np.diag([-1.0, 1, 1]))
    n, k = 50, 3
    groups = np.concatenate([np.arange(n), np.repeat(np.arange(n), k)])
    b = len(groups)
    rng = np.random.default_rng(0)
    batch = {"markers": rng.normal(size=(b, m, 3)).astype(np.float32), "joints": np.zeros((b, j, 3), np.float32),
             "joint_rotations": np.tile(np.eye(3, dtype=np.float32), (b, j, 1, 1))}
    batch["observed"] = batch["markers"].copy()
    batch["visible"] = np.ones((b, m), bool)
    batch["shifted"] = np.zeros((b, m), bool)
    out = mirror(batch, np.random.default_rng(1), groups)
    flipped = ~np.isclose(out["markers"][:, 2, 0], batch["markers"][:, 2, 0])  # marker 2 is its own counterpart
    assert 10 < flipped[:n].sum() < 40
    np.testing.assert_array_equal(flipped[n:], np.repeat(flipped[:n], k))


def _solver_file(tmp_path, model):
    names = sorted(solver_synth.MARKERS)
    ck = make_checkpoint(model, marker_names=names, joint_names=solver_synth.JOINTS,
                         joint_parents=solver_synth.PARENTS, reference_markers=[names[i] for i in model.ref_idx],
                         rest_offsets=solver_synth.OFFSETS, training={})
    p = tmp_path / "m.pt"
    save_checkpoint(p, ck)
    return p


def test_solve_reads_the_neighbours_and_needs_the_rate(tmp_path):
    model = _model()
    with torch.no_grad():
        model.context_in.weight.normal_(0, 0.5)
    rng = np.random.default_rng(0)
    t = 300
    obs = rng.normal(0, 0.3, (t, model.n_markers, 3)).astype(np.float32)
    vis = rng.random((t, model.n_markers)) > 0.2
    obs[~vis] = np.nan
    with pytest.raises(ValueError, match="frame rate"):
        solve(model, obs, vis)
    j1, r1, m1 = solve(model, obs, vis, fps=60.0, chunk=64, workers=1)
    j2, r2, m2 = solve(model, obs, vis, fps=60.0, chunk=128, workers=2)
    np.testing.assert_array_equal(j1, j2)  # chunks see their neighbours across chunk edges
    steps = frame_offsets(model.config.context, 60.0)
    rows = np.arange(100, 110)
    co, cv = gather(obs, vis, rows, steps)
    with torch.no_grad():
        ref = model(torch.from_numpy(obs[rows]), torch.from_numpy(vis[rows]), torch.from_numpy(co),
                    torch.from_numpy(cv))
    np.testing.assert_allclose(j1[rows], ref["joints"].numpy(), atol=1e-5)
    # at 120 frames/s the same seconds are other frames
    j3, _, _ = solve(model, obs, vis, fps=120.0)
    assert np.abs(j3 - j1).max() > 1e-4
    # a round trip through the checkpoint keeps the offsets
    loaded, ck = load_checkpoint(_solver_file(tmp_path, model))
    assert loaded.config.context == CTX and ck["config"]["context"] == list(CTX)
    np.testing.assert_allclose(solve(loaded, obs, vis, fps=60.0)[0], j1, atol=1e-6)


def test_train_context_from_a_per_frame_model_and_resume(tmp_path):
    data = tmp_path / "d.h5"
    solver_synth.write_h5(data, n_seq=4, frames=80, seed=1)
    base = tmp_path / "base.pt"
    train(TrainConfig(data=str(data), out=str(base), epochs=1, batch_size=64, metrics=False), progress=False)
    out = tmp_path / "ctx.pt"
    cfg = TrainConfig(data=str(data), out=str(out), epochs=2, batch_size=64, init=str(base), metrics=False,
                      model=SolverConfig(context=(-0.1, 0.1)), lr=3e-4)
    res = train(cfg, progress=False)
    assert res["steps"] > 0
    model, ck = load_checkpoint(out)
    assert model.config.context == (-0.1, 0.1)
    assert float(model.context_in.weight.detach().abs().max()) > 0  # it learned something from the neighbours
    first = dict(model.state_dict())
    # resume continues from the saved state with its context
    more = TrainConfig(data=str(data), out=str(out), epochs=3, batch_size=64, resume=True, metrics=False,
                       model=SolverConfig(context=(-0.1, 0.1)), lr=3e-4)
    res2 = train(more, progress=False)
    assert res2["steps"] > res["steps"]
    model2, _ = load_checkpoint(out)
    assert any(not torch.equal(first[k], v) for k, v in model2.state_dict().items())
    # the same seed gives the same weights
    again = tmp_path / "again.pt"
    train(TrainConfig(data=str(data), out=str(again), epochs=2, batch_size=64, init=str(base), metrics=False,
                      model=SolverConfig(context=(-0.1, 0.1)), lr=3e-4), progress=False)
    m3, _ = load_checkpoint(again)
    for k, v in first.items():
        torch.testing.assert_close(m3.state_dict()[k], v, rtol=0, atol=0)


def test_train_context_refuses_mixed_frame_rates(tmp_path):
    data = tmp_path / "d.h5"
    solver_synth.write_h5(data, n_seq=4, frames=40, seed=1)
    with h5py.File(data, "a") as f:
        f["sequences/fps"][0] = 120.0
    cfg = TrainConfig(data=str(data), out=str(tmp_path / "m.pt"), epochs=1, batch_size=32, metrics=False,
                      model=SolverConfig(context=(-0.1, 0.1)))
    with pytest.raises(InputError, match="one frame rate"):
        train(cfg, progress=False)
    assert not (tmp_path / "m.pt").exists()


def test_train_cli_context(tmp_path):
    from cli.solve_cli import main

    data = tmp_path / "d.h5"
    solver_synth.write_h5(data, n_seq=4, frames=40, seed=1)
    r = CliRunner().invoke(main, ["train", str(data), "--out", str(tmp_path / "m.pt"), "--max-steps", "2",
                                  "--batch-size", "32", "--context", "0.05,0.1", "--quiet"])
    assert r.exit_code == 0, r.output
    model, _ = load_checkpoint(tmp_path / "m.pt")
    assert model.config.context == (-0.1, -0.05, 0.05, 0.1)
    r = CliRunner().invoke(main, ["train", str(data), "--out", str(tmp_path / "n.pt"), "--context", "0,x"])
    assert r.exit_code == 2 and "--context" in r.output
    assert not (tmp_path / "n.pt").exists()
