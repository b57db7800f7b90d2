"""Marker placement and arm pose measured alike on real captures and on the simulation (issue 14, the inner elbows).

The simulation loses the inner-elbow markers (RIEL/LIEL) in a quarter to two fifths of the frames where the real
production-set captures lose them in 3-7 %. This module measures what could cause that on both sides with the same
code, from marker positions alone (no skeleton needed, so a real capture and a simulated take are treated the same):

* **distances** between marker pairs (median over the frames where both are seen): the epicondyle width
  (RIEL-RELB), inner elbow to wrist (RIEL-RIWR), sternum to clavicle, front to back waist ...;
* **the trunk frame** of each frame, from the waist and shoulder markers: up (mid-waist -> mid-shoulder), left
  (right waist -> left waist, made orthogonal to up) and front (left x up);
* **the arm pose**: the elbow's distance from the trunk axis (horizontal, in the trunk frame), the upper arm's
  abduction from the trunk's down direction, the elbow flexion angle;
* **where the inner-elbow marker points**: the direction of ELB -> IEL in the trunk's horizontal plane, as the
  angle from "medial" (0 deg: straight at the trunk) towards the front (+90 deg) or the back (-90 deg), and the
  distance of the inner-elbow marker itself from the trunk axis.

``summarise(positions, visible, names)`` gives all of it for one take (``positions`` (T, M, 3) in metres, Z up);
:func:`compare_table` lays several such summaries side by side.
"""
from __future__ import annotations

import numpy as np

#: marker pairs whose distances are compared (production 53/56 names; a pair with a missing name is skipped)
PAIRS: tuple[tuple[str, str], ...] = (
    ("RIEL", "RELB"), ("LIEL", "LELB"), ("RIEL", "RIWR"), ("LIEL", "LIWR"), ("RIEL", "RWRE"), ("LIEL", "LWRE"),
    ("RELB", "ROWR"), ("RIEL", "RUPA"), ("RIEL", "RMWT"), ("LIEL", "LMWT"), ("RIEL", "RFWT"), ("LIEL", "LFWT"),
    ("STRN", "CLAV"), ("STRN", "RFWT"), ("RFWT", "RBWT"), ("LFWT", "LBWT"), ("RFWT", "LFWT"), ("RMWT", "LMWT"),
    ("RKNI", "RKNE"), ("LKNI", "LKNE"), ("RFSH", "RBSH"), ("C7", "CLAV"),
)
WAIST = ("LFWT", "RFWT", "LBWT", "RBWT", "LMWT", "RMWT")
SHOULDERS = ("CLAV", "C7", "LFSH", "RFSH", "LBSH", "RBSH", "LSHO", "RSHO")


def median_distance(P: np.ndarray, V: np.ndarray, i: int, j: int) -> float:
    """Median distance between markers ``i`` and ``j`` over the frames where both are seen (NaN: never)."""
    both = V[:, i] & V[:, j]
    if not both.any():
        return float("nan")
    return float(np.median(np.linalg.norm(P[both, i] - P[both, j], axis=-1)))


def _idx(names) -> dict[str, int]:
    return {n: i for i, n in enumerate(names)}


def _mean_of(P, V, ix, group):
    """Per frame, the mean of the group's seen markers (NaN where none is seen)."""
    cols = [ix[g] for g in group if g in ix]
    if not cols:
        return np.full((P.shape[0], 3), np.nan)
    x = np.where(V[:, cols, None], P[:, cols], np.nan)
    with np.errstate(invalid="ignore"):
        return np.nanmean(x, axis=1) if np.any(V[:, cols]) else np.full((P.shape[0], 3), np.nan)


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def trunk_frame(P: np.ndarray, V: np.ndarray, names) -> tuple[np.ndarray, ...]:
    """(origin, up, left, front), each (T, 3): origin the mid-waist, up towards the mid-shoulders, left from the
    right waist markers to the left ones (orthogonal to up), front = left x up. NaN where a frame lacks them."""
    ix = _idx(names)
    waist = _mean_of(P, V, ix, WAIST)
    shoulders = _mean_of(P, V, ix, SHOULDERS)
    left_w = _mean_of(P, V, ix, ("LFWT", "LBWT", "LMWT"))
    right_w = _mean_of(P, V, ix, ("RFWT", "RBWT", "RMWT"))
    up = _unit(shoulders - waist)
    lr = left_w - right_w
    left = _unit(lr - np.sum(lr * up, -1, keepdims=True) * up)
    front = np.cross(left, up)
    return waist, up, left, front


def _angle(a, b):
    c = np.sum(_unit(a) * _unit(b), -1)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _med(x) -> float | None:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return None if x.size == 0 else float(np.median(x))


def summarise(positions: np.ndarray, visible: np.ndarray, names) -> dict:
    """The placement and pose measurements of one take (see the module docstring). Medians over the frames
    where the markers involved are seen; distances in mm, angles in degrees, losses in % of the frames."""
    P = np.asarray(positions, np.float64)
    V = np.asarray(visible, bool) & np.all(np.isfinite(P), -1)
    names = list(names)
    ix = _idx(names)
    out: dict = {"frames": int(P.shape[0]), "distances_mm": {}, "arms": {}, "lost_pct": {}}
    for a, b in PAIRS:
        if a in ix and b in ix:
            d = median_distance(P, V, ix[a], ix[b])
            out["distances_mm"][f"{a}-{b}"] = None if np.isnan(d) else round(1000 * d, 1)
    for n in ("RIEL", "LIEL", "RELB", "LELB", "STRN", "CLAV", "RFWT", "LFWT", "RKNI", "LKNI"):
        if n in ix:
            out["lost_pct"][n] = round(100 * float(1 - V[:, ix[n]].mean()), 2)
    origin, up, left, front = trunk_frame(P, V, names)
    for side, sgn in (("R", 1.0), ("L", -1.0)):
        def seen(group):
            """Per frame, the mean of the side's markers of ``group`` when all of them are seen, else NaN."""
            cols = [ix[side + g] for g in group]
            x = P[:, cols].mean(axis=1)
            x[~np.all(V[:, cols], axis=1)] = np.nan
            return x

        def first(*groups):
            for g in groups:
                if all(side + n in ix for n in g):
                    return seen(g)
            return None

        sho = first(("SHO",), ("FSH", "BSH"))
        elb = first(("ELB",))
        wri = first(("IWR", "OWR"), ("WRA", "WRB"))
        if sho is None or elb is None or wri is None:
            continue
        iel = first(("IEL",))
        centre = elb if iel is None else 0.5 * (iel + elb)
        medial = sgn * left  # for the right arm the trunk lies to its left

        def horiz(v):
            return v - np.sum(v * up, -1, keepdims=True) * up

        def from_axis(p):
            return np.linalg.norm(horiz(p - origin), axis=-1)

        arm = {
            "elbow_from_trunk_axis_mm": _mm(from_axis(centre)),
            # the upper arm's angle from the trunk's down direction (0: hanging along the trunk)
            "upper_arm_abduction_deg": _r(_med(_angle(centre - sho, -up))),
            # how far the upper arm leans out of the trunk's side (0: along it, in the plane of up and front)
            "arm_out_of_trunk_plane_deg": _r(_med(np.degrees(np.arcsin(np.clip(
                np.sum(_unit(centre - sho) * (-medial), -1), -1, 1))))),
            "elbow_flexion_deg": _r(_med(180.0 - _angle(sho - centre, wri - centre))),
        }
        if iel is not None:
            d = horiz(iel - elb)
            ang = np.degrees(np.arctan2(np.sum(d * front, -1), np.sum(d * medial, -1)))
            arm.update({
                "IEL_from_trunk_axis_mm": _mm(from_axis(iel)),
                "IEL_minus_ELB_from_axis_mm": _mm(from_axis(iel) - from_axis(elb)),
                "IEL_direction_deg": _r(_med(ang)),  # 0 = pointing at the trunk, +90 front, -90 back
                "IEL_direction_p10_p90": [_r(v) for v in _pct(ang)],
            })
            # the epicondylar axis ELB -> IEL in the arm's own frame (pose-independent): u the upper arm (elbow ->
            # shoulder), a in the flexion plane towards the forearm, n = u x a (the flexion plane's normal). The
            # epicondyles lie across the hinge, so a real axis is close to +-n; its tilt towards the forearm's side
            # (the front of the arm) and towards the shoulder are the placement's two angles. Frames with the elbow
            # bent 30-150 deg only (the plane is defined)
            u = _unit(sho - centre)
            f = wri - centre
            a = _unit(f - np.sum(f * u, -1, keepdims=True) * u)
            n = np.cross(u, a)
            dd = iel - elb
            dn = np.sum(dd * n, -1)
            dn = np.where(np.nanmedian(dn) < 0, -dn, dn)  # the medial sense of n
            flex = 180.0 - _angle(sho - centre, wri - centre)
            ok = (flex > 30) & (flex < 150)
            arm.update({
                "IEL_axis_tilt_to_forearm_deg": _r(_med(np.degrees(np.arctan2(np.sum(dd * a, -1), dn))[ok])),
                "IEL_axis_tilt_to_shoulder_deg": _r(_med(np.degrees(np.arctan2(np.sum(dd * u, -1), dn))[ok])),
                "frames_elbow_bent_pct": _r(100.0 * float(np.mean(ok))),
            })
        out["arms"][side] = arm
    return out


def _mm(x):
    m = _med(x)
    return None if m is None else round(1000.0 * m, 1)


def _r(v, nd: int = 1):
    return None if v is None else round(float(v), nd)


def _pct(x):
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return (None, None) if x.size == 0 else tuple(float(v) for v in np.percentile(x, [10, 90]))


def capture_summary(path) -> dict:
    """:func:`summarise` of a real capture file (any format ``occlu.formats.load_capture`` reads)."""
    from occlu.core.marker_names import normalise_labels
    from occlu.formats import load_capture

    c = load_capture(path)
    return summarise(c.positions, c.visible, normalise_labels(c.marker_names))


def sample_summaries(posed, names) -> dict:
    """:func:`summarise` of a calibrate motion sample (:class:`occlu.analysis.calibrate.Sample`'s ``posed``),
    all sequences pooled (every marker seen: the placement, not the occlusion)."""
    P = np.concatenate([p.markers for p in posed]).astype(np.float64)
    return summarise(P, np.ones(P.shape[:2], bool), names)


def compare_table(summaries: dict[str, dict]) -> str:
    """Markdown: one column per summary, one row per measurement."""
    cols = list(summaries)
    rows = []
    keys = []
    for s in summaries.values():
        for k in s["distances_mm"]:
            if ("distances_mm", k) not in keys:
                keys.append(("distances_mm", k))
    for s in summaries.values():
        for side, block in s["arms"].items():
            for k, v in block.items():
                if not isinstance(v, list) and ("arms", side, k) not in keys:
                    keys.append(("arms", side, k))
    for s in summaries.values():
        for k in s["lost_pct"]:
            if ("lost_pct", k) not in keys:
                keys.append(("lost_pct", k))
    rows.append("| measure | " + " | ".join(cols) + " |")
    rows.append("|---|" + "---:|" * len(cols))
    for key in keys:
        vals = []
        for c in cols:
            d = summaries[c]
            for part in key:
                d = d.get(part, {}) if isinstance(d, dict) else None
            vals.append("" if d in (None, {}) else f"{d}")
        label = key[-1] if key[0] != "arms" else f"{key[1]} {key[2]}"
        if key[0] == "distances_mm":
            label += " (mm)"
        elif key[0] == "lost_pct":
            label += " lost %"
        rows.append(f"| {label} | " + " | ".join(vals) + " |")
    return "\n".join(rows)


__all__ = ["PAIRS", "median_distance", "summarise", "trunk_frame", "capture_summary", "sample_summaries",
           "compare_table"]


def main(argv: list[str] | None = None) -> int:
    """``python -m occlu.analysis.placement --real FILE ... --sim NAME=MOTIONS ...``: the comparison table of
    docs/visibility.md ("The inner elbows"). MOTIONS: comma-separated files, folders or globs, posed on the
    calibrate sample's bodies (``--max-motions`` windows of ``--window`` frames, ``--seed``)."""
    import argparse
    import sys

    from occlu.core.errors import InputError

    ap = argparse.ArgumentParser(prog="python -m occlu.analysis.placement", description=main.__doc__)
    ap.add_argument("--real", nargs="*", default=[], help="real captures (C3D, SFU text, ...)")
    ap.add_argument("--sim", nargs="*", default=[], help="NAME=MOTIONS simulated samples")
    ap.add_argument("--markers", default="production56")
    ap.add_argument("--max-motions", type=int, default=8)
    ap.add_argument("--window", type=int, default=240)
    ap.add_argument("--bodies", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--arm-abduction", type=float, default=0.0)
    a = ap.parse_args(argv)
    from pathlib import Path

    from occlu.analysis.calibrate import CalibrateConfig, Sample

    out: dict[str, dict] = {}
    try:
        for path in a.real:
            out[Path(path).stem] = capture_summary(path)
        for item in a.sim:
            name, sep, motions = item.partition("=")
            if not sep or not motions:
                raise InputError(None, "--sim", f"expected NAME=MOTIONS, got {item!r}")
            cfg = CalibrateConfig(references=["sfu"], motions=[m for m in motions.split(",") if m],
                                  max_motions=a.max_motions, window=a.window, bodies=a.bodies, seed=a.seed,
                                  rigs=["rig8"], marker_layout=a.markers, arm_abduction_deg=a.arm_abduction)
            s = Sample(cfg)
            out["sim " + name] = sample_summaries(s.posed, s.names)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(compare_table(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
