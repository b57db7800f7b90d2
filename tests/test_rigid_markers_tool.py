"""benchmarks/rigid_markers.py: the analysis tool that generates a set whose markers ride their layout bones
rigidly. Its markers keep one offset in their bone's ground-truth frame; the same generation without it does not."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _generate(out: Path, *tool_args: str) -> None:
    args = ["--motions", "builtin:squat", "--fps", "30", "--window", "60", "--seed", "4", "--out", str(out), "-q"]
    cmd = [sys.executable, str(REPO / "benchmarks" / "rigid_markers.py"), *tool_args, "--", *args] if tool_args \
        else [sys.executable, "-m", "cli.occlu_cli", "generate", *args]
    subprocess.run(cmd, check=True, cwd=REPO, capture_output=True, timeout=600)


def _spread(path: Path, marker: str, bone: str) -> float:
    """Largest distance (m) of ``marker`` from its mean offset in ``bone``'s ground-truth frame, first sequence."""
    with h5py.File(path) as h:
        names = [str(n) for n in h.attrs["marker_names"]]
        joints = [str(n) for n in h.attrs["joint_names"]]
        s, n = int(h["sequences/start"][0]), int(h["sequences/length"][0])
        i, j = names.index(marker), joints.index(bone)
        m, p, r = h["markers"][s:s + n, i], h["joints"][s:s + n, j], h["joint_rotations"][s:s + n, j]
    off = np.einsum("tji,tj->ti", r.astype(np.float64), (m - p).astype(np.float64))
    return float(np.linalg.norm(off - off.mean(axis=0), axis=-1).max())


def test_rigid_markers_ride_their_bone(tmp_path):
    skin, rigid, some = tmp_path / "skin.h5", tmp_path / "rigid.h5", tmp_path / "some.h5"
    _generate(skin)
    _generate(rigid, "--markers", "all")
    _generate(some, "--markers", "LFWT")
    assert _spread(skin, "LFWT", "Hips") > 2e-3            # the body model's skin slides over a squat
    assert _spread(rigid, "LFWT", "Hips") < 1e-5 and _spread(rigid, "STRN", "Spine1") < 1e-5
    assert _spread(some, "LFWT", "Hips") < 1e-5 and _spread(some, "STRN", "Spine1") > 1e-3
