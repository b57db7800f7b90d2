"""Atomic writing, the one way every output file is written: to a temporary name beside the target with the
permissions a normal new file gets, renamed into place only when complete, removed on failure (Ctrl-C included).
"""
from __future__ import annotations

import gzip
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


def temp_beside(path: str | os.PathLike, prefix: str, suffix: str) -> tuple[int, str]:
    """``tempfile.mkstemp`` in the target's folder, but with the permissions a normal new file gets (mkstemp makes
    it 0600, which would survive the rename and surprise users sharing their outputs)."""
    folder = Path(path).parent
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=str(folder) if str(folder) else ".")
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)
    return fd, tmp


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp"):
    """Yield a temporary file name beside ``path``; rename it onto ``path`` when the block succeeds, remove it when
    it fails (including Ctrl-C). For writers that want a file name (h5py, ezc3d, torch.save, np.savez)."""
    path = Path(path)
    fd, tmp = temp_beside(path, f".{path.name}.", suffix)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w"):
    """Write to a temporary file beside ``path`` and rename it into place only when the block succeeds.

    ``*.gz`` targets are gzip-compressed. Nothing is left behind on failure.
    """
    path = Path(path)
    with atomic_path(path, ".part") as tmp:
        if path.suffix.lower() == ".gz":
            fh = gzip.open(tmp, mode + "t" if "b" not in mode else mode, encoding=None if "b" in mode else "utf-8")
        else:
            fh = open(tmp, mode, encoding=None if "b" in mode else "utf-8", newline="\n" if "b" not in mode else None)
        with fh:
            yield fh


def write_json(path: str | os.PathLike, obj) -> Path:
    """``obj`` as indented JSON, written atomically."""
    import json

    with atomic_write(path) as fh:
        json.dump(obj, fh, indent=1)
        fh.write("\n")
    return Path(path)
