"""Untrusted files (docs/conventions.md): opening a file never runs code from it."""
from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import pytest
import torch

from occlu.core.errors import InputError
from solver.checkpoint import read_checkpoint


class _Payload:
    """Unpickling this calls ``open(marker, "w")``: a file appearing proves the pickle ran code."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_checkpoint_carrying_a_pickled_callable_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "mocap-solve", "version": 1, "payload": _Payload(str(marker))}, evil)
    assert zipfile.is_zipfile(evil)
    with pytest.raises(InputError, match="not a mocap-solve checkpoint"):
        read_checkpoint(evil)
    assert not marker.exists()
    # the same payload does run through a plain unpickler: the test's payload is real
    with open(tmp_path / "plain.pkl", "wb") as fh:
        pickle.dump(_Payload(str(marker)), fh)
    with open(tmp_path / "plain.pkl", "rb") as fh:
        pickle.load(fh).close()
    assert marker.exists()
    os.unlink(marker)


def test_a_model_pickle_naming_a_callable_runs_nothing_and_is_refused(tmp_path):
    from occlu.body.smpl import load_smpl_model

    marker = tmp_path / "pwned"
    evil = tmp_path / "model.pkl"
    with open(evil, "wb") as fh:
        pickle.dump({"v_template": _Payload(str(marker))}, fh, protocol=2)
    with pytest.raises(InputError, match=r"pickle: refuses to load builtins\.open|io\.open"):
        load_smpl_model(evil)
    assert not marker.exists()


def test_convert_smpl_pickle_to_a_plain_npz(tmp_path):
    import numpy as np
    from click.testing import CliRunner

    import smpl_synth
    from cli import occlu_cli
    from occlu.body.smpl import load_smpl_model

    model = smpl_synth.make_model(seed=1)
    pkl = smpl_synth.write_chumpy_pkl(tmp_path / "basicModel_neutral.pkl", model)
    out = tmp_path / "model.npz"
    r = CliRunner().invoke(occlu_cli.main, ["convert-smpl", str(pkl), str(out)])
    assert r.exit_code == 0, r.output
    with np.load(out, allow_pickle=False) as z:   # nothing pickled inside
        assert set(z.files) == {"v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f"}
    a, b = load_smpl_model(pkl), load_smpl_model(out)
    for k in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "parents", "f"):
        np.testing.assert_array_equal(a[k], b[k])
    r = CliRunner().invoke(occlu_cli.main, ["convert-smpl", str(pkl), str(out)])
    assert r.exit_code == 2 and "--force" in r.output


def test_a_tiny_hdf5_declaring_400_million_frames_is_refused_before_allocation(tmp_path):
    import h5py
    import numpy as np
    from click.testing import CliRunner

    import solver_synth
    from cli import solve_cli
    from occlu.formats.hdf5 import open_dataset

    good = tmp_path / "good.h5"
    solver_synth.write_h5(good, n_seq=1, frames=10)
    bomb = tmp_path / "bomb.h5"
    with h5py.File(good) as src, h5py.File(bomb, "w") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        n = 400_000_000
        for name in src:
            if isinstance(src[name], h5py.Dataset):
                d = src[name]
                dst.create_dataset(name, shape=(n,) + d.shape[1:], dtype=d.dtype, chunks=(1024,) + d.shape[1:],
                                   compression="gzip")          # declared, never written
            else:
                src.copy(name, dst)
        if "sequences" in dst:
            del dst["sequences/length"]
            dst["sequences"].create_dataset("length", data=np.array([n]))
    assert bomb.stat().st_size < 100_000
    r = CliRunner().invoke(solve_cli.main, ["eval", str(bomb), "--quiet"])
    assert r.exit_code == 2 and "declares 400000000 frames but stores only 0" in r.output, r.output
    with pytest.raises(InputError, match="declares 400000000 frames"):
        open_dataset(bomb)


def test_sequence_names_from_the_file_never_leave_the_output_folder(tmp_path):
    import h5py
    from click.testing import CliRunner

    from cli import occlu_cli
    from occlu.pipeline.generate import GenerateConfig, generate

    data = tmp_path / "d.h5"
    generate(GenerateConfig(layouts=["rig8"], motions=["builtin:walk", "builtin:squat"], fps=30, window=30, seed=2),
             data, quiet=True)
    with h5py.File(data, "r+") as f:
        names = f["sequences/name"]
        evil = ["../../escaped", "/tmp/absolute_escape"] + [f"s{i}" for i in range(2, len(names))]
        names[...] = evil[: len(names)]
    out = tmp_path / "out" / "inner"
    out.mkdir(parents=True)
    for fmt in ("c3d", "openmocap-npz"):
        r = CliRunner().invoke(occlu_cli.main, ["export", str(data), "--format", fmt, "--out", str(out), "--force"])
        assert r.exit_code == 0, r.output
    written = [p for p in tmp_path.rglob("*") if p.is_file() and p.suffix in (".c3d", ".npz")]
    assert written and all(p.parent == out for p in written), written
    assert not (tmp_path / "escaped.c3d").exists() and not list(Path("/tmp").glob("absolute_escape*"))
