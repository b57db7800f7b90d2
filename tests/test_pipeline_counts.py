"""Planning reads the frame count of a cached motion from its cache entry's array header (issue 13): the count
of the motion that loading gives, nothing for what is not cached, and a two-worker run over cached takes writes
the bytes of an uncached one."""
from __future__ import annotations

import hashlib

import pytest

from occlu.motion import cache
from occlu.pipeline.generate import GenerateConfig, _cached_count, generate
from occlu.pipeline.plan import load_source


def test_the_cached_count_is_the_loaded_motions(bvh_takes, tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "c"))
    src = str(bvh_takes / "walk.bvh")
    assert cache.cached_frame_count(src, 30.0) is None  # not read yet
    n = load_source(src, 30.0).num_frames
    assert cache.cached_frame_count(src, 30.0) == n == _cached_count(src, 30.0)
    assert cache.cached_frame_count(src, 60.0) is None  # another frame rate is another entry
    assert _cached_count("builtin:walk", 30.0) is None
    monkeypatch.setenv(cache.ENV_DIR, "off")
    assert cache.cached_frame_count(src, 30.0) is None


def test_two_workers_over_cached_takes_give_the_uncached_bytes(bvh_takes, tmp_path, monkeypatch):
    cfg = dict(layouts=["rig8"], motions=[str(bvh_takes)], fps=20, window=40, seed=5)
    monkeypatch.setenv(cache.ENV_DIR, "off")
    generate(GenerateConfig(**cfg), tmp_path / "off.h5", workers=2, quiet=True)
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "c"))
    for src in bvh_takes.iterdir():
        load_source(str(src), 20.0)  # every take in the cache: planning counts from the headers
    generate(GenerateConfig(**cfg), tmp_path / "on.h5", workers=2, quiet=True)
    digest = [hashlib.sha256((tmp_path / f).read_bytes()).hexdigest() for f in ("off.h5", "on.h5")]
    assert digest[0] == digest[1]


def test_workers_see_the_callers_cache_setting_not_the_fork_servers(bvh_takes, tmp_path, monkeypatch):
    """The fork server keeps the environment it started with; each run's workers get the caller's current one."""
    cfg = dict(layouts=["rig8"], motions=[str(bvh_takes / "walk.bvh")], fps=20, window=40, seed=5)
    monkeypatch.setenv(cache.ENV_DIR, "off")
    generate(GenerateConfig(**cfg), tmp_path / "a.h5", workers=2, quiet=True)  # starts the server (if not yet)
    folder = tmp_path / "later"
    monkeypatch.setenv(cache.ENV_DIR, str(folder))
    generate(GenerateConfig(**cfg), tmp_path / "b.h5", workers=2, quiet=True)
    assert list(folder.glob("*.npz")), "the workers wrote the take into the cache folder set after the first run"
