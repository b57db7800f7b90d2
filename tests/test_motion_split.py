"""scripts/motion_split.py: the training / test split of the shared motions by whole takes, per family."""
from __future__ import annotations

import importlib.util
import subprocess
import sys

from conftest import REPO

SCRIPT = REPO / "scripts" / "motion_split.py"


def _module():
    spec = importlib.util.spec_from_file_location("motion_split", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_split_holds_out_whole_takes_and_actors(shared_data):
    parts = _module().split(shared_data)
    train = set(parts["full_train"])
    tests = [p for k in ("cmu_test", "hdm05_test", "daz_test", "amc_test") for p in parts[k]]
    assert all(parts[k] for k in parts) and not train & set(tests)
    assert len(parts["cmu_test"]) == 11 and set(parts["full_train"]) == set(parts["cmu_train"] + parts["extra_train"])
    # HDM05: no test actor in training (file names start HDM_<actor>_)
    actor = lambda p: p.name.split("_")[1]
    hdm_train = {actor(p) for p in parts["extra_train"] if p.name.startswith("HDM_")}
    assert hdm_train == {"bd", "bk", "dg"} and {actor(p) for p in parts["hdm05_test"]} == {"mm", "tr"}
    # both partners of the held-out salsa duet are held out
    assert {p.name for p in parts["daz_test"] if "salsa" in str(p)} == {"15.bvh.gz", "30.bvh.gz"}


def test_missing_folder_is_one_line_and_exit_2(tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "bvh/cmu" in r.stderr
    assert not (tmp_path / "o").exists()
