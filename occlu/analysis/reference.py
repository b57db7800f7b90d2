"""Reference occlusion statistics shipped with the package (occlu/assets/reference_stats/<name>.json).

Each file is the output of ``cmu-occlu stats`` on one real capture (made by scripts/make_reference_stats.py), plus a
``provenance`` block (source file, md5, licence line). They are facts about the captures, not copies of the data.
"""
from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path

from occlu.core.errors import InputError
from occlu.analysis.stats import validate_stats

_PACKAGE = "occlu.assets"
_FOLDER = "reference_stats"


def reference_dir() -> Path:
    return Path(str(resources.files(_PACKAGE).joinpath(_FOLDER)))


def list_references() -> list[str]:
    d = reference_dir()
    return sorted(p.stem for p in d.glob("*.json")) if d.is_dir() else []


def load_reference(name_or_path: str | os.PathLike) -> dict:
    """A shipped reference by name (``'sfu'``, ``'squat'``, ...) or any stats JSON written by ``cmu-occlu stats``."""
    text = os.fspath(name_or_path)
    p = Path(text)
    if p.suffix.lower() == ".json" or p.exists() or os.sep in text:
        if not p.is_file():
            raise InputError(p, None, "reference statistics file not found")
    else:
        p = reference_dir() / f"{text}.json"
        if not p.is_file():
            raise InputError(None, "reference", f"unknown reference {text!r}; shipped: "
                                                f"{', '.join(list_references()) or 'none'} (or pass a stats JSON)")
    try:
        stats = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(p, None, f"not valid JSON ({err.__class__.__name__})") from None
    return validate_stats(stats, source=str(p))
