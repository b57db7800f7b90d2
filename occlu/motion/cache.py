"""A disk cache of parsed motions, keyed by the file's content and the settings that shape the result.

Parsing a BVH file (text → numbers → scipy Euler rotations) is the most expensive read in a generation run: about
15 % of a one-worker run over the CMU takes, and with several workers every file is parsed twice (once to count
its frames for the plan, once by the job). :func:`load_cached` stores the finished :class:`~occlu.core.skeleton.Motion`
(after ``--fps`` resampling) as an uncompressed ``.npz`` and serves it again to any process or later run:

* **key**: SHA-1 of the file's bytes, the target frame rate and a digest of the source code of everything that
  shapes a parsed motion (the readers, :mod:`occlu.motion.ops`, :mod:`occlu.core.skeleton`), so an edited parser
  never meets entries it did not write. The file's name and path are not in the key; ``name`` and ``source``
  are set from the path being read, as the parser would;
* **exact**: float64 arrays round-trip bit for bit and ``meta`` as JSON (a motion whose ``meta`` would not
  round-trip exactly is not cached), so a cached run writes the bytes an uncached one does (tested);
* **which files**: BVH (``.bvh``, ``.bvh.gz``) only — an AMC take depends on its ASF and AMASS files on more
  than their bytes;
* **where**: ``$CMU_OCCLU_MOTION_CACHE`` (a folder, or ``off``), else ``$XDG_CACHE_HOME/cmu-occlu/motions`` or
  ``~/.cache/cmu-occlu/motions``; bounded by ``$CMU_OCCLU_MOTION_CACHE_MB`` (default 2048): past that the entries
  used longest ago are removed. Entries are written atomically, so processes can share the folder; an unreadable
  entry is ignored and rewritten.
"""
from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

ENV_DIR = "CMU_OCCLU_MOTION_CACHE"
ENV_MB = "CMU_OCCLU_MOTION_CACHE_MB"
DEFAULT_MB = 2048
FORMAT = 1
CACHED_SUFFIXES = (".bvh", ".bvh.gz")
#: modules whose code shapes a parsed, resampled motion (their source text is part of every key)
CODE = ("occlu.formats.bvh", "occlu.formats.text", "occlu.formats", "occlu.motion.ops", "occlu.core.skeleton",
        "occlu.core.units")


def cache_dir() -> Path | None:
    """The cache folder, or None when caching is off."""
    env = os.environ.get(ENV_DIR, "").strip()
    if env.lower() in ("off", "0", "none", "false"):
        return None
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "cmu-occlu" / "motions"


@lru_cache(maxsize=1)
def code_digest() -> str:
    import importlib.util

    h = hashlib.sha1(f"format {FORMAT}".encode())
    for name in CODE:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.origin and os.path.isfile(spec.origin):
            h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()[:16]


def cacheable(path: str | os.PathLike) -> bool:
    return str(path).lower().endswith(CACHED_SUFFIXES)


def entry_key(data: bytes, fps: float | None) -> str:
    h = hashlib.sha1(data)
    h.update(f"|fps={fps!r}|code={code_digest()}".encode())
    return h.hexdigest()


def load_cached(path: str | os.PathLike, fps: float | None, parse):
    """The motion of ``path`` resampled to ``fps``: from the cache, or ``parse()`` (which reads and resamples it)
    stored in the cache. Without a cache folder, or for a file type not cached, simply ``parse()``."""
    folder = cache_dir()
    if folder is None or not cacheable(path):
        return parse()
    try:
        data = Path(path).read_bytes()
    except OSError:
        return parse()  # the parser reports it
    entry = folder / f"{entry_key(data, fps)}.npz"
    motion = _read(entry)
    if motion is None:
        motion = parse()
        _write(entry, motion)
    motion.name, motion.source = _name_and_source(path, motion)
    return motion


def cached_frame_count(path: str | os.PathLike, fps: float | None) -> int | None:
    """The frame count of ``path``'s cached motion at ``fps``, read from the entry's array header alone (no
    motion is loaded); None when it is not in the cache (or caching is off, or the entry is unreadable)."""
    import zipfile

    folder = cache_dir()
    if folder is None or not cacheable(path):
        return None
    try:
        entry = folder / f"{entry_key(Path(path).read_bytes(), fps)}.npz"
        with zipfile.ZipFile(entry) as z, z.open("rotations.npy") as fh:
            version = np.lib.format.read_magic(fh)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                np.lib.format.read_array_header_2_0
            shape = read_header(fh)[0]
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return None
    return int(shape[0]) if len(shape) == 4 else None


def _name_and_source(path, motion) -> tuple[str, str]:
    from occlu.formats.text import file_stem

    return file_stem(path), str(path)


def _read(entry: Path):
    from occlu.core.skeleton import Motion, Skeleton

    try:
        with np.load(entry, allow_pickle=False) as z:
            head = json.loads(str(z["head"]))
            ends = {int(k): z[f"end_{k}"] for k in head["end_sites"]}
            sk = Skeleton(head["names"], z["parents"], z["offsets"],
                          z["rest_rotations"] if "rest_rotations" in z.files else None, ends)
            lt = z["local_translations"] if "local_translations" in z.files else None
            motion = Motion(sk, z["rotations"], z["root_translation"], float(head["fps"]), lt, meta=head["meta"])
        os.utime(entry)  # used: the last to be evicted
        return motion
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write(entry: Path, motion) -> None:
    from occlu.core.atomic import atomic_path

    try:
        meta = json.loads(json.dumps(motion.meta))
        if meta != motion.meta:
            return
    except (TypeError, ValueError):
        return
    sk = motion.skeleton
    head = {"names": list(sk.names), "fps": float(motion.fps), "meta": meta,
            "end_sites": [int(k) for k in sk.end_sites]}
    arrays = {"parents": sk.parents, "offsets": sk.offsets, "rotations": motion.rotations,
              "root_translation": motion.root_translation,
              **{f"end_{k}": np.asarray(v, np.float64) for k, v in sk.end_sites.items()}}
    if sk.rest_rotations is not None:
        arrays["rest_rotations"] = sk.rest_rotations
    if motion.local_translations is not None:
        arrays["local_translations"] = motion.local_translations
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(entry, ".tmp") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, head=np.array(json.dumps(head)), **arrays)
        _evict(entry.parent)
    except OSError:
        pass  # a read-only or full disk: no cache, same results


def _evict(folder: Path) -> None:
    try:
        limit = float(os.environ.get(ENV_MB, DEFAULT_MB)) * 2 ** 20
    except ValueError:
        limit = DEFAULT_MB * 2 ** 20
    entries = []
    for p in folder.glob("*.npz"):
        try:
            st = p.stat()
        except OSError:
            continue
        entries.append((st.st_mtime, st.st_size, p))
    total = sum(s for _, s, _ in entries)
    for _, size, p in sorted(entries):
        if total <= limit:
            break
        p.unlink(missing_ok=True)
        total -= size
