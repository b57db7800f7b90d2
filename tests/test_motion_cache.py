"""The motion cache: parsed BVH takes kept on disk by content and settings give the same motions and files."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from occlu.motion import cache
from occlu.pipeline.generate import GenerateConfig, generate
from occlu.pipeline.plan import load_source


def _same(a, b):
    assert a.name == b.name and a.source == b.source and a.fps == b.fps and a.meta == b.meta
    assert a.skeleton.names == b.skeleton.names
    np.testing.assert_array_equal(a.skeleton.offsets, b.skeleton.offsets)
    assert a.skeleton.end_sites.keys() == b.skeleton.end_sites.keys()
    for k in a.skeleton.end_sites:
        np.testing.assert_array_equal(a.skeleton.end_sites[k], b.skeleton.end_sites[k])
    np.testing.assert_array_equal(a.rotations, b.rotations)
    np.testing.assert_array_equal(a.root_translation, b.root_translation)


def test_a_cached_motion_is_the_parsed_one_and_is_keyed_by_content(bvh_takes, tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "c"))
    src = str(bvh_takes / "walk.bvh")
    fresh = load_source(src, 30.0)
    assert len(list((tmp_path / "c").glob("*.npz"))) == 1
    _same(load_source(src, 30.0), fresh)  # from the cache
    monkeypatch.setenv(cache.ENV_DIR, "off")
    _same(load_source(src, 30.0), fresh)
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "c"))
    load_source(src, None)  # another frame rate: another entry
    assert len(list((tmp_path / "c").glob("*.npz"))) == 2
    copy = tmp_path / "elsewhere.bvh"
    copy.write_bytes(Path(src).read_bytes())
    again = load_source(str(copy), 30.0)  # same bytes: a hit, named after the file read
    assert again.name == "elsewhere" and again.source == str(copy)
    assert len(list((tmp_path / "c").glob("*.npz"))) == 2
    copy.write_text(copy.read_text().replace("Frames:", "Frames: ", 1))  # other bytes: a new entry
    load_source(str(copy), 30.0)
    assert len(list((tmp_path / "c").glob("*.npz"))) == 3


def test_runs_with_a_cold_warm_or_no_cache_write_the_same_file(bvh_takes, tmp_path, monkeypatch):
    cfg = dict(layouts=["rig8"], motions=[str(bvh_takes)], fps=30, window=40, seed=2)
    digests = []
    for mode in ("off", str(tmp_path / "c"), str(tmp_path / "c")):
        monkeypatch.setenv(cache.ENV_DIR, mode)
        out = tmp_path / f"o{len(digests)}.h5"
        generate(GenerateConfig(**cfg), out, quiet=True)
        digests.append(hashlib.sha256(out.read_bytes()).hexdigest())
    assert len(set(digests)) == 1


def test_the_cache_stays_under_its_size_limit(bvh_takes, tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "c"))
    load_source(str(bvh_takes / "walk.bvh"), None)
    one = next((tmp_path / "c").glob("*.npz")).stat().st_size
    monkeypatch.setenv(cache.ENV_MB, str(1.5 * one / 2 ** 20))
    for fps in (10.0, 20.0, 30.0):
        load_source(str(bvh_takes / "walk.bvh"), fps)
    assert sum(p.stat().st_size for p in (tmp_path / "c").glob("*.npz")) <= 1.5 * one
    assert len(list((tmp_path / "c").glob("*.npz"))) >= 1
