"""It installs as users install it: build the wheel, install it (not editable) into a fresh venv, and run the main job
and `mocap-solve` from there, in a folder outside the source tree.

The fresh venv gets the wheel only; its third-party dependencies (numpy, numba, torch, ...) come from the test's own
environment through a ``.pth`` path entry, so the test needs no network and no second torch. That path entry adds the
dependencies' folder to ``sys.path`` without running its ``.pth`` files, so the source tree's editable install is not
visible there: every module and asset must come from the wheel.
"""
from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(cmd, cwd, env=None, timeout=600):
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{cmd}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    root = tmp_path_factory.mktemp("install")
    wheels = root / "wheels"
    try:
        import setuptools  # noqa: F401  (the build backend; --no-build-isolation uses this environment's)
    except ImportError:
        pytest.skip("setuptools is not installed in the test environment: cannot build the wheel offline")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", wheels, REPO], root)
    wheel = next(wheels.glob("cmu_occlu-*.whl"))
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", venv], root)
    bin_dir = venv / ("Scripts" if os.name == "nt" else "bin")
    py = bin_dir / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], root).stdout.strip())
    (site / "_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([py, "-m", "pip", "install", "--no-deps", "--no-index", "-q", wheel], root)
    work = root / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = str(bin_dir) + os.pathsep + env.get("PATH", "")
    return bin_dir, work, env, site


def test_modules_and_assets_come_from_the_wheel(installed):
    bin_dir, work, env, site = installed
    r = _run([bin_dir / "python", "-c",
              "import occlu, solver, cli, camera_layouts; print(occlu.__file__); print(solver.__file__)"], work, env)
    for line in r.stdout.split():
        assert Path(line).resolve().is_relative_to(site.resolve()), line
    for rel in ("occlu/assets/marker_layouts/production56.yaml", "occlu/assets/anny_bank.npz",
                "camera_layouts/rig8.yaml", "solver/default_model.pt", "occlu/assets/reference_stats/sfu.json"):
        assert (site / rel).is_file(), rel


def test_main_job_and_mocap_solve_from_the_installed_wheel(installed):
    bin_dir, work, env, _ = installed
    r = _run([bin_dir / "cmu-occlu", "generate", "--out", "d.h5", "--quiet"], work, env)
    assert (work / "d.h5").is_file(), r.stdout
    _run([bin_dir / "cmu-occlu", "export", "d.h5", "--format", "c3d", "--sequence", "walk", "--out", "c3d"], work, env)
    r = _run([bin_dir / "mocap-solve", "c3d/walk.c3d", "walk.bvh", "--quiet"], work, env)
    assert (work / "walk.bvh").read_text().startswith("HIERARCHY")
    assert "gaps filled" in r.stdout
