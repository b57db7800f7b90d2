"""Render the docs figures of kl-select (docs/img/kl_*.png) from a selection JSON written by `cmu-occlu kl-select`,
and print the markdown tables of docs/kl_select.md (references, top-5 most-lost markers, per-reference KL,
leave-one-reference-out) made from the same JSON and the shipped references.

    python scripts/kl_select_figures.py selection.json [docs/img] [--prefix kl] [--no-figures]
"""
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occlu.analysis.kl_select import selection_table  # noqa: E402
from occlu.analysis.reference import load_catalogue  # noqa: E402
from occlu.viz.kl_plot import plot_selection  # noqa: E402


def _top5(names, probs, k=5):
    pairs = sorted(zip(names, probs), key=lambda t: (-t[1], t[0]))
    return [f"{n} {100 * p:.1f}" for n, p in pairs[:k] if p > 0]


def references_table() -> str:
    """Every capture looked at (catalogue.json): shipped ones first."""
    rows = sorted(load_catalogue(), key=lambda r: (r["shipped_as"] is None, r["file"]))
    out = ["| reference | capture | marker set | level | frames (Hz) | % lost | interior gaps | top-5 most-lost "
           "markers (% of samples) |", "|---|---|---|---|---:|---:|---:|---|"]
    for r in rows:
        name = f"`{r['shipped_as']}`" if r["shipped_as"] else f"not shipped: {r['why_not'].split(':')[0]}"
        top = ", ".join(f"{n} {p:.1f}" for n, p in r["top5"]) or "-"
        out.append(f"| {name} | `{r['file']}` | {r['marker_set']} | {r['level'] if r['shipped_as'] else '-'} | "
                   f"{r['frames']:,} ({r['fps']:g}) | {r['missing_pct']:.2f} | {r['n_interior_gaps']} | {top} |")
    return "\n".join(out)


def top5_table(sel: dict) -> str:
    cols = [("simulation: " + "+".join(r["name"] for r in sel["selected"]), sel["mix"])]
    for b in sel.get("references") or [sel["reference"]]:
        cols.append((f"{b['name']} ({b['level']})", b))
    tops = [_top5(c["marker_names"], c["occlusion_probability"]) for _, c in cols]
    out = ["| rank | " + " | ".join(n for n, _ in cols) + " |", "|---|" + "---|" * len(cols)]
    for i in range(5):
        out.append(f"| {i + 1} | " + " | ".join(t[i] if i < len(t) else "" for t in tops) + " |")
    return "\n".join(out)


def per_reference_table(sel: dict) -> str:
    refs = [b["name"] for b in sel["references"]]
    rows = [(r["name"], r) for r in sel["candidates"]] + [
        ("selected mix (" + ", ".join(x["name"] for x in sel["selected"]) + ")", sel["mix"]),
        (f"Holden random, sigma {sel['baseline'].get('occlusion_sigma', 0.1)}", sel["baseline"])]
    out = ["| rig | pooled KL total | " + " | ".join(refs) + " |", "|---|---:|" + "---:|" * len(refs)]
    for name, r in rows:
        out.append(f"| {name} | {r['kl_total']:.3f} | " + " | ".join(
            f"{r['per_reference'][n]['kl_marker']:.2f} + {r['per_reference'][n]['kl_gap']:.2f}" for n in refs) + " |")
    return "\n".join(out)


def loo_table(sel: dict) -> str:
    out = ["| held out | level | selected on the other 5 | (a) random KL shape | (a) KL gap | (a) total | "
           "(b) ray traced KL shape | (b) KL gap | (b) total | (b)/(a) total |",
           "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in sel["leave_one_out"]:
        a, b = r["random"], r["selected_mix"]
        out.append(f"| {r['held_out']} | {r['level']} | {', '.join(r['selected'])} | {a['kl_marker']:.3f} | "
                   f"{a['kl_gap']:.3f} | {a['kl_total']:.3f} | {b['kl_marker']:.3f} | {b['kl_gap']:.3f} | "
                   f"{b['kl_total']:.3f} | {r['ratio_total']:.2f} |")
    return "\n".join(out)


def main(argv):
    figures = "--no-figures" not in argv
    argv = [a for a in argv if a != "--no-figures"]
    prefix = "kl"
    if "--prefix" in argv:
        i = argv.index("--prefix")
        prefix = argv[i + 1]
        argv = argv[:i] + argv[i + 2:]
    sel = json.loads(Path(argv[0]).read_text())
    out = Path(argv[1] if len(argv) > 1 else "docs/img")
    if figures:
        out.mkdir(parents=True, exist_ok=True)
        for which in ("all", "markers", "gaps", "ranking"):
            name = f"{prefix}_selection.png" if which == "all" else f"{prefix}_{which}.png"
            print("wrote", plot_selection(sel, out / name, which=which))
        if len(sel.get("references") or []) > 1:
            from occlu.viz.stats_plot import plot_selection_comparison
            print("wrote", plot_selection_comparison(sel, out / f"{prefix}_compare.png"))
    print(selection_table(sel))
    print("\n## references\n")
    print(references_table())
    print("\n## top-5 most-lost markers\n")
    print(top5_table(sel))
    if len(sel.get("references") or []) > 1:
        print("\n## per reference (KL shape + KL gap)\n")
        print(per_reference_table(sel))
    if sel.get("leave_one_out"):
        print("\n## leave one reference out\n")
        print(loo_table(sel))


if __name__ == "__main__":
    main(sys.argv[1:])
