"""Pictures of a KL layout selection (the dict of :func:`occlu.analysis.kl_select.run_selection`, docs/kl_select.md;
matplotlib, Agg): per-marker (or per-region) occlusion probability, interior gap durations and the ranking, as one
three-panel figure or one panel each."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from occlu.analysis.kl_select import BASELINE_NAME, MIX_NAME
from occlu.core.marker_names import body_region
from occlu.viz.stats_plot import body_order, save_figure, shade_regions

__all__ = ["plot_gap_durations", "plot_marker_probabilities", "plot_ranking", "plot_selection"]


def _series(result: dict) -> list[tuple[str, dict, str]]:
    """(label, block, colour) of what the figures compare: reference, best rig, selected mix, random baseline."""
    best = result["candidates"][0]
    out = [(f"reference ({result['reference']['name']})", result["reference"], "#333333"),
           (f"best rig: {best['name']}", best, "#4e79a7")]
    if len(result["selected"]) > 1:
        out.append((f"selected mix ({len(result['selected'])} rigs)", result["mix"], "#59a14f"))
    out.append((f"Holden random (sigma {result['baseline'].get('occlusion_sigma', 0.1)})", result["baseline"],
                "#e15759"))
    return out


def plot_marker_probabilities(result: dict, ax) -> None:
    """Per-marker occlusion probability (%), markers grouped by body region in body order (like the paper's
    Fig. 3)."""
    if result["reference"].get("level") == "region":
        return _plot_region_probabilities(result, ax)
    names = result["reference"]["marker_names"]
    regs = [body_region(n) for n in names]
    order = body_order(names)
    x = np.arange(len(order))
    series = _series(result)
    width = 0.8 / len(series)
    top = 0.0
    for k, (label, block, colour) in enumerate(series):
        p = 100.0 * np.asarray(block["occlusion_probability"])[order]
        top = max(top, float(p.max()) if p.size else 0.0)
        rate = 100.0 * block["missing_frac"]
        ax.bar(x - 0.4 + width * (k + 0.5), p, width=width, color=colour, label=f"{label}: {rate:.1f} %")
    top = max(1.0, top * 1.12)
    shade_regions(ax, [regs[i] for i in order], top, fontsize=8)
    ax.set_xticks(x, [names[i] for i in order], rotation=90, fontsize=6.5)
    ax.set_xlim(-0.7, len(order) - 0.3)
    ax.set_ylim(0, top)
    ax.set_ylabel("occluded samples (%)")
    ax.set_title("Per-marker occlusion probability")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, 0.9))


def _plot_region_probabilities(result: dict, ax) -> None:
    """A region-level reference: occlusion probability (%) per body region, every series side by side."""
    regs = list(result["reference"]["regions"])
    x = np.arange(len(regs))
    series = _series(result)
    width = 0.8 / len(series)
    for k, (label, block, colour) in enumerate(series):
        by = dict(zip(block.get("regions", []), block.get("region_probability", [])))
        ax.bar(x - 0.4 + width * (k + 0.5), [100.0 * by.get(r, 0.0) for r in regs], width=width, color=colour,
               label=f"{label}: {100 * block['missing_frac']:.1f} %")
    ax.set_xticks(x, regs)
    ax.set_ylabel("occluded samples (%)")
    ax.set_title("Occlusion probability per body region (a region-level reference)")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3, axis="y")


def plot_gap_durations(result: dict, ax) -> None:
    """Interior gap-duration distributions (seconds, log bins; like the paper's Fig. 6)."""
    edges = np.asarray(result["reference"]["gap_bin_edges_s"])
    for label, block, colour in _series(result):
        p = 100.0 * np.asarray(block["gap_probabilities"])
        n = block.get("n_interior_gaps", 0)
        ref = block is result["reference"]
        ax.stairs(p, edges, color=colour, lw=2.2 if ref else 1.5, fill=ref, alpha=0.35 if ref else 1.0,
                  label=f"{label} (n={n})" + ("" if ref else f", KL {block['kl_gap']:.2f}"))
    ax.set_xscale("log")
    ax.set_xlabel("gap duration (s)")
    ax.set_ylabel("gaps (%)")
    ax.set_title("Interior gap durations")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)


def plot_ranking(result: dict, ax) -> None:
    """KL score of every candidate, the selected mix and the random baseline (lower = closer to the reference)."""
    sel = {r["name"] for r in result["selected"]}
    bad = {r["name"] for r in result["worst"]}
    rows = list(result["candidates"]) + [result["mix"], result["baseline"]]
    rows.sort(key=lambda r: r["score"])
    colours = ["#1b5e20" if r["name"] == MIX_NAME else "#59a14f" if r["name"] in sel
               else "#e15759" if r["name"] == BASELINE_NAME
               else "#f28e2b" if r["name"] in bad else "#9c9c9c" for r in rows]
    y = np.arange(len(rows))[::-1]
    terms = result["score_terms"]
    left = np.zeros(len(rows))
    hatches = ["", "//", "..", "xx"]
    for k, term in enumerate(terms):
        v = np.array([r[term] for r in rows])
        ax.barh(y, v, left=left, color=colours, hatch=hatches[k % len(hatches)], edgecolor="white",
                label=term)
        left += v
    ax.set_yticks(y, [r["name"] for r in rows], fontsize=7 if len(rows) < 20 else 5.5)
    ax.set_xlabel(" + ".join(terms) + " (nats)")
    ax.set_title("Ranking (green: selected, dark green: their mix, orange: worst, red: random)")
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3, axis="x")


def plot_selection(result: dict, out_path: str | os.PathLike, which: str = "all") -> Path:
    """Render a selection (the dict of :func:`run_selection`) to PNG, atomically.

    ``which``: ``all`` (three panels), ``markers``, ``gaps`` or ``ranking`` (one panel each).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if which == "all":
        fig = plt.figure(figsize=(15, 9.5), constrained_layout=True)
        gs = fig.add_gridspec(2, 2, height_ratios=[1.1, 1.0])
        plot_marker_probabilities(result, fig.add_subplot(gs[0, :]))
        plot_gap_durations(result, fig.add_subplot(gs[1, 0]))
        plot_ranking(result, fig.add_subplot(gs[1, 1]))
        s = result["sample"]
        fig.suptitle(f"kl-select against {result['reference']['name']}: {len(result['candidates'])} candidates, "
                     f"{len(s['sequences'])} sequences, {s['frames']} frames at {s['fps']:g} fps", fontsize=11)
    else:
        panels = {"markers": (plot_marker_probabilities, (14, 5)), "gaps": (plot_gap_durations, (7.5, 4.8)),
                  "ranking": (plot_ranking, (7.5, 0.28 * len(result["candidates"]) + 2.5))}
        if which not in panels:
            raise ValueError(f"which must be all or one of {', '.join(panels)}")
        fn, size = panels[which]
        fig, ax = plt.subplots(figsize=size, constrained_layout=True)
        fn(result, ax)
    return save_figure(fig, out_path)
