"""Shared fixtures. Real data lives in ../shared/data relative to the repository root (read-only);
tests that need it use the ``shared_data`` fixture and skip with a clear reason when it is absent."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("OCCLU_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not found at {SHARED_DATA} (set OCCLU_SHARED_DATA to run these tests)")
    return SHARED_DATA
