"""Reference occlusion statistics shipped with the package (occlu/assets/reference_stats/<name>.json).

Each file is the output of ``cmu-occlu stats`` on one real capture (made by scripts/make_reference_stats.py), plus a
``provenance`` block (source file, md5, licence line, marker set, comparison level, the command that made it).
They are facts about the captures, not copies of the data.

Two comparison levels (``provenance.level``):

* ``marker`` -- the capture has the production 53/56 marker set: it is compared marker by marker with a simulation;
* ``region`` -- any other marker set (another lab's labels, a lower-body or one-arm set): only its body regions
  (head, torso, arms, hands, waist, legs, feet) and its gaps are compared.

Several references can be used at once (:func:`load_references`, ``kl-select --reference sfu,squat,rolling``);
:func:`pool_references` makes one pooled reference of them, each take weighted equally. ``catalogue.json`` in the
same folder lists every real capture that was looked at, including the ones that are not shipped (no occlusion
left in the file) and why.
"""
from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError
from occlu.analysis.stats import STATS_KIND, STATS_VERSION, validate_stats

_PACKAGE = "occlu.assets"
_FOLDER = "reference_stats"
LEVELS = ("marker", "region")
CATALOGUE = "catalogue.json"
POOLED_NAME = "pooled"


def reference_dir() -> Path:
    return Path(str(resources.files(_PACKAGE).joinpath(_FOLDER)))


def list_references() -> list[str]:
    """Names of the shipped references (every one has occlusion to compare with)."""
    d = reference_dir()
    return sorted(p.stem for p in d.glob("*.json") if p.name != CATALOGUE) if d.is_dir() else []


def load_catalogue() -> list[dict]:
    """Every real capture scripts/make_reference_stats.py looked at: shipped or not, with the reason."""
    p = reference_dir() / CATALOGUE
    return json.loads(p.read_text(encoding="utf-8"))["captures"] if p.is_file() else []


def load_reference(name_or_path: str | os.PathLike) -> dict:
    """A shipped reference by name (``'sfu'``, ``'squat'``, ...) or any stats JSON written by ``cmu-occlu stats``."""
    text = os.fspath(name_or_path)
    p = Path(text)
    if p.suffix.lower() == ".json" or p.exists() or os.sep in text:
        if not p.is_file():
            raise InputError(p, None, "reference statistics file not found")
    else:
        p = reference_dir() / f"{text}.json"
        if not p.is_file() or p.name == CATALOGUE:
            raise InputError(None, "reference", f"unknown reference {text!r}; shipped: "
                                                f"{', '.join(list_references()) or 'none'} (or pass a stats JSON)")
    try:
        stats = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(p, None, f"not valid JSON ({err.__class__.__name__})") from None
    if isinstance(stats, dict) and "kind" in stats and stats["kind"] != STATS_KIND:
        raise InputError(p, "kind", f"expected {STATS_KIND!r} (a `cmu-occlu stats` JSON), got {stats['kind']!r}")
    stats = validate_stats(stats, source=str(p))
    for key in ("samples", "regions"):
        if key not in stats["markers"]:
            raise InputError(p, f"markers.{key}", "missing")
    if len(stats["markers"]["names"]) != len(stats["markers"]["occlusion_probability"]):
        raise InputError(p, "markers.occlusion_probability", "length differs from markers.names")
    prov = stats.get("provenance")
    if prov is not None and not isinstance(prov, dict):
        raise InputError(p, "provenance", "must be an object")
    if prov and prov.get("level") is not None and prov["level"] not in LEVELS:
        raise InputError(p, "provenance.level", f"must be one of {', '.join(LEVELS)}, got {prov['level']!r}")
    return stats


# ----------------------------------------------------------------------------------------------- several
def split_specs(specs) -> list[str]:
    """``['sfu,squat', 'x.json']`` -> ``['sfu', 'squat', 'x.json']`` (a string is one spec or a comma list;
    duplicates dropped, order kept)."""
    if isinstance(specs, (str, os.PathLike)):
        specs = [specs]
    out: list[str] = []
    for spec in specs:
        for part in os.fspath(spec).split(","):
            part = part.strip()
            if part and part not in out:
                out.append(part)
    if not out:
        raise InputError(None, "reference", "no reference given")
    return out


def reference_name(spec: str | os.PathLike, stats: dict) -> str:
    """A short name for a reference: the provenance name, else the file stem, else the spec."""
    prov = stats.get("provenance") or {}
    if prov.get("name"):
        return str(prov["name"])
    text = os.fspath(spec)
    return Path(text).stem if text.lower().endswith(".json") else text


def reference_level(stats: dict) -> str:
    """``'marker'`` or ``'region'`` (``'mixed'`` for a pool of both): ``provenance.level`` when given, else ``marker`` when at least half of the
    capture's markers are production-56 names."""
    prov = stats.get("provenance") or {}
    if prov.get("level") in LEVELS + ("mixed",):
        return prov["level"]
    from occlu.core.marker_names import PRODUCTION56

    names = stats["markers"]["names"]
    shared = sum(1 for n in names if n in PRODUCTION56)
    return "marker" if names and shared >= 0.5 * len(names) else "region"


def check_usable(stats: dict, source: str = "reference") -> None:
    """A reference must have something to compare with: missing samples and interior gaps (a gap-filled capture
    has neither)."""
    t = stats["totals"]
    if not t.get("missing_frac") or not t.get("n_interior_gaps"):
        raise InputError(source, "totals", f"no occlusion to compare with ({100 * float(t.get('missing_frac') or 0):.2f} "
                                           f"% missing, {int(t.get('n_interior_gaps') or 0)} interior gaps)")
    if reference_level(stats) == "region" and not _regions_with_samples(stats):
        raise InputError(source, "regions", "no marker in a known body region (a region reference needs some)")


def load_references(specs) -> list[tuple[str, dict]]:
    """(name, stats) of every reference in ``specs`` (names or paths, a list and/or comma lists); each checked
    (:func:`load_reference`, :func:`check_usable`). Names are made unique."""
    out: list[tuple[str, dict]] = []
    used: set[str] = set()
    for spec in split_specs(specs):
        stats = load_reference(spec)
        check_usable(stats, source=spec)
        name = base = reference_name(spec, stats)
        k = 2
        while name in used:
            name, k = f"{base}_{k}", k + 1
        used.add(name)
        out.append((name, stats))
    return out


def _regions_with_samples(stats: dict) -> list[str]:
    from occlu.core.marker_names import REGIONS

    regs = stats.get("regions", {})
    return [r for r in REGIONS if r in regs and regs[r].get("samples")]


def _norm(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    s = v.sum()
    return v / s if s > 0 else np.zeros_like(v)


def pool_references(refs: list[tuple[str, dict]] | list[dict]) -> dict:
    """One pooled reference of several, **each take weighted equally** (a long take or one with many gaps does not
    outweigh the others). A stats-like dict that :func:`occlu.analysis.kl_select.compare_stats` accepts:

    * markers: the marker-level references' markers, each marker's occlusion probability the mean over the
      references that have it (``samples`` = the number of those references);
    * regions: each body region's occlusion probability the mean over every reference with that region;
    * gap durations and per-frame occluded ratio: the mean of the references' normalised histograms, scaled to
      the references' total counts (so ``counts`` are floats);
    * ``provenance.level``: ``marker`` if every reference is marker-level, ``region`` if none is, else ``mixed``
      (marker term over the marker-level references' markers, region term over every reference's regions).
    """
    from occlu.core.marker_names import OTHER_REGION, REGIONS, body_region

    pairs = [(r if isinstance(r, tuple) else (reference_name("", r) or f"ref{i}", r)) for i, r in enumerate(refs)]
    if not pairs:
        raise InputError(None, "reference", "nothing to pool")
    if len(pairs) == 1:
        return pairs[0][1]
    edges = pairs[0][1]["gap_duration"]["bin_edges"]
    r_edges = pairs[0][1]["occluded_ratio"]["bin_edges"]
    for name, s in pairs[1:]:
        if len(s["gap_duration"]["bin_edges"]) != len(edges) or not np.allclose(s["gap_duration"]["bin_edges"], edges):
            raise InputError(name, "gap_duration.bin_edges", f"differs from {pairs[0][0]}'s; cannot pool")
        if len(s["occluded_ratio"]["bin_edges"]) != len(r_edges) or not np.allclose(s["occluded_ratio"]["bin_edges"], r_edges):
            raise InputError(name, "occluded_ratio.bin_edges", f"differs from {pairs[0][0]}'s; cannot pool")
    levels = [reference_level(s) for _, s in pairs]
    level = "marker" if all(v == "marker" for v in levels) else "region" if all(v == "region" for v in levels) else "mixed"

    names: list[str] = []
    p_sum: dict[str, float] = {}
    n_of: dict[str, int] = {}
    reg_of: dict[str, str] = {}
    for (name, s), lv in zip(pairs, levels):
        if lv != "marker":
            continue
        m = s["markers"]
        for nm, p, rg in zip(m["names"], m["occlusion_probability"], m.get("regions") or [body_region(x) for x in m["names"]]):
            if nm not in p_sum:
                names.append(nm)
                p_sum[nm], n_of[nm], reg_of[nm] = 0.0, 0, rg
            p_sum[nm] += float(p)
            n_of[nm] += 1
    prob = [p_sum[n] / n_of[n] for n in names]

    regions = {}
    for reg in REGIONS + (OTHER_REGION,):
        have = [s["regions"][reg] for _, s in pairs if reg in s.get("regions", {}) and s["regions"][reg].get("samples")]
        if not have:
            continue
        regions[reg] = {
            "markers": sorted({mk for h in have for mk in h.get("markers", [])}),
            "samples": len(have),
            "missing": None,
            "occlusion_probability": float(np.mean([h["occlusion_probability"] for h in have])),
            "n_interior_gaps": int(sum(h.get("n_interior_gaps", 0) for h in have)),
            "n_edge_gaps": int(sum(h.get("n_edge_gaps", 0) for h in have)),
        }

    def mean_hist(get) -> list[float]:
        hs = [np.asarray(get(s), np.float64) for _, s in pairs]
        total = float(sum(h.sum() for h in hs))
        return (np.mean([_norm(h) for h in hs], axis=0) * total).tolist()

    g_in = mean_hist(lambda s: s["gap_duration"]["interior"]["counts"])
    g_edge = mean_hist(lambda s: s["gap_duration"]["edge"]["counts"]) if all(
        "edge" in s["gap_duration"] for _, s in pairs) else [0.0] * (len(edges) - 1)
    ratio = mean_hist(lambda s: s["occluded_ratio"]["counts"])
    totals = [s["totals"] for _, s in pairs]
    pooled_name = POOLED_NAME + "(" + "+".join(n for n, _ in pairs) + ")"
    return {
        "version": STATS_VERSION,
        "kind": STATS_KIND,
        "inputs": [i for _, s in pairs for i in s.get("inputs", [])],
        "totals": {
            "takes": int(sum(t.get("takes", 1) for t in totals)),
            "frames": int(sum(t.get("frames", 0) for t in totals)),
            "duration_s": float(sum(t.get("duration_s", 0.0) for t in totals)),
            "marker_samples": int(sum(t.get("marker_samples", 0) for t in totals)),
            "missing_frac": float(np.mean([t["missing_frac"] for t in totals])),
            "n_interior_gaps": int(sum(t["n_interior_gaps"] for t in totals)),
            "n_edge_gaps": int(sum(t.get("n_edge_gaps", 0) for t in totals)),
            "interior_gap_s": {"median": None, "p90": None, "max": max(t["interior_gap_s"]["max"] for t in totals)},
        },
        "markers": {
            "names": names,
            "regions": [reg_of[n] for n in names],
            "samples": [n_of[n] for n in names],
            "missing": [None] * len(names),
            "occlusion_probability": prob,
        },
        "gap_duration": {
            "unit": "s", "bin_edges": list(edges),
            "note": "pooled: the mean of the references' normalised histograms, scaled to their total count",
            "interior": {"counts": g_in, "probabilities": _norm(g_in).tolist()},
            "edge": {"counts": g_edge, "probabilities": _norm(g_edge).tolist()},
        },
        "occluded_ratio": {"bin_edges": list(r_edges), "counts": ratio, "probabilities": _norm(ratio).tolist()},
        "regions": regions,
        "provenance": {
            "name": pooled_name,
            "level": level,
            "pooled_from": [n for n, _ in pairs],
            "levels": dict(zip([n for n, _ in pairs], levels)),
            "weighting": "each reference equally",
        },
    }
