import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

import solver_synth
from occlu.core.errors import InputError
from solver.data import Augment, FrameStream, read_info, split_sequences


@pytest.fixture()
def h5(tmp_path):
    path = tmp_path / "d.h5"
    arrays = solver_synth.write_h5(path, n_seq=6, frames=50, seed=1)
    return path, arrays


def test_read_info_group_sequences(h5):
    path, arrays = h5
    info = read_info(path)
    assert info.n_frames == 300 and info.n_sequences == 6
    assert info.marker_names == sorted(solver_synth.MARKERS) and info.joint_names == solver_synth.JOINTS
    assert list(info.joint_parents) == solver_synth.PARENTS
    assert list(info.sequences["source"]) == [f"take{i // 2}" for i in range(6)]
    assert info.ranges([2]) == [(100, 150)]


def test_read_info_compound_sequences_and_errors(h5, tmp_path):
    path, _ = h5
    with h5py.File(path, "a") as f:
        del f["sequences"]
        dt = np.dtype([("start", "i8"), ("length", "i8"), ("name", h5py.string_dtype()), ("fps", "f8")])
        f["sequences"] = np.array([(0, 120, "a", 60.0), (120, 180, "b", 60.0)], dtype=dt)
    info = read_info(path)
    assert info.ranges() == [(0, 120), (120, 300)] and list(info.sequences["name"]) == ["a", "b"]
    with h5py.File(path, "a") as f:
        f.attrs["units"] = "mm"
    with pytest.raises(InputError, match="units"):
        read_info(path)
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as f:
        f["markers"] = np.zeros((3, 2, 3), np.float32)
    with pytest.raises(InputError, match=r"observed: dataset missing \(see docs/generate.md"):
        read_info(bad)


def test_split_is_by_source_group(h5):
    info = read_info(h5[0])
    train, val = split_sequences(info, 0.3, seed=0)
    assert val and train and not set(train) & set(val)
    src = info.sequences["source"]
    assert not {src[i] for i in train} & {src[i] for i in val}  # never the same take on both sides
    assert split_sequences(info, 0.3, seed=0) == (train, val)


@pytest.mark.parametrize("workers", [0, 2])
def test_stream_covers_every_frame_once(h5, workers):
    path, arrays = h5
    info = read_info(path)
    ranges = info.ranges([0, 2, 5])
    stream = FrameStream(path, ranges, batch_size=32, shuffle=True, seed=3, block=16)
    got = []
    for batch in DataLoader(stream, batch_size=None, num_workers=workers):
        assert batch["observed"].dtype == torch.float32 and batch["visible"].dtype == torch.bool
        got.append(batch["joints"].numpy())
    got = np.concatenate(got)
    want = np.concatenate([arrays["joints"][a:b] for a, b in ranges])
    assert len(got) == len(want)
    key = lambda x: np.lexsort(x.reshape(len(x), -1).T)  # noqa: E731 - compare as multisets of frames
    assert np.array_equal(got[key(got)], want[key(want)])
    first = next(iter(stream))["joints"].numpy()
    assert not np.array_equal(first, want[:32])  # shuffled


def test_augment_rotation_occlusion_shift():
    rng = np.random.default_rng(0)
    mk, p, g = solver_synth.sequence(200, rng)
    m = mk.shape[1]
    batch = {"markers": mk.astype(np.float32), "observed": mk.astype(np.float32).copy(),
             "visible": np.ones((200, m), bool), "shifted": np.zeros((200, m), bool),
             "joints": p.astype(np.float32), "joint_rotations": g.astype(np.float32)}
    out = Augment(occlusion_sigma=0.2, shift_sigma=0.1, shift_beta=0.1)(batch, np.random.default_rng(1))
    # rigid rotation about Z: heights and pairwise distances kept
    assert np.allclose(out["markers"][..., 2], batch["markers"][..., 2], atol=1e-5)
    d0 = np.linalg.norm(batch["joints"][:, 1] - batch["joints"][:, 3], axis=-1)
    d1 = np.linalg.norm(out["joints"][:, 1] - out["joints"][:, 3], axis=-1)
    assert np.allclose(d0, d1, atol=1e-5)
    # rotations moved consistently with positions: bone offset in the parent's frame is unchanged
    off0 = np.einsum("tji,tj->ti", batch["joint_rotations"][:, 2], batch["joints"][:, 3] - batch["joints"][:, 2])
    off1 = np.einsum("tji,tj->ti", out["joint_rotations"][:, 2], out["joints"][:, 3] - out["joints"][:, 2])
    assert np.allclose(off0, off1, atol=1e-5)
    vis = out["visible"]
    assert (~vis).any() and out["shifted"].any() and not (out["shifted"] & ~vis).any()
    assert np.isnan(out["observed"][~vis]).all() and np.isfinite(out["observed"][vis]).all()
    assert (vis.sum(1) >= 4).all()
    moved = np.linalg.norm(out["observed"] - out["markers"], axis=-1)
    assert (moved[out["shifted"]] > 0).all() and np.allclose(moved[vis & ~out["shifted"]], 0, atol=1e-5)
    again = Augment(occlusion_sigma=0.2, shift_sigma=0.1, shift_beta=0.1)(batch, np.random.default_rng(1))
    assert np.array_equal(again["visible"], vis)  # same seed, same draw
