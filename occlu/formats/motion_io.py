"""``load_motion(path)``: one entry point for every motion file format, chosen by extension.

* ``.bvh`` / ``.bvh.gz`` -> :func:`occlu.formats.bvh.read_bvh` (keywords ``scale``, ``up``)
* ``.amc`` / ``.amc.gz`` -> :func:`occlu.formats.asf.read_amc` (keywords ``asf``, ``fps``, ``scale``). The ASF is
  the ``asf=`` argument, else ``<stem>.asf`` beside the AMC, else the only ``.asf`` in the folder, else the one
  whose stem is the longest prefix of the AMC's stem (``HDM_mm.asf`` for ``HDM_mm_kick_001_120.amc``,
  ``11.asf`` for ``11_01.amc``), else the file named in the AMC header (``#!OML:ASF ...\\name.ASF``).
* ``.npz`` -> ``occlu.formats.amass.load_amass`` (imported only when needed)
"""
from __future__ import annotations

import os
import re
from pathlib import Path

from occlu.core.errors import InputError
from occlu.formats.text import read_text
from occlu.core.skeleton import Motion

__all__ = ["load_motion", "find_asf", "MOTION_SUFFIXES"]

MOTION_SUFFIXES = (".bvh", ".bvh.gz", ".amc", ".amc.gz", ".npz")


def _suffix(path: Path) -> str:
    name = path.name.lower()
    for suf in sorted(MOTION_SUFFIXES, key=len, reverse=True):
        if name.endswith(suf):
            return suf
    return path.suffix.lower()


def _amc_stem(path: Path) -> str:
    name = path.name
    for suf in (".gz", ".amc"):
        if name.lower().endswith(suf):
            name = name[: -len(suf)]
    return name


def find_asf(amc_path: str | os.PathLike) -> Path:
    """The ASF skeleton that belongs to an AMC file (rules in the module doc); raises InputError if none."""
    amc = Path(amc_path)
    folder = amc.parent
    stem = _amc_stem(amc)
    asfs = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".asf") if folder.is_dir() else []
    for p in asfs:
        if p.stem == stem:
            return p
    if len(asfs) == 1:
        return asfs[0]
    prefixed = [p for p in asfs if stem.lower().startswith(p.stem.lower())]
    if prefixed:
        best = max(len(p.stem) for p in prefixed)
        top = [p for p in prefixed if len(p.stem) == best]
        if len(top) == 1:
            return top[0]
    if amc.is_file():
        head = read_text(amc)[:2000]
        m = re.search(r"#!OML:ASF\s+(\S+)", head)
        if m:
            named = re.split(r"[\\/]", m.group(1))[-1].lower()
            for p in asfs:
                if p.name.lower() == named:
                    return p
    found = ", ".join(p.name for p in asfs) or "none"
    raise InputError(amc, "asf", f"cannot tell which ASF skeleton belongs to this AMC (ASF files here: {found}); "
                                 "pass asf=")


def load_motion(path: str | os.PathLike, **kw) -> Motion:
    """Read any supported motion file into a :class:`Motion` (metres, Z-up). Keywords go to the reader."""
    p = Path(path)
    suf = _suffix(p)
    if suf in (".bvh", ".bvh.gz"):
        from occlu.formats.bvh import read_bvh
        return read_bvh(p, **kw)
    if suf in (".amc", ".amc.gz"):
        from occlu.formats.asf import read_amc
        asf = kw.pop("asf", None)
        if asf is None:
            if not p.is_file():
                raise InputError(p, None, "file not found")
            asf = find_asf(p)
        return read_amc(p, asf, **kw)
    if suf == ".npz":
        try:
            from occlu.formats.amass import load_amass
        except ModuleNotFoundError as err:
            if err.name not in ("occlu.formats.amass",):
                raise
            raise InputError(p, None, "AMASS .npz support is not installed (occlu.formats.amass missing)") from None
        return load_amass(p, **kw)
    raise InputError(p, None, f"unknown motion file type {suf or p.name!r} "
                              f"(supported: {', '.join(MOTION_SUFFIXES)})")
