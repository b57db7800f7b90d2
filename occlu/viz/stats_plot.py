"""Pictures of occlusion statistics (matplotlib, Agg): per-marker occlusion probability grouped by body region,
gap-duration distribution (seconds, log scale), per-frame occluded ratio and per-region probability."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from occlu.core.marker_names import OTHER_REGION, REGIONS
from occlu.core.atomic import atomic_path

REGION_COLOURS = {
    "head": "#4e79a7", "torso": "#f28e2b", "arms": "#e15759", "hands": "#76b7b2", "waist": "#59a14f",
    "legs": "#edc948", "feet": "#b07aa1", OTHER_REGION: "#9c9c9c",
}


def save_figure(fig, out_path, dpi: int = 110) -> Path:
    """Save a matplotlib figure atomically (format from the file suffix, PNG by default) and close it."""
    import matplotlib.pyplot as plt

    out = Path(out_path)
    try:
        with atomic_path(out, ".tmp.png") as tmp:
            fig.savefig(tmp, dpi=dpi, format=out.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return out


def shade_regions(ax, ordered_regions: list[str], top: float, fontsize: float = 9) -> None:
    """Tinted bands with a label over consecutive bars of one body region (``ordered_regions``: the region of each
    bar, left to right, already grouped)."""
    start = 0
    while start < len(ordered_regions):
        reg = ordered_regions[start]
        k = 1
        while start + k < len(ordered_regions) and ordered_regions[start + k] == reg:
            k += 1
        ax.axvspan(start - 0.5, start + k - 0.5, color=REGION_COLOURS[reg], alpha=0.08, lw=0)
        ax.text(start + (k - 1) / 2.0, top * 0.98, reg, ha="center", va="top", fontsize=fontsize,
                color=REGION_COLOURS[reg], fontweight="bold")
        start += k


def plot_stats(stats: dict, out_path: str | os.PathLike, title: str | None = None) -> Path:
    """Render ``stats`` (from :func:`occlu.analysis.stats.compute_stats`) to a PNG; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = stats["markers"]["names"]
    regions = stats["markers"]["regions"]
    prob = np.asarray(stats["markers"]["occlusion_probability"]) * 100.0
    order_r = list(REGIONS) + [OTHER_REGION]
    order = sorted(range(len(names)), key=lambda i: (order_r.index(regions[i]), names[i]))

    fig = plt.figure(figsize=(max(12.0, 0.22 * len(names) + 2.0), 8.5), constrained_layout=True)
    gs = fig.add_gridspec(2, 3, height_ratios=[1.25, 1.0])
    ax = fig.add_subplot(gs[0, :])
    x = np.arange(len(order))
    ax.bar(x, prob[order], color=[REGION_COLOURS[regions[i]] for i in order], width=0.8)
    ax.set_xticks(x, [names[i] for i in order], rotation=90, fontsize=7)
    ax.set_xlim(-0.7, len(order) - 0.3)
    ax.set_ylabel("occluded samples (%)")
    top = max(1.0, float(prob.max()) * 1.15 if len(prob) else 1.0)
    ax.set_ylim(0, top)
    shade_regions(ax, [regions[i] for i in order], top * 0.99)
    tot = stats["totals"]
    ax.set_title(title or f"Per-marker occlusion probability ({tot['takes']} take(s), {tot['frames']} frames, "
                 f"{100 * tot['missing_frac']:.1f} % of samples missing)")

    # gap durations
    ax = fig.add_subplot(gs[1, 0])
    g = stats["gap_duration"]
    edges = np.asarray(g["bin_edges"])
    for key, colour in (("interior", "#4e79a7"), ("edge", "#e15759")):
        counts = np.asarray(g[key]["counts"])
        if counts.sum():
            ax.stairs(counts, edges, color=colour, lw=1.8, fill=key == "interior", alpha=0.6 if key == "interior"
                      else 1.0, label=f"{key} gaps (n={int(counts.sum())})")
    ax.set_xscale("log")
    ax.set_xlabel("gap duration (s)")
    ax.set_ylabel("gaps")
    ax.set_title("Gap durations")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")

    # per-frame occluded ratio
    ax = fig.add_subplot(gs[1, 1])
    o = stats["occluded_ratio"]
    redges = np.asarray(o["bin_edges"]) * 100.0
    ax.stairs(np.asarray(o["probabilities"]) * 100.0, redges, fill=True, color="#59a14f", alpha=0.7)
    nz = np.nonzero(np.asarray(o["counts"]))[0]
    ax.set_xlim(0, max(25.0, float(redges[nz[-1] + 1]) * 1.25) if len(nz) else 100.0)
    ax.set_xlabel("occluded markers in the frame (%)")
    ax.set_ylabel("frames (%)")
    ax.set_title(f"Per-frame occluded ratio ({100 * o['fraction_without_occlusion']:.0f} % of frames complete)")
    ax.grid(alpha=0.3)

    # regions
    ax = fig.add_subplot(gs[1, 2])
    regs = [r for r in order_r if r in stats["regions"] and stats["regions"][r]["samples"]]
    vals = [100.0 * stats["regions"][r]["occlusion_probability"] for r in regs]
    ax.barh(regs[::-1], vals[::-1], color=[REGION_COLOURS[r] for r in regs[::-1]])
    for yy, v in enumerate(vals[::-1]):
        ax.text(v, yy, f" {v:.1f}", va="center", fontsize=8)
    ax.set_xlabel("occluded samples (%)")
    ax.set_title("Per body region")
    ax.set_xlim(0, max(vals + [1.0]) * 1.2)

    return save_figure(fig, out_path)


# ---------------------------------------------------------------------------------------------------------------
# real vs simulated vs random, side by side

#: colours of the series kinds; real references take the greys/browns in turn
REAL_COLOURS = ("#1f1f1f", "#a0722a", "#8a8a8a", "#9467bd", "#bcbd22", "#ff9da7", "#5f4b32", "#17becf")
KIND_COLOURS = {"sim": "#2f6db5", "before": "#9ecae9", "after": "#1b4f8f", "random": "#e15759"}


def body_order(names: list[str]) -> list[int]:
    """Indices of ``names`` in body order: by region (head, torso, arms, hands, waist, legs, feet, other), within a
    region top to bottom as the landmark table lists them (occlu/assets/marker_layouts/landmarks.yaml), left before
    right; names the table does not know come after, alphabetically."""
    from occlu.core.marker_names import body_region, normalise_label

    try:
        from occlu.markers.layout import landmark_rules
        table = list(landmark_rules())
    except Exception:  # the order is cosmetic: fall back to names
        table = []
    pos = {}
    for i, n in enumerate(table):
        bare = n[1:] if n[:1] in "LR" and len(n) > 2 and n[1:2].isupper() else n
        pos.setdefault(bare, i)
        pos.setdefault(n, i)
    order_r = list(REGIONS) + [OTHER_REGION]

    def key(i):
        n = normalise_label(names[i])
        side = 0 if n[:1] == "L" else 1 if n[:1] == "R" else -1
        bare = n[1:] if side >= 0 and len(n) > 2 else n
        p = pos.get(n, pos.get(bare, 10_000))
        return (order_r.index(body_region(n)), p, n if p == 10_000 else "", side)

    return sorted(range(len(names)), key=key)


def series_from_stats(stats: dict, label: str, kind: str = "real") -> dict:
    """A plot series of a :func:`~occlu.analysis.stats.compute_stats` dict (``kind``: real, sim, before, after,
    random)."""
    from occlu.analysis.reference import reference_level

    g = np.asarray(stats["gap_duration"]["interior"]["counts"], np.float64)
    regs = {r: float(v["occlusion_probability"]) for r, v in stats.get("regions", {}).items()
            if v.get("samples") and r != OTHER_REGION}
    return {"label": label, "kind": kind, "level": reference_level(stats) if kind == "real" else "marker",
            "names": list(stats["markers"]["names"]),
            "probs": [float(p) for p in stats["markers"]["occlusion_probability"]],
            "regions": regs, "gap_edges": list(stats["gap_duration"]["bin_edges"]),
            "gap_probs": (g / g.sum()).tolist() if g.sum() else [0.0] * len(g), "n_gaps": int(round(g.sum())),
            "missing_frac": float(stats["totals"]["missing_frac"]), "stats": stats}


def series_from_block(block: dict, label: str, kind: str, gap_edges) -> dict:
    """A plot series of a kl-select selection JSON block (a reference block, a candidate, the mix or baseline)."""
    return {"label": label, "kind": kind, "level": block.get("level", "marker"),
            "names": list(block["marker_names"]), "probs": list(block["occlusion_probability"]),
            "regions": dict(zip(block.get("regions", []), block.get("region_probability", []))),
            "gap_edges": list(gap_edges), "gap_probs": list(block["gap_probabilities"]),
            "n_gaps": int(block.get("n_interior_gaps", 0)), "missing_frac": float(block["missing_frac"])}


def _colours(series: list[dict]) -> list[str]:
    out, k = [], 0
    for s in series:
        if s["kind"] == "real":
            out.append(REAL_COLOURS[k % len(REAL_COLOURS)])
            k += 1
        else:
            out.append(KIND_COLOURS.get(s["kind"], "#59a14f"))
    return out


def _kl_note(s: dict, ref: dict | None) -> str:
    """' (KL marker a, gap b)' of a simulated series against the first reference, when both carry stats."""
    if ref is None or "stats" not in s or "stats" not in ref or s["kind"] == "real":
        return s.get("note", "")
    from occlu.analysis.kl_select import compare_stats
    from occlu.core.errors import InputError

    try:
        row = compare_stats(ref["stats"], s["stats"])
    except InputError:  # nothing shared (different bins or markers): no note
        return ""
    return f"; KL vs {ref['label']}: marker {row['kl_marker']:.2f}, gap {row['kl_gap']:.2f}"


def plot_marker_bars(series: list[dict], ax, colours: list[str] | None = None) -> None:
    """Per-marker occlusion (% of samples) of every marker-level series side by side, markers in body order. The
    markers are those of the marker-level real series (all of the first series' when none is real)."""
    colours = colours or _colours(series)
    pairs = [(s, c) for s, c in zip(series, colours) if s["level"] == "marker"]
    if not pairs:
        ax.text(0.5, 0.5, "no marker-level series", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return
    reals = [s for s, _ in pairs if s["kind"] == "real"] or [pairs[0][0]]
    names: list[str] = []
    for s in reals:
        names += [n for n in s["names"] if n not in names]
    from occlu.core.marker_names import body_region

    order = [names[i] for i in body_order(names)]
    x = np.arange(len(order))
    width = 0.84 / len(pairs)
    top = 0.0
    for k, (s, colour) in enumerate(pairs):
        idx = {n: i for i, n in enumerate(s["names"])}
        p = np.array([100.0 * s["probs"][idx[n]] if n in idx else np.nan for n in order])
        top = max(top, float(np.nanmax(p)) if np.isfinite(p).any() else 0.0)
        ax.bar(x - 0.42 + width * (k + 0.5), np.nan_to_num(p), width=width, color=colour,
               label=f"{s['label']}: {100 * s['missing_frac']:.1f} % lost")
    top = max(1.0, top * 1.15)
    shade_regions(ax, [body_region(n) for n in order], top, fontsize=9)
    ax.set_xticks(x, order, rotation=90, fontsize=7.5)
    ax.set_xlim(-0.7, len(order) - 0.3)
    ax.set_ylim(0, top)
    ax.set_ylabel("occluded samples (%)")
    ax.set_title("Per-marker occlusion, markers in body order (head to feet, left before right)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0.0, 0.92), ncol=2 if len(pairs) > 4 else 1)
    ax.grid(alpha=0.25, axis="y")


def plot_region_shares(series: list[dict], ax, colours: list[str] | None = None) -> None:
    """Share of the lost samples per body region (each region's occlusion probability, normalised over the regions
    the series has: what ``kl_region`` compares), every series side by side."""
    colours = colours or _colours(series)
    regs = [r for r in REGIONS if any(r in s["regions"] for s in series)]
    x = np.arange(len(regs))
    width = 0.84 / max(1, len(series))
    for k, (s, colour) in enumerate(zip(series, colours)):
        v = np.array([s["regions"].get(r, np.nan) for r in regs], np.float64)
        tot = np.nansum(v)
        share = 100.0 * v / tot if tot > 0 else np.zeros_like(v)
        ax.bar(x - 0.42 + width * (k + 0.5), np.nan_to_num(share), width=width, color=colour, label=s["label"])
    ax.set_xticks(x, regs)
    ax.set_ylim(0, max(10.0, ax.get_ylim()[1] * 1.3))
    ax.set_ylabel("share of lost samples (%)")
    ax.set_title("By body region (normalised over the regions each has)")
    ax.grid(alpha=0.25, axis="y")
    ax.legend(fontsize=7, ncol=3 if len(series) > 5 else 2, loc="upper left")


def plot_gap_histograms(series: list[dict], ax, colours: list[str] | None = None) -> None:
    """Interior gap-duration distributions (share of gaps per log-spaced bin, seconds)."""
    colours = colours or _colours(series)
    for s, colour in zip(series, colours):
        edges = np.asarray(s["gap_edges"])
        p = 100.0 * np.asarray(s["gap_probs"])
        real = s["kind"] == "real"
        ax.stairs(p, edges, color=colour, lw=1.6 if real else 2.4, ls="-" if real or s["kind"] != "random" else "--",
                  label=f"{s['label']} (n={s['n_gaps']}){s.get('note', '')}")
    ax.set_xscale("log")
    ax.set_ylim(0, max(10.0, ax.get_ylim()[1] * 1.35))
    ax.set_xlabel("interior gap duration (s)")
    ax.set_ylabel("gaps (%)")
    ax.set_title("Interior gap durations (share of each series' gaps per bin)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)


def plot_comparison(series: list[dict], out_path: str | os.PathLike, title: str | None = None) -> Path:
    """The real-vs-simulated-vs-random figure: per-marker bars in body order (marker-level series), per-region
    shares (every series) and gap-duration histograms. ``series``: :func:`series_from_stats` /
    :func:`series_from_block` dicts, real references first. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not series:
        raise ValueError("nothing to plot")
    ref = next((s for s in series if s["kind"] == "real" and s["level"] == "marker"), None)
    for s in series:
        if "note" not in s:
            s["note"] = _kl_note(s, ref)
    colours = _colours(series)
    has_markers = any(s["level"] == "marker" for s in series)
    n_names = max((len(s["names"]) for s in series if s["level"] == "marker"), default=20)
    fig = plt.figure(figsize=(max(14.0, 0.30 * n_names + 2.0), 10.5 if has_markers else 5.5),
                     constrained_layout=True)
    if has_markers:
        gs = fig.add_gridspec(2, 2, height_ratios=[1.15, 1.0], width_ratios=[1.0, 1.25])
        plot_marker_bars(series, fig.add_subplot(gs[0, :]), colours)
        plot_region_shares(series, fig.add_subplot(gs[1, 0]), colours)
        plot_gap_histograms(series, fig.add_subplot(gs[1, 1]), colours)
    else:
        gs = fig.add_gridspec(1, 2, width_ratios=[1.0, 1.25])
        plot_region_shares(series, fig.add_subplot(gs[0, 0]), colours)
        plot_gap_histograms(series, fig.add_subplot(gs[0, 1]), colours)
    if title:
        fig.suptitle(title, fontsize=12)
    return save_figure(fig, out_path)


def plot_real_vs_sim(references, simulated: dict, out_path, random: dict | None = None,
                     sim_label: str = "simulated", random_label: str = "Holden random", title: str | None = None) -> Path:
    """Real reference(s) vs one simulation (and optionally the random baseline), all as stats dicts.
    ``references``: a stats dict, a list of them, or (name, stats) pairs."""
    return plot_comparison(_ref_series(references) + [series_from_stats(simulated, sim_label, "sim")]
                           + ([series_from_stats(random, random_label, "random")] if random else []), out_path, title)


def plot_before_after(references, before: dict, after: dict, out_path, random: dict | None = None,
                      labels: tuple[str, str] = ("before", "after"), title: str | None = None) -> Path:
    """Two simulations of the same sample (e.g. before and after calibration) against real reference(s): the
    per-marker bars, region shares and gap histograms with both, each legend line with its KL against the first
    marker-level reference."""
    return plot_comparison(_ref_series(references) + [series_from_stats(before, labels[0], "before"),
                                                      series_from_stats(after, labels[1], "after")]
                           + ([series_from_stats(random, "Holden random", "random")] if random else []),
                           out_path, title)


def _ref_series(references) -> list[dict]:
    from occlu.analysis.reference import reference_name

    if isinstance(references, dict):
        references = [references]
    out = []
    for i, r in enumerate(references):
        name, st = r if isinstance(r, tuple) else (reference_name(f"reference {i + 1}", r), r)
        out.append(series_from_stats(st, f"real: {name}", "real"))
    return out


def plot_selection_comparison(result: dict, out_path, title: str | None = None) -> Path:
    """The comparison figure of a kl-select selection JSON: every real reference, the selected mix and the random
    baseline."""
    edges = result["reference"]["gap_bin_edges_s"]
    refs = result.get("references") or [result["reference"]]
    series = [series_from_block(b, f"real: {b['name']}", "real", b.get("gap_bin_edges_s", edges)) for b in refs]
    mix, rnd = result["mix"], result["baseline"]
    n_sel = len(result["selected"])
    series.append(series_from_block({**mix, "level": "marker"}, f"ray traced: {n_sel} selected rig(s) "
                                    f"({', '.join(r['name'] for r in result['selected'])})", "sim", edges))
    series.append(series_from_block({**rnd, "level": "marker"}, f"Holden random, sigma "
                                    f"{rnd.get('occlusion_sigma', 0.1)}", "random", edges))
    for s, b in ((series[-2], mix), (series[-1], rnd)):
        s["note"] = f"; KL vs pool: marker {b['kl_marker']:.2f}, gap {b['kl_gap']:.2f}"
    s = result["sample"]
    return plot_comparison(series, out_path, title or (
        f"Real vs simulated vs random: {len(refs)} reference(s), {len(s['sequences'])} sequences, "
        f"{s['frames']} frames at {s['fps']:g} fps"))


# ---------------------------------------------------------------------------------------------------------------
# on a body silhouette

def _body_points(layout: str = "production56", body: str | int = 0):
    """(marker names, (M, 3) rest positions, (F, 3, 3) low-res triangles) of a bank body with a layout bound to
    it; Z up, the body facing -Y, its left at +X."""
    from occlu.body.bank import load_body
    from occlu.markers.layout import bind_layout, load_layout

    full = load_body(body)
    placed = bind_layout(load_layout(layout), full)
    low = load_body(body, lowres=True)
    return list(placed.names), placed.rest_positions(full), low.rest_vertices[low.faces]


def _front_or_back(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """True where a marker is on the front half of the body: in front of the mean depth of the mesh around it."""
    verts = tris.reshape(-1, 3)
    out = np.zeros(len(points), bool)
    for i, p in enumerate(points):
        near = verts[(np.abs(verts[:, 2] - p[2]) < 0.04) & (np.abs(verts[:, 0] - p[0]) < 0.08)]
        out[i] = p[1] < (near[:, 1].mean() if len(near) else 0.0)
    return out


def plot_body_occlusion(series: list[dict], out_path, title: str | None = None, layout: str = "production56",
                        body: str | int = 0, label_top: int = 5) -> Path:
    """Per-marker occlusion on a body silhouette, front and back, one pair of views per series (marker-level
    series; markers the layout does not have are left out). Circle colour and size = % of samples lost, one scale
    for all; each series' ``label_top`` most-lost markers are named."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    series = [s for s in series if s["level"] == "marker"]
    if not series:
        raise ValueError("no marker-level series to draw on a body")
    names, pts, tris = _body_points(layout, body)
    front = _front_or_back(pts, tris)
    at = {n: i for i, n in enumerate(names)}
    vmax = max(1.0, max(100.0 * max((p for n, p in zip(s["names"], s["probs"]) if n in at), default=0.0)
                        for s in series))
    fig, axes = plt.subplots(1, 2 * len(series), figsize=(2.5 * 2 * len(series) + 1.4, 4.9),
                             constrained_layout=True)
    axes = np.atleast_1d(axes)
    cmap = plt.get_cmap("inferno_r")
    sc = None
    for k, s in enumerate(series):
        prob = {n: 100.0 * p for n, p in zip(s["names"], s["probs"]) if n in at}
        top = [n for n in sorted(prob, key=lambda n: -prob[n])[:label_top] if prob[n] > 0]
        for v, (ax, is_front) in enumerate(((axes[2 * k], True), (axes[2 * k + 1], False))):
            sign = 1.0 if is_front else -1.0  # seen from the back, the body's left is on the viewer's left
            poly = tris[:, :, [0, 2]].copy()
            poly[:, :, 0] *= sign
            ax.add_collection(PolyCollection(poly, facecolors="#e4e4e4", edgecolors="none"))
            sel = [n for n in prob if front[at[n]] == is_front]
            xy = np.array([[sign * pts[at[n], 0], pts[at[n], 2]] for n in sel]).reshape(-1, 2)
            val = np.array([prob[n] for n in sel])
            never = val <= 0
            if never.any():
                ax.scatter(xy[never, 0], xy[never, 1], s=14, facecolors="none", edgecolors="#888888", lw=0.7)
            if (~never).any():
                sc = ax.scatter(xy[~never, 0], xy[~never, 1], c=val[~never], cmap=cmap, vmin=0, vmax=vmax,
                                s=18 + 260 * val[~never] / vmax, edgecolors="black", linewidths=0.5, zorder=3)
            for n, (x, y) in zip(sel, xy):
                if n in top:
                    right = x >= 0  # labels point away from the body's midline, so a left/right pair does not overlap
                    ax.annotate(f"{n} {prob[n]:.0f}%", (x, y), xytext=(7 if right else -7, 4),
                                textcoords="offset points", ha="left" if right else "right", fontsize=7.5,
                                fontweight="bold", zorder=4,
                                bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.7))
            ax.set_xlim(-0.9, 0.9)
            ax.set_ylim(-0.03, 1.82)
            ax.set_aspect("equal")
            ax.set_axis_off()
            view = "front" if is_front else "back"
            ax.set_title(f"{s['label']}\n{view}, {100 * s['missing_frac']:.1f} % lost" if v == 0 else view,
                         fontsize=9)
    if sc is not None:
        fig.colorbar(sc, ax=list(axes), shrink=0.6, label="occluded samples (%)")
    if title:
        fig.suptitle(title, fontsize=11)
    return save_figure(fig, out_path)


def plot_selection_body(result: dict, out_path, title: str | None = None) -> Path:
    """:func:`plot_body_occlusion` of a kl-select selection JSON: the marker-level references, the selected mix and
    the random baseline."""
    edges = result["reference"]["gap_bin_edges_s"]
    refs = [b for b in (result.get("references") or [result["reference"]]) if b.get("level", "marker") == "marker"]
    series = [series_from_block(b, f"real: {b['name']}", "real", edges) for b in refs]
    series.append(series_from_block({**result["mix"], "level": "marker"},
                                    "ray traced: " + "+".join(r["name"] for r in result["selected"]), "sim", edges))
    series.append(series_from_block({**result["baseline"], "level": "marker"}, "Holden random", "random", edges))
    return plot_body_occlusion(series, out_path, title=title)
