"""Recompute the reference occlusion statistics shipped in occlu/assets/reference_stats/ from the real captures in
../shared/data (or --data). Calls the same code as `cmu-occlu stats` and adds a provenance block taken from the data
folders' PROVENANCE.md (source path, md5, sha256, licence line, marker set, comparison level, this command).

Every capture under c3d/ and sfu/ is looked at; the ones with occlusion to compare with (missing samples and at
least MIN_INTERIOR_GAPS interior gaps) are shipped as <name>.json, all of them are listed in catalogue.json with the
reason when not shipped, and PROVENANCE.md in the same folder says where each shipped file came from.

* production 53/56 captures: the plain `cmu-occlu stats FILE` output, compared marker by marker (level "marker");
* other marker sets: their markers mapped to body regions (the built-in table, or the table below for labels it
  does not know), markers that are not on the body (an object, unknown labels) left out; compared by region.

    python scripts/make_reference_stats.py [--data ../shared/data] [--plot-dir docs/img] [--only NAME ...]
"""
from __future__ import annotations

import hashlib
import re
import sys
from pathlib import Path

import click

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occlu.core.atomic import atomic_path, write_json  # noqa: E402
from occlu.analysis.reference import CATALOGUE, reference_dir  # noqa: E402
from occlu.analysis.stats import compute_stats  # noqa: E402

MIN_INTERIOR_GAPS = 20
COMMAND = "python scripts/make_reference_stats.py --only {name}"


# ------------------------------------------------------------------------------------------ region tables
def _rolling_region(label: str) -> str | None:
    """03_rolling.c3d (Qualisys, numediart): every label carries a leading 'L' (LRFHD, LCLAV, LL_IPS, LR-SK1);
    after it, ISB-style landmark codes with a side prefix."""
    code = re.sub(r"^[LR][_\-]", "", label[1:])
    code = re.sub(r"^[LR](?=(FHD|BHD|AC|UA\d)$)", "", code)
    table = {
        "head": ("FHD", "BHD"),
        "torso": ("CLAV", "STRN", "CV7", "TV10", "AC"),            # AC: acromion
        "arms": ("UA1", "UA2", "HLE", "HME"),                       # upper arm, humeral epicondyles
        "hands": ("RSP", "USP", "HM1", "HL5"),                      # radial/ulnar styloid, metacarpal heads
        "waist": ("IAS", "IPS", "FTC"),                             # ASIS, PSIS, greater trochanter
        "legs": ("TH1", "TH2", "TH3", "TH4", "FLE", "FME", "SK1", "SK2", "SK3", "SK4"),
        "feet": ("FCC", "TAM", "FAL", "FM1", "FM2", "FM5"),         # calcaneus, malleoli, metatarsals
    }
    for region, codes in table.items():
        if code in codes:
            return region
    return None  # LF1/LF2, RF1/RF2: placed among the wrist markers, not documented in the repo -> left out


_SHOULDER = {  # pyomeca markers_analogs.c3d: one arm and the trunk (labels as in the file), plus a box
    "waist": ("ASISr", "ASISl", "PSISr", "PSISl"),
    "torso": ("STERr", "STERl", "STER", "XIPH", "T1", "T10", "CLAV_SC", "CLAVm", "CLAV_ant", "CLAV_post", "CLAVl",
              "CLAV_AC", "ACRO_tip", "SCAP_AA", "SCAPl", "SCAPm", "SCAP_CP", "SCAP_RS", "SCAP_SA", "SCAP_IA"),
    "arms": ("DELT", "ARMl", "ARMm", "ARMp_up", "ARMp_do", "EPICl", "EPICm", "LARMm", "LARMl", "LARM_elb",
             "LARM_ant"),
    "hands": ("STYLr", "STYLr_up", "STYLu", "WRIST", "INDEX", "LASTC", "MEDH", "LATH"),
}


def _shoulder_region(label: str) -> str | None:
    for region, names in _SHOULDER.items():
        if label in names:
            return region
    return None  # the box (gauche_ext, ...): not on the body


def _builtin_region(label: str) -> str | None:
    from occlu.core.marker_names import OTHER_REGION, body_region

    reg = body_region(label)
    return None if reg == OTHER_REGION else reg


def _lower_body_bars(label: str) -> str | None:
    """type1.C3D: RBAR1/RBAR2 sit between the thigh and knee markers in the file's order -> legs."""
    return "legs" if re.fullmatch(r"[LR]BAR\d", label) else _builtin_region(label)


# ------------------------------------------------------------------------------------------ the captures
# file under the data folder -> (marker set, reference name or None, description, region function or None)
# region function None: production set, plain stats (level "marker").
CAPTURES = {
    "sfu/0005_Jogging001.txt": (
        "production53", "sfu", "SFU Motion Capture Database trial 0005_Jogging001, production-53 markers, raw text "
        "export, 120 Hz", None),
    "c3d/nimblephysics/squat.c3d": (
        "production53", "squat", "production-53 full-body squats (nimblephysics data/c3d/squat.c3d), Vicon, 120 Hz",
        None),
    "c3d/mocaprecovery/03_rolling.c3d": (
        "qualisys68", "rolling", "Qualisys 68-marker capture of rolling on the floor (numediart, Univ. of Mons), "
        "175 Hz; ISB-style landmark labels mapped to body regions", _rolling_region),
    "c3d/pyomeca/markers_analogs.c3d": (
        "shoulder47", "shoulder", "Vicon Nexus upper-body/shoulder set (pyomeca test data): trunk, one arm and hand, "
        "100 Hz; the box markers left out", _shoulder_region),
    "c3d/btkdata/ADemo1_rewrite_c3d_pc_float.c3d": (
        "coda24", "coda_gait", "Charnwood CODA (active markers) lower-body gait, 24 markers, 200 Hz, many 1-frame "
        "drop-outs", _builtin_region),
    "c3d/btkdata/type1.C3D": (
        "lower28", "flicker_gait", "c3d.org sample28: 28 lower-body markers, 100 Hz, 945 interior drop-outs of 1-2 "
        "frames (flicker)", _lower_body_bars),
    "c3d/btkdata/Eb015pr.c3d": ("lower26", None, "c3d.org sample01: 26-marker lower-body gait", _builtin_region),
    "c3d/btkdata/PiG_Motion-FlatFoot-Full.c3d": ("plug-in-gait", None, "Vicon Plug-in Gait full-body walk", None),
    "c3d/btkdata/FunctionalWalk.c3d": ("plug-in-gait+", None, "Vicon full-body walk, 74 labels", None),
    "c3d/btkdata/PlugInC3D.c3d": ("plug-in-gait-lower", None, "c3d.org sample09: PiG lower body", None),
    "c3d/btkdata/sub_labels.c3d": ("bodybuilder48", None, "c3d.org sample04: subject-prefixed labels", None),
    "c3d/btkdata/Gait.c3d": ("gait29", None, "BTK 29-marker gait", None),
    "c3d/btkdata/type-2a.c3d": ("motion-analysis25", None, "c3d.org sample10: Motion Analysis 25 markers", None),
    "c3d/pycgm/Movement_trial.c3d": ("plug-in-gait", None, "pyCGM Vicon Nexus 2.6 PiG full body", None),
    "c3d/pycgm/Static_trial.c3d": ("plug-in-gait", None, "pyCGM PiG static calibration trial", None),
    "c3d/nimblephysics/cmu_02_05.c3d": ("cmu41", None, "CMU trial 02_05, CMU 41-marker set", None),
    "c3d/nimblephysics/cmu_dribble_shoot_basketball.c3d": ("cmu41", None, "CMU basketball, 41-marker set", None),
    "c3d/nimblephysics/UpsideDown_trial1.c3d": ("full31", None, "31-marker inverted trial, 240 Hz", None),
    "c3d/nimblephysics/ComplexKnee_2022_01_0403.c3d": ("lower32", None, "Vicon Nexus lower body + trunk", None),
    "c3d/mocaprecovery/85_02.c3d": ("cmu41", None, "CMU trial 85_02, CMU 41-marker set", None),
    "c3d/mocaprecovery/HDM_mm_01-02_03_120.c3d": ("hdm05", None, "HDM05 41-marker CMU-style set", None),
}


def provenance_line(prov_md: Path, rel: str) -> str:
    name = rel.split("/", 1)[1] if rel.startswith("c3d/") else Path(rel).name
    for line in prov_md.read_text(encoding="utf-8").splitlines():
        if line.startswith(f"- `{name}`"):
            return line[2:]
    return ""


def licence_of(line: str) -> str:
    # line format: file | repo | path | HEAD | last | bytes | md5 | licence/terms || facts
    parts = line.split("||")[0].split(" | ")
    return parts[7].strip() if len(parts) > 7 else ""


def capture_stats(src: Path, region_of) -> tuple[dict, list[str]]:
    """The statistics of one capture file and the labels left out (a region table's None)."""
    from occlu.analysis.kl_select import restrict_captures
    from occlu.formats import iter_captures

    caps = list(iter_captures(src))
    if region_of is None:
        return compute_stats(caps), []
    names = [n for c in caps for n in c.marker_names]
    regions = {n: region_of(n) for n in dict.fromkeys(names)}
    keep = [n for n, r in regions.items() if r]
    dropped = [n for n, r in regions.items() if not r]
    return compute_stats(restrict_captures(caps, keep), region_map={n: regions[n] for n in keep}), dropped


def top_markers(stats: dict, k: int = 5) -> list[list]:
    m = stats["markers"]
    pairs = sorted(zip(m["names"], m["occlusion_probability"]), key=lambda kv: (-kv[1], kv[0]))
    return [[n, round(100 * p, 2)] for n, p in pairs[:k] if p > 0]


def build(data: Path, rel: str) -> tuple[dict, dict]:
    """(statistics with provenance, catalogue row) of one capture."""
    marker_set, name, desc, region_of = CAPTURES[rel]
    src = data / rel
    blob = src.read_bytes()
    stats, dropped = capture_stats(src, region_of)
    prov_md = data / rel.split("/", 1)[0] / "PROVENANCE.md"
    line = provenance_line(prov_md, rel) if prov_md.is_file() else ""
    t = stats["totals"]
    usable = bool(t["missing_frac"] > 0 and t["n_interior_gaps"] >= MIN_INTERIOR_GAPS)
    level = "marker" if region_of is None else "region"
    if not usable:
        why = ("no missing samples (a gap-filled capture)" if t["missing_frac"] == 0 else
               f"{t['n_interior_gaps']} interior gaps (< {MIN_INTERIOR_GAPS}): its losses are the subject "
               f"entering/leaving the volume or labels never filled, not occlusion")
    elif name is None:
        why = "not shipped"
    else:
        why = ""
    row = {
        "file": rel, "marker_set": marker_set, "markers": len(stats["markers"]["names"]),
        "frames": t["frames"], "fps": stats["inputs"][0]["fps"], "missing_pct": round(100 * t["missing_frac"], 2),
        "n_interior_gaps": t["n_interior_gaps"], "n_edge_gaps": t["n_edge_gaps"],
        "top5": top_markers(stats), "shipped_as": name if (usable and name) else None, "level": level,
        "why_not": why or None, "description": desc,
    }
    if name:
        stats["provenance"] = {
            "name": name,
            "description": desc,
            "source": rel,
            "md5": hashlib.md5(blob).hexdigest(),
            "sha256": hashlib.sha256(blob).hexdigest(),
            "bytes": len(blob),
            "licence": licence_of(line),
            "provenance_line": line.split("||")[0].strip(),
            "marker_set": marker_set,
            "level": level,
            "left_out": dropped,
            "made_by": "scripts/make_reference_stats.py (same code as `cmu-occlu stats`)",
            "command": COMMAND.format(name=name),
        }
    return stats, row


def provenance_md(rows: list[dict], shipped: dict[str, dict]) -> str:
    out = ["# Shipped reference statistics: where they come from", "",
           "Derived statistics only (per-marker and per-region occlusion, gap-duration and occluded-ratio "
           "histograms) of public real captures; no marker data. Rebuilt by `python scripts/make_reference_stats.py` "
           "from the data folder's captures; each JSON's `provenance` block has the full line of the data's "
           "PROVENANCE.md, the md5 and sha256 of the source file and the command.", "",
           "| reference | source file | marker set | level | md5 | licence / terms |", "|---|---|---|---|---|---|"]
    for name, st in shipped.items():
        p = st["provenance"]
        out.append(f"| `{name}` | `{p['source']}` | {p['marker_set']} | {p['level']} | `{p['md5']}` | "
                   f"{p['licence'].replace('|', '/')} |")
    out += ["", "Looked at and not shipped (see catalogue.json):", ""]
    for r in rows:
        if not r["shipped_as"]:
            out.append(f"- `{r['file']}` ({r['marker_set']}): {r['why_not']}")
    return "\n".join(out) + "\n"


@click.command()
@click.option("--data", type=click.Path(file_okay=False, path_type=Path), default=REPO.parent / "shared" / "data")
@click.option("--plot-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Also render reference_<name>.png plots here (e.g. docs/img).")
@click.option("--only", multiple=True, help="Only these reference names (the catalogue is then left as it is).")
def main(data: Path, plot_dir: Path | None, only):
    out_dir = reference_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, shipped = [], {}
    for rel, (_, name, desc, _) in CAPTURES.items():
        if only and name not in only:
            continue
        src = data / rel
        if not src.is_file():
            click.echo(f"skip {rel}: not found under {data}", err=True)
            continue
        stats, row = build(data, rel)
        rows.append(row)
        t = stats["totals"]
        click.echo(f"{rel}: {t['frames']} frames, {100 * t['missing_frac']:.2f} % missing, "
                   f"{t['n_interior_gaps']} interior gaps" + (f" -> {name}.json" if row["shipped_as"] else
                                                               f" (not shipped: {row['why_not']})"))
        if not row["shipped_as"]:
            continue
        shipped[name] = stats
        write_json(out_dir / f"{name}.json", stats)
        if plot_dir:
            from occlu.viz.stats_plot import plot_stats
            plot_dir.mkdir(parents=True, exist_ok=True)
            plot_stats(stats, plot_dir / f"reference_{name}.png", title=f"Reference '{name}': {desc}")
    if not only:
        write_json(out_dir / CATALOGUE, {"made_by": "python scripts/make_reference_stats.py",
                                         "min_interior_gaps": MIN_INTERIOR_GAPS, "captures": rows})
        with atomic_path(out_dir / "PROVENANCE.md", ".tmp") as tmp:
            Path(tmp).write_text(provenance_md(rows, shipped), encoding="utf-8")


if __name__ == "__main__":
    main()
