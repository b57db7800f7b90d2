"""A marker layout's placement checked against real captures: distances between markers on one segment.

Two markers riding the same bone keep their distance whatever the pose (up to skin sliding), so the median over a
real take's frames is a measurement of where that lab put them, and the same distance on the bank's bodies at rest
is where our landmark rules put them. Bodies differ in size, so every distance is divided by the take's own
knee-to-ankle marker distance (``LKNE``-``LANK``, the shank) and reported per 400 mm of shank. A pair of left
markers also averages its right twin.

``python -m occlu.analysis.layout_check LAYOUT CAPTURE ...`` prints the table (docs/markers.md, "Checked against
real captures"): per pair the real takes' values, the layout's mean over the first adult bank bodies, and the
layout's deviation from the real takes' mean. A pair a take lacks is blank.
"""
from __future__ import annotations

import itertools

import numpy as np

from occlu.analysis.placement import median_distance
from occlu.markers.layout import mirror_name

__all__ = ["SCALE_PAIR", "same_segment_pairs", "capture_pair_distances", "layout_pair_distances", "check_table",
           "main"]

#: the distance every other one is divided by (per 400 mm of it in the tables)
SCALE_PAIR = ("LKNE", "LANK")
#: a pair's distance, reported per this many mm of SCALE_PAIR
SCALE_MM = 400.0


def same_segment_pairs(layout) -> list[tuple[str, str]]:
    """Every pair of ``layout``'s markers bound to the same bone, in the layout's order; a pair whose mirror twin
    came first (RBHD-RFHD after LBHD-LFHD, ARIEL-RBHD after ARIEL-LBHD) is left out: it is averaged into the twin."""
    names = [r.name for r in layout.rules]
    bone = {r.name: r.bone for r in layout.rules}
    pairs, seen = [], set()
    for a, b in itertools.combinations(names, 2):
        if bone[a] != bone[b]:
            continue
        key, twin = frozenset((a, b)), frozenset((mirror_name(a), mirror_name(b)))
        if twin != key and twin in seen:
            continue
        seen.add(key)
        pairs.append((a, b))
    return pairs


def _scaled(dist, pairs) -> dict[tuple[str, str], float]:
    """``{pair: distance per SCALE_MM of the scale pair}`` from ``dist(a, b)`` (NaN where a marker is missing),
    each pair averaged with its mirror twin where both exist."""
    scale = np.nanmean([dist(*SCALE_PAIR), dist(*map(mirror_name, SCALE_PAIR))])
    out = {}
    for a, b in pairs:
        v = [dist(a, b)]
        if (mirror_name(a), mirror_name(b)) != (a, b):
            v.append(dist(mirror_name(a), mirror_name(b)))
        v = [x for x in v if np.isfinite(x)]
        out[(a, b)] = float(np.mean(v)) / scale * SCALE_MM if v and np.isfinite(scale) else float("nan")
    return out


def capture_pair_distances(positions: np.ndarray, visible: np.ndarray, names, pairs) -> dict:
    """Per pair, the median distance over the frames where both markers are seen, scaled (module docstring).
    ``names``: the capture's labels without subject prefixes (``normalise_labels``)."""
    p = np.asarray(positions, np.float64)
    v = np.asarray(visible, bool) & np.isfinite(p).all(-1)
    ix = {n: i for i, n in enumerate(names)}

    def dist(a, b):
        return median_distance(p, v, ix[a], ix[b]) if a in ix and b in ix else float("nan")

    return _scaled(dist, pairs)


def layout_pair_distances(layout, bodies: int = 8, pairs=None) -> tuple[dict, dict]:
    """(mean, (min, max)) per pair (default: :func:`same_segment_pairs`) over the first ``bodies`` adult bank
    bodies at rest, scaled."""
    from occlu.body.bank import body_info, load_body
    from occlu.markers.layout import bind_layout

    pairs = same_segment_pairs(layout) if pairs is None else list(pairs)
    adults = [i for i, b in enumerate(body_info()) if b["category"] == "adult"][:bodies]
    ix = {n: k for k, n in enumerate(layout.names)}
    per_body = []
    for i in adults:
        body = load_body(i)
        x = bind_layout(layout, body).rest_positions(body).astype(np.float64)
        per_body.append(_scaled(lambda a, b: float(np.linalg.norm(x[ix[a]] - x[ix[b]]))
                                if a in ix and b in ix else float("nan"), pairs + [SCALE_PAIR]))
    mean = {p: float(np.mean([d[p] for d in per_body])) for p in pairs}
    span = {p: (float(np.min([d[p] for d in per_body])), float(np.max([d[p] for d in per_body]))) for p in pairs}
    return mean, span


def check_table(layout, captures: dict[str, object], bodies: int = 8) -> str:
    """Markdown: one row per same-segment pair of ``layout``, the real captures' scaled distances
    (``captures``: name -> :class:`~occlu.core.capture.Capture`), the layout's, and the deviation."""
    from occlu.core.marker_names import normalise_labels

    pairs = same_segment_pairs(layout)
    mean, span = layout_pair_distances(layout, bodies)
    real = {k: capture_pair_distances(c.positions, c.visible, normalise_labels(c.marker_names), pairs)
            for k, c in captures.items()}
    rows = [f"| pair | {' | '.join(real)} | layout (min-max) | layout vs {' / '.join(real)} |",
            "|---|" + "---:|" * (len(real) + 2)]
    for p in pairs:
        vals = [real[k][p] for k in real]
        if not any(np.isfinite(x) for x in vals):
            continue
        cells = " | ".join("" if not np.isfinite(x) else f"{x:.0f}" for x in vals)
        devs = " / ".join("–" if not np.isfinite(x) else f"{100.0 * (mean[p] / x - 1.0):+.0f} %" for x in vals)
        rows.append(f"| {p[0]}-{p[1]} | {cells} | {mean[p]:.0f} ({span[p][0]:.0f}-{span[p][1]:.0f}) | {devs} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """``python -m occlu.analysis.layout_check LAYOUT CAPTURE [CAPTURE ...] [--bodies N]``"""
    import argparse
    import sys
    from pathlib import Path

    from occlu.core.errors import InputError
    from occlu.formats import load_capture
    from occlu.markers.layout import load_layout

    ap = argparse.ArgumentParser(prog="python -m occlu.analysis.layout_check", description=__doc__.split("\n")[0])
    ap.add_argument("layout", help="marker layout: preset name or YAML")
    ap.add_argument("captures", nargs="+", help="real captures (C3D, SFU text, ...) labelled with the layout's names")
    ap.add_argument("--bodies", type=int, default=8, help="adult bank bodies to average the layout over")
    a = ap.parse_args(argv)
    try:
        layout = load_layout(a.layout)
        caps = {Path(p).stem: load_capture(p) for p in a.captures}
        print(check_table(layout, caps, a.bodies))
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
