"""Resume under a hard kill: `cmu-occlu generate` SIGKILLed mid-run (no cleanup code runs), then `--resume` gives
the same bytes as a clean run."""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ARGS = ["generate", "--layout", "rig8", "--fps", "30", "--seed", "3", "--quiet"]


def _cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-c", "from cli.occlu_cli import main; main()", *ARGS, "--out", str(out), *extra]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _finished_parts(out: Path) -> list[Path]:
    """Complete part files of ``out``'s resume folder (temporary names start with a dot)."""
    found = []
    for d in out.parent.glob(out.name + ".parts-*"):
        found += [p for p in d.iterdir() if p.is_file() and not p.name.startswith(".")]
    return found


@pytest.mark.skipif(os.name != "posix", reason="SIGKILL is POSIX")
def test_sigkill_then_resume_gives_the_bytes_of_a_clean_run(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    clean = tmp_path / "clean.h5"
    subprocess.run(_cmd(clean), cwd=tmp_path, env=env, check=True, timeout=600, capture_output=True)

    out = tmp_path / "killed.h5"
    proc = subprocess.Popen(_cmd(out), cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not _finished_parts(out) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.fail("generate finished before it could be killed: the test's workload is too small")
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists(), "a killed run must not leave the final file"
    done = len(_finished_parts(out))
    assert done >= 1

    r = subprocess.run(_cmd(out, "--resume"), cwd=tmp_path, env=env, timeout=600, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert _sha(out) == _sha(clean)
    assert not list(tmp_path.glob("killed.h5.parts-*")), "the resume folder is removed after a successful merge"
