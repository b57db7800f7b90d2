"""Shared fixtures. Real data lives in ../shared/data relative to the repository root (read-only);
tests that need it use the ``shared_data`` fixture and skip with a clear reason when it is absent. The motion cache
(occlu.motion.cache) points at a temporary folder for the whole session."""
from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("OCCLU_SHARED_DATA", REPO.parent / "shared" / "data"))

# the tests (and the processes they start) keep parsed motions in a cache of their own, never the user's
os.environ["CMU_OCCLU_MOTION_CACHE"] = tempfile.mkdtemp(prefix="occlu-test-motion-cache-")
atexit.register(shutil.rmtree, os.environ["CMU_OCCLU_MOTION_CACHE"], True)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not found at {SHARED_DATA} (set OCCLU_SHARED_DATA to run these tests)")
    return SHARED_DATA


@pytest.fixture(scope="module")
def one_torch_thread():
    """torch on one thread for a module's tests (tiny tensors: one thread is faster, and far faster on a shared,
    busy 2-core machine); the previous count is restored after. Use with
    ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def bvh_takes(tmp_path):
    """A folder of two BVH files (the built-in walk and squat) for tests of reading, caching and planning takes."""
    from occlu.formats.bvh import write_bvh
    from occlu.motion.builtin import builtin_motion

    folder = tmp_path / "takes"
    folder.mkdir()
    for name in ("walk", "squat"):
        write_bvh(folder / f"{name}.bvh", builtin_motion(name))
    return folder
