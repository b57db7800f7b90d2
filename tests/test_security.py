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


def _trc(labels, rows, n_frames=None, n_markers=None) -> str:
    """A TRC file (OpenSim layout) with the given header counts and data rows (lists of coordinate cells)."""
    head = ["PathFileType\t4\t(X/Y/Z)\tx.trc",
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
            f"60\t60\t{len(rows) if n_frames is None else n_frames}\t{len(labels) if n_markers is None else n_markers}"
            f"\tmm\t60\t1\t{len(rows)}",
            "Frame#\tTime\t" + "\t\t\t".join(labels) + "\t\t",
            "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(labels))), ""]
    body = [f"{t + 1}\t{t / 60:.5f}\t" + "\t".join(cells) for t, cells in enumerate(rows)]
    return "\n".join(head + body) + "\n"


ROW2 = ["100.0", "1000.0", "50.0", "-100.0", "1000.0", "50.0"]  # two markers' coordinates, mm


@pytest.mark.parametrize("case, field, message", [
    ("frames", "NumFrames", "header declares 1000000000 frames, the file holds 3 data rows"),
    ("markers", "NumMarkers", "32000 markers declared, but no data row holds more than 2"),
    ("one wide row", "NumMarkers", "hold fewer than half of the coordinates of the 32000 declared markers"),
])
def test_a_trc_declaring_far_more_than_it_holds_is_a_one_line_error(tmp_path, case, field, message):
    from click.testing import CliRunner

    from cli import occlu_cli
    from occlu.formats import load_capture

    many = [f"M{i}" for i in range(32_000)]
    text = {"frames": _trc(["A", "B"], [ROW2] * 3, n_frames=10 ** 9),
            "markers": _trc(many, [ROW2] * 3),
            "one wide row": _trc(many, [ROW2 * 16_000] + [ROW2] * 200)}[case]
    path = tmp_path / "bad.trc"
    path.write_text(text)
    assert path.stat().st_size < 2_000_000
    with pytest.raises(InputError, match=message) as err:
        load_capture(path)
    assert str(err.value).startswith(f"{path}: {field}: ") and "\n" not in str(err.value)
    out = tmp_path / "s.json"
    r = CliRunner().invoke(occlu_cli.main, ["stats", str(path), "--out", str(out), "-q"])
    assert r.exit_code == 2 and message in r.output and not out.exists(), r.output


def test_a_trc_with_short_rows_still_reads_them_as_gaps(tmp_path):
    from occlu.formats import load_capture

    path = tmp_path / "short.trc"
    path.write_text(_trc(["A", "B"], [ROW2, ROW2[:3], ROW2], n_frames=3))  # the second row ends after marker A
    cap = load_capture(path)
    assert cap.visible.tolist() == [[True, True], [True, False], [True, True]]


def test_an_sfu_header_naming_far_more_markers_than_the_rows_hold_is_a_one_line_error(tmp_path):
    from click.testing import CliRunner

    from cli import occlu_cli
    from occlu.formats import load_capture

    header = "Frames\t" + "\t".join(f"S:M{i} X\tS:M{i} Y\tS:M{i} Z\t" for i in range(32_000))
    rows = [f"{t}\t1.0\t2.0\t3.0\t\t" for t in range(3)]
    path = tmp_path / "bad.txt"
    path.write_text("\n" + header + "\n" + "\n".join(rows) + "\n")
    with pytest.raises(InputError, match=r"bad\.txt: line 3: 6 columns, but the header's 32000 markers need at "
                                         r"least 128000 \(a truncated or forged file\)"):
        load_capture(path)
    out = tmp_path / "s.json"
    r = CliRunner().invoke(occlu_cli.main, ["stats", str(path), "--out", str(out), "-q"])
    assert r.exit_code == 2 and "32000 markers" in r.output and not out.exists(), r.output
