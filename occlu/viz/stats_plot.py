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
