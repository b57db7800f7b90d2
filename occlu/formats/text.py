"""Reading text files for the format readers (``*.gz`` decompressed transparently)."""
from __future__ import annotations

import gzip
import os
from pathlib import Path

from occlu.core.errors import InputError


def read_text(path: str | os.PathLike) -> str:
    """The whole file as text; ``*.gz`` files are decompressed transparently."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".gz":
            with gzip.open(path, "rt", encoding="utf-8", errors="replace") as fh:
                return fh.read()
        return path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except IsADirectoryError:
        raise InputError(path, None, "is a directory, expected a file") from None
    except (OSError, EOFError) as err:  # bad gzip stream, permissions
        raise InputError(path, None, f"cannot read: {err}") from None


def file_stem(path: str | os.PathLike) -> str:
    """A motion file's name without its format suffixes (``walk.bvh.gz`` -> ``walk``, ``01_02.amc`` -> ``01_02``)."""
    name = Path(path).name
    for suf in (".gz", ".bvh", ".amc"):
        if name.lower().endswith(suf):
            name = name[: -len(suf)]
    return name
