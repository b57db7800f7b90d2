"""Camera-layout selection by KL divergence against a real capture's occlusion statistics (docs/kl_select.md).

Every candidate rig is simulated on the same *motion sample* (the same windows of the same motions, posed on the
same bodies with the same headings and marker placements: the per-sequence seed depends on the sequence id only,
see :func:`occlu.pipeline.sequence.run_sequence`), with ray-traced occlusion only (optionally plus a small fixed Holden random
part). The simulated takes' statistics (:func:`occlu.analysis.stats.compute_stats`, restricted to the markers the reference
has) are compared with the reference statistics:

* ``kl_marker`` -- KL(reference || candidate) of the per-marker occlusion *distribution*: each marker's occlusion
  probability, normalised over the shared markers to sum to 1 (the shape of *which* markers get lost, independent of
  how many are lost). The overall rate is reported separately (``missing_frac``, ``rate_diff``);
* ``kl_region`` -- the same over body regions (mean occlusion probability of the shared markers of each region);
* ``kl_gap`` -- KL of the interior gap-duration histogram (seconds, log bins of the reference);
* ``kl_ratio`` -- KL of the per-frame occluded-ratio histogram (this one also sees the overall rate);
* each also as Jensen--Shannon distance (``js_*``, base 2, in [0, 1]).

Every distribution is smoothed before comparison: ``p' = (p + eps) / (1 + K eps)`` with ``p`` summing to 1 (a
uniform ``p`` when a histogram is empty) and ``K`` bins, so no KL is infinite. Candidates are ranked by
``kl_total = kl_marker + kl_gap`` (or another ``rank_by``); the best ``top`` and the worst ``worst`` are selected.
A Holden-style random-occlusion row (no cameras) is computed on the same sample as a baseline, and the union of the
selected rigs' takes (the "mix", what ``generate`` with those layouts produces) is scored too.

Several references (:func:`occlu.analysis.reference.load_references`): the ranking is against their pool
(:func:`occlu.analysis.reference.pool_references`, each take weighted equally), every row is also scored against each
reference (``per_reference``), and :func:`leave_one_out` cross-validates the selection. A reference of another marker
set is compared by body region (``marker_level: "region"``, see :func:`compare_stats`). :func:`simulate`,
:func:`score_captures` and :func:`score_simulation` are the pieces of :func:`run_selection` for other callers.
The figures of a selection are drawn by :mod:`occlu.viz.kl_plot`.
"""
from __future__ import annotations

import glob
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.distance import jensenshannon
from scipy.special import rel_entr

from occlu.core.errors import InputError
from occlu.core.units import DEFAULT_FPS

SELECTION_KIND = "cmu-occlu kl-select"
SELECTION_VERSION = 1
RANK_BY = {
    "total": ("kl_marker", "kl_gap"),
    "marker": ("kl_marker",),
    "region": ("kl_region",),
    "gap": ("kl_gap",),
    "ratio": ("kl_ratio",),
    "all": ("kl_marker", "kl_gap", "kl_ratio"),
}
BASELINE_NAME = "holden-random"
MIX_NAME = "selected-mix"


# ----------------------------------------------------------------------------------------------- divergences
def smooth_distribution(p, eps: float = 1e-3) -> np.ndarray:
    """Normalise ``p`` (non-negative) to sum 1 -- uniform if it sums to 0 -- and mix in ``eps`` per bin."""
    p = np.asarray(p, dtype=np.float64).ravel()
    if p.size == 0:
        raise ValueError("empty distribution")
    if np.any(p < 0) or not np.all(np.isfinite(p)):
        raise ValueError("distribution values must be finite and >= 0")
    s = p.sum()
    p = p / s if s > 0 else np.full(p.size, 1.0 / p.size)
    return (p + eps) / (1.0 + eps * p.size)


def kl_divergence(p, q, eps: float = 1e-3) -> float:
    """KL(p || q) in nats of the smoothed, normalised distributions (finite for eps > 0)."""
    P, Q = smooth_distribution(p, eps), smooth_distribution(q, eps)
    if P.shape != Q.shape:
        raise ValueError(f"distributions differ in length: {P.size} vs {Q.size}")
    return float(max(0.0, rel_entr(P, Q).sum()))


def js_distance(p, q, eps: float = 1e-3) -> float:
    """Jensen--Shannon distance (base 2, in [0, 1]) of the smoothed distributions."""
    P, Q = smooth_distribution(p, eps), smooth_distribution(q, eps)
    return float(jensenshannon(P, Q, base=2))


# ----------------------------------------------------------------------------------------------- comparing stats
def _region_vector(stats: dict, names: list[str]) -> tuple[list[str], np.ndarray]:
    from occlu.core.marker_names import OTHER_REGION, REGIONS

    idx = {n: i for i, n in enumerate(stats["markers"]["names"])}
    prob = np.asarray(stats["markers"]["occlusion_probability"], dtype=np.float64)
    regs = stats["markers"]["regions"]
    out_r, out_v = [], []
    for reg in REGIONS + (OTHER_REGION,):
        sel = [idx[n] for n in names if regs[idx[n]] == reg]
        if sel:
            out_r.append(reg)
            out_v.append(float(prob[sel].mean()))
    return out_r, np.asarray(out_v)


def _regions_block_vector(reference: dict, candidate: dict) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Body regions both have (``other`` left out): (regions, reference's probability, candidate's), from the
    ``regions`` blocks of the two statistics."""
    from occlu.core.marker_names import REGIONS

    rr, cr = reference.get("regions", {}), candidate.get("regions", {})
    regs = [g for g in REGIONS if g in rr and rr[g].get("samples") and g in cr and cr[g].get("samples")]
    return (regs, np.asarray([rr[g]["occlusion_probability"] for g in regs], np.float64),
            np.asarray([cr[g]["occlusion_probability"] for g in regs], np.float64))


def compare_stats(reference: dict, candidate: dict, eps: float = 1e-3) -> dict:
    """Divergences of ``candidate`` from ``reference`` (both :func:`occlu.analysis.stats.compute_stats` dicts).

    By the reference's level (:func:`occlu.analysis.reference.reference_level`):

    * ``marker``: markers are matched by (normalised) name; only shared markers count;
    * ``region`` (another marker set): the per-marker term ``kl_marker`` is taken over the body regions the two
      share (each region's occlusion probability, normalised) and equals ``kl_region``; ``marker_level`` says so;
    * ``mixed`` (a pool of both): ``kl_marker`` over the pooled markers, ``kl_region`` over the pooled regions.

    Gap histograms must share bin edges.
    """
    from occlu.analysis.reference import reference_level

    level = reference_level(reference)
    ref_names = list(reference["markers"]["names"])
    cand_idx = {n: i for i, n in enumerate(candidate["markers"]["names"])}
    p_all = np.asarray(candidate["markers"]["occlusion_probability"], np.float64)
    s_all = np.asarray(candidate["markers"]["samples"], np.float64)
    if level == "region":
        shared = list(candidate["markers"]["names"])
        regions, r_ref, r_cand = _regions_block_vector(reference, candidate)
        if not regions:
            raise InputError(None, "regions", "the candidate shares no body region with the reference")
        p_cand, s_cand = p_all, s_all
        rate_ref = float(reference["totals"]["missing_frac"])
        p_ref = r_ref
    else:
        shared = [n for n in ref_names if n in cand_idx]
        if not shared:
            raise InputError(None, "markers", "the candidate shares no marker name with the reference")
        ref_idx = {n: i for i, n in enumerate(ref_names)}
        p_ref = np.asarray(reference["markers"]["occlusion_probability"], np.float64)[[ref_idx[n] for n in shared]]
        p_cand = p_all[[cand_idx[n] for n in shared]]
        s_ref = np.asarray(reference["markers"]["samples"], np.float64)[[ref_idx[n] for n in shared]]
        s_cand = s_all[[cand_idx[n] for n in shared]]
        if level == "mixed":
            regions, r_ref, r_cand = _regions_block_vector(reference, candidate)
            rate_ref = float(reference["totals"]["missing_frac"])
        else:
            regions, r_ref = _region_vector(reference, shared)
            _, r_cand = _region_vector(candidate, shared)
            rate_ref = float((p_ref * s_ref).sum() / max(s_ref.sum(), 1.0))
    rate_cand = float((p_cand * s_cand).sum() / max(s_cand.sum(), 1.0))

    e_ref = np.asarray(reference["gap_duration"]["bin_edges"])
    e_cand = np.asarray(candidate["gap_duration"]["bin_edges"])
    if e_ref.shape != e_cand.shape or not np.allclose(e_ref, e_cand):
        raise InputError(None, "gap_duration.bin_edges", "reference and candidate use different gap bins")
    g_ref = np.asarray(reference["gap_duration"]["interior"]["counts"], np.float64)
    g_cand = np.asarray(candidate["gap_duration"]["interior"]["counts"], np.float64)
    o_ref = np.asarray(reference["occluded_ratio"]["counts"], np.float64)
    o_cand = np.asarray(candidate["occluded_ratio"]["counts"], np.float64)
    if o_ref.shape != o_cand.shape:
        raise InputError(None, "occluded_ratio.bin_edges", "reference and candidate use different ratio bins")

    kl_region, js_region = kl_divergence(r_ref, r_cand, eps), js_distance(r_ref, r_cand, eps)
    if level == "region":
        kl_marker, js_marker = kl_region, js_region
    else:
        kl_marker, js_marker = kl_divergence(p_ref, p_cand, eps), js_distance(p_ref, p_cand, eps)
    out = {
        "kl_marker": kl_marker, "js_marker": js_marker,
        "kl_region": kl_region, "js_region": js_region,
        "kl_gap": kl_divergence(g_ref, g_cand, eps), "js_gap": js_distance(g_ref, g_cand, eps),
        "kl_ratio": kl_divergence(o_ref, o_cand, eps), "js_ratio": js_distance(o_ref, o_cand, eps),
        "missing_frac": rate_cand, "reference_missing_frac": rate_ref, "rate_diff": rate_cand - rate_ref,
        "n_interior_gaps": int(g_cand.sum()),
        "median_interior_gap_s": float(candidate["totals"]["interior_gap_s"]["median"] or 0.0),
        "shared_markers": len(shared),
        "marker_level": level,
        # what the plots need
        "marker_names": shared,
        "occlusion_probability": p_cand.tolist(),
        "regions": regions,
        "region_probability": np.asarray(r_cand).tolist(),
        "gap_probabilities": (g_cand / g_cand.sum()).tolist() if g_cand.sum() else [0.0] * len(g_cand),
        "ratio_probabilities": (o_cand / o_cand.sum()).tolist() if o_cand.sum() else [0.0] * len(o_cand),
    }
    out["kl_total"] = out["kl_marker"] + out["kl_gap"]
    return out


def score(row: dict, rank_by: str = "total") -> float:
    if rank_by not in RANK_BY:
        raise InputError(None, "--rank-by", f"must be one of {', '.join(RANK_BY)}, got {rank_by!r}")
    return float(sum(row[k] for k in RANK_BY[rank_by]))


def rank_candidates(rows: list[dict], rank_by: str = "total", top: int = 4, worst: int = 0):
    """Sort rows by score (ties by name). Returns (ranked, best ``top``, worst ``worst`` -- most divergent first);
    a rig is never both selected and worst."""
    ranked = sorted(rows, key=lambda r: (score(r, rank_by), r["name"]))
    best = ranked[:max(0, top)]
    rest = ranked[len(best):]
    bad = list(reversed(rest))[:max(0, worst)]
    return ranked, best, bad


def restrict_captures(captures, names) -> list:
    """The captures with only the markers named in ``names`` (by normalised name), in the captures' order."""
    from occlu.core.capture import Capture

    keep = set(names)
    out = []
    for c in captures:
        cols = [i for i, n in enumerate(c.marker_names) if n in keep]
        if not cols:
            raise InputError(c.source, "markers", "no marker shared with the reference")
        out.append(Capture(marker_names=[c.marker_names[i] for i in cols], positions=c.positions[:, cols],
                           visible=c.visible[:, cols], fps=c.fps, source=c.source,
                           labels=[c.labels[i] for i in cols], units=c.units, up_axis=c.up_axis, name=c.name))
    return out


def stats_like(reference: dict, captures) -> dict:
    """Statistics of ``captures`` on the reference's markers and bins (so :func:`compare_stats` applies): a
    marker-level reference keeps the markers it has, a region-level one the markers in the body regions it has
    (a lower-body capture is compared with the simulation's lower body), a mixed pool every marker in a known
    region."""
    from occlu.analysis.reference import reference_level
    from occlu.analysis.stats import compute_stats
    from occlu.core.marker_names import REGIONS, body_region

    level = reference_level(reference)
    if level == "marker":
        keep = reference["markers"]["names"]
    else:
        regs = set(REGIONS) if level == "mixed" else {
            g for g in REGIONS if reference.get("regions", {}).get(g, {}).get("samples")}
        keep = sorted({n for c in captures for n in c.marker_names if body_region(n) in regs})
    caps = restrict_captures(captures, keep)
    return compute_stats(caps, gap_edges_s=reference["gap_duration"]["bin_edges"],
                         ratio_edges=reference["occluded_ratio"]["bin_edges"])


# ----------------------------------------------------------------------------------------------- simulation
@dataclass
class SelectConfig:
    reference: str | list = "sfu"  # shipped name or stats JSON path; a comma list or a list: several, pooled
    candidates: list[str] = field(default_factory=list)  # rig files, folders, globs, preset names; empty = presets
    motions: list[str] = field(default_factory=list)  # motion files/folders/globs; empty = built-in motions
    fps: float | None = None  # motions are resampled to this rate; None = the reference's frame rate
    window: int = 480  # frames per motion window
    windows_per_motion: int = 1
    max_motions: int | None = None  # use at most this many motions (drawn with the seed)
    bodies: int = 2  # bank bodies the sequences draw from (drawn with the seed)
    seed: int = 0
    random_part: float = 0.0  # Holden occlusion_sigma added on top of the ray tracing (0 = ray-traced only)
    baseline_sigma: float = 0.1  # Holden occlusion_sigma of the random baseline row
    eps: float = 1e-3
    rank_by: str = "total"
    top: int = 4
    worst: int = 0
    marker_layout: str = "production56"
    backend: str = "numba"
    min_cameras: int | None = None
    leave_one_out: bool = False  # also cross-validate the selection over the references (needs >= 2)
    #: the physical model the candidates are simulated with (:meth:`occlu.visibility.physical.SimParams.to_dict`,
    #: ``--sim-params``); None = the centre ray. Its ``layouts`` are not used: the candidates are what is selected
    sim_params: dict | None = None

    def validate(self) -> None:
        if self.rank_by not in RANK_BY:
            raise InputError(None, "--rank-by", f"must be one of {', '.join(RANK_BY)}, got {self.rank_by!r}")
        if self.fps is not None and not self.fps > 0:
            raise InputError(None, "--fps", "must be positive")
        if self.window < 2:
            raise InputError(None, "--window", "must be at least 2 frames")
        if self.windows_per_motion < 1:
            raise InputError(None, "--windows-per-motion", "must be at least 1")
        if self.bodies < 1:
            raise InputError(None, "--bodies", "must be at least 1")
        if self.top < 1 or self.worst < 0:
            raise InputError(None, "--top", "--top must be >= 1 and --worst >= 0")
        if not 0 <= self.random_part <= 0.5 or not 0 < self.baseline_sigma <= 0.5:
            raise InputError(None, "--random-part", "Holden sigmas must lie in [0, 0.5] (baseline > 0)")
        if not self.eps > 0:
            raise InputError(None, "--eps", "must be positive")
        if self.sim_params is not None:
            from occlu.visibility.physical import SimParams

            SimParams.from_dict(self.sim_params, "--sim-params")


def expand_candidates(specs: list[str]) -> list[tuple[str, Path]]:
    """(unique name, rig path) for every candidate: files, folders (their *.yaml / *.yml), globs, preset names."""
    from occlu.cameras.rig import list_rig_presets, resolve_layout
    from occlu.pipeline.plan import unique_name

    if not specs:
        specs = list_rig_presets()
    paths: list[Path] = []
    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            hits = sorted(list(p.glob("*.yaml")) + list(p.glob("*.yml")))
        elif any(ch in spec for ch in "*?["):
            hits = sorted(Path(h) for h in glob.glob(spec) if h.endswith((".yaml", ".yml")))
        else:
            hits = [resolve_layout(spec)]
        if not hits:
            raise InputError(spec, "--candidates", "no rig YAML found")
        for h in hits:
            h = Path(h).resolve()
            if h not in paths:
                paths.append(h)
    used: set[str] = set()
    return [(unique_name(h.stem, used), h) for h in paths]


def layout_spec(path: Path) -> str:
    """What ``generate --layout`` should be given: the preset name for a packaged preset, else the absolute path."""
    from occlu.cameras.rig import RIG_PRESET_DIR

    path = Path(path).resolve()
    return path.stem if path.parent == Path(RIG_PRESET_DIR).resolve() else str(path)


def plan_sample(config: SelectConfig, sources: list[str], rng: np.random.Generator):
    """Load the motions and choose the windows: [(sequence id, motion, start, stop)]."""
    from occlu.pipeline.plan import load_source, source_stem, unique_name

    if config.max_motions is not None and len(sources) > config.max_motions:
        pick = np.sort(rng.choice(len(sources), size=config.max_motions, replace=False))
        sources = [sources[i] for i in pick]
    plan, used = [], set()
    for src in sources:
        motion = load_source(src, config.fps)
        if not motion.source:
            motion.source = src
        stem = unique_name(source_stem(src), used)
        n = motion.num_frames
        if n <= config.window:
            starts = [0]
        else:
            k = min(config.windows_per_motion, n - config.window + 1)
            starts = sorted(int(s) for s in rng.choice(n - config.window + 1, size=k, replace=False))
        for s in starts:
            plan.append((f"{stem}@{s}", motion, s, min(n, s + config.window)))
    return plan


def _captures_of(rec, names) -> "object":
    from occlu.core.capture import Capture

    return Capture(marker_names=names, positions=np.where(rec.visible[..., None], rec.markers, np.nan),
                   visible=rec.visible, fps=rec.fps, source="", name=rec.name)


@dataclass
class Simulation:
    """What :func:`simulate` made: every candidate's (and the random baseline's) simulated takes on one sample."""
    config: "SelectConfig"
    candidates: list  # [(name, rig path)]
    captures: dict  # name -> [Capture]; BASELINE_NAME too
    plan: list  # [(sequence id, motion, start, stop)]
    bodies: list  # bank names
    frames: int
    seconds: float


def reference_fps(references: list[tuple[str, dict]]) -> float:
    """The simulation rate when --fps is not given: the first reference's frame rate (its highest if it has
    several takes)."""
    rates = sorted({float(i.get("fps", 0)) for i in references[0][1].get("inputs", []) if i.get("fps")})
    return rates[-1] if rates else DEFAULT_FPS


def simulate(config: SelectConfig, progress: bool = False, references: list | None = None) -> Simulation:
    """Simulate every candidate rig (ray tracing) and the Holden random baseline on one motion sample."""
    from tqdm import tqdm

    from occlu.body.bank import list_bodies
    from occlu.cameras.rig import load_rig
    from occlu.pipeline.plan import BUILTIN_PREFIX, GenerateConfig, expand_motions, sequence_seed
    from occlu.pipeline.resources import Resources
    from occlu.pipeline.sequence import run_sequence
    from occlu.core.marker_names import normalise_labels
    from occlu.analysis.reference import load_references

    config.validate()
    t0 = time.perf_counter()
    if config.fps is None:
        refs = references if references is not None else load_references(config.reference)
        config = SelectConfig(**{**asdict(config), "fps": reference_fps(refs)})
    cands = expand_candidates(list(config.candidates))
    for name, path in cands:
        load_rig(path)  # validate before any work
    if config.motions:
        sources = expand_motions(list(config.motions))
    else:
        from occlu.motion.builtin import list_builtin
        sources = [BUILTIN_PREFIX + n for n in list_builtin()]
    rng = np.random.default_rng(sequence_seed(config.seed, "kl-select"))
    bank = list_bodies()
    bodies = sorted(rng.choice(len(bank), size=min(config.bodies, len(bank)), replace=False).tolist())
    plan = plan_sample(config, sources, rng)

    common = dict(marker_layout=config.marker_layout, bodies=[str(b) for b in bodies], fps=config.fps,
                  seed=config.seed, backend=config.backend, min_cameras=config.min_cameras)
    sim = None
    if config.sim_params is not None:
        from occlu.visibility.physical import SimParams

        sim = SimParams.from_dict(config.sim_params, "--sim-params").to_dict()
        sim.pop("layouts", None)  # the candidates are what is being selected
    if config.random_part > 0:
        ray_cfg = GenerateConfig(layouts=[n for n, _ in cands], occlusion="both", **common, sim_params=sim,
                                 corruption={"occlusion_sigma": config.random_part, "shift_sigma": 0.0})
    else:
        ray_cfg = GenerateConfig(layouts=[n for n, _ in cands], occlusion="raytrace", **common, sim_params=sim)
    rand_cfg = GenerateConfig(layouts=[cands[0][0]], occlusion="random", **common,
                              corruption={"occlusion_sigma": config.baseline_sigma, "shift_sigma": 0.0})
    ray_res = Resources(ray_cfg, {n: str(p) for n, p in cands})
    rand_res = Resources(rand_cfg, {cands[0][0]: str(cands[0][1])})
    names = normalise_labels(ray_res.layout.names)

    caps: dict[str, list] = {n: [] for n, _ in cands}
    caps[BASELINE_NAME] = []
    frames = sum(b - a for _, _, a, b in plan)
    bar = tqdm(total=frames * (len(cands) + 1), desc="kl-select", unit="frame", disable=not progress,
               file=sys.stderr, smoothing=0.1)
    for sid, motion, a, b in plan:  # sequence outer: one body at a time keeps the visibility cache small
        for name, _ in cands:
            rec, _st = run_sequence(ray_res, motion, sid, a, b, name)
            caps[name].append(_captures_of(rec, names))
            bar.update(b - a)
        rec, _st = run_sequence(rand_res, motion, sid, a, b, cands[0][0])
        caps[BASELINE_NAME].append(_captures_of(rec, names))
        bar.update(b - a)
    bar.close()
    return Simulation(config=config, candidates=cands, captures=caps, plan=plan, bodies=[bank[i] for i in bodies],
                      frames=int(frames), seconds=time.perf_counter() - t0)


def score_captures(reference: dict, captures, eps: float = 1e-3) -> dict:
    """:func:`compare_stats` of simulated takes against one reference (statistics on the reference's terms)."""
    return compare_stats(reference, stats_like(reference, captures), eps)


_SCORES = ("kl_total", "kl_marker", "kl_region", "kl_gap", "kl_ratio", "js_marker", "js_region", "js_gap",
           "js_ratio", "missing_frac", "reference_missing_frac", "rate_diff", "marker_level")


def _scores(row: dict) -> dict:
    return {k: row[k] for k in _SCORES if k in row}


def reference_block(name: str, reference: dict, row: dict) -> dict:
    """What the selection JSON keeps of one reference (or the pool): its own side of ``row`` (a
    :func:`compare_stats` result against it), for tables and plots."""
    from occlu.analysis.reference import reference_level

    level = reference_level(reference)
    ref_p = np.asarray(reference["markers"]["occlusion_probability"], np.float64)
    ref_names = list(reference["markers"]["names"])
    if level == "region":
        names, probs = ref_names, ref_p.tolist()
    else:
        names = row["marker_names"]
        probs = [float(ref_p[ref_names.index(n)]) for n in names]
    rr = reference.get("regions", {})
    g = np.asarray(reference["gap_duration"]["interior"]["counts"], np.float64)
    o = np.asarray(reference["occluded_ratio"]["counts"], np.float64)
    if level == "marker":
        _, ref_r = _region_vector(reference, names)
        ref_r = ref_r.tolist()
    else:
        ref_r = [float(rr[r]["occlusion_probability"]) for r in row["regions"]]
    return {
        "name": name,
        "level": level,
        "provenance": reference.get("provenance"),
        "missing_frac": row["reference_missing_frac"],
        "frames": int(reference["totals"].get("frames", 0)),
        "n_interior_gaps": int(reference["totals"].get("n_interior_gaps", int(g.sum()))),
        "marker_names": names,
        "occlusion_probability": probs,
        "regions": list(row["regions"]),
        "region_probability": ref_r,
        "gap_bin_edges_s": list(reference["gap_duration"]["bin_edges"]),
        "gap_probabilities": (g / g.sum()).tolist() if g.sum() else [0.0] * len(g),
        "ratio_bin_edges": list(reference["occluded_ratio"]["bin_edges"]),
        "ratio_probabilities": (o / o.sum()).tolist() if o.sum() else [0.0] * len(o),
    }


def score_simulation(sim: Simulation, references: list[tuple[str, dict]], rank_by: str = "total", top: int = 4,
                     worst: int = 0, eps: float = 1e-3, reference_name: str | None = None) -> dict:
    """Rank the simulated candidates against ``references`` (one, or several pooled with
    :func:`occlu.analysis.reference.pool_references`) and score every candidate, the selected mix and the random
    baseline against the pool and against each reference. Returns the parts of the selection JSON that depend on
    the references: reference, references, selected, worst, mix, baseline, candidates."""
    from occlu.analysis.reference import pool_references
    from occlu.cameras.rig import load_rig

    pooled = pool_references(references) if len(references) > 1 else references[0][1]
    pooled_name = reference_name or "+".join(n for n, _ in references)
    caps = sim.captures

    def per_ref(captures) -> dict:
        return {n: _scores(score_captures(r, captures, eps)) for n, r in references}

    rows = []
    for name, path in sim.candidates:
        row = {"name": name, "layout": layout_spec(path), "cameras": len(load_rig(path).cameras),
               **score_captures(pooled, caps[name], eps)}
        row["score"] = score(row, rank_by)
        row["per_reference"] = per_ref(caps[name])
        rows.append(row)
    baseline = {"name": BASELINE_NAME, "layout": None, "occlusion_sigma": sim.config.baseline_sigma,
                **score_captures(pooled, caps[BASELINE_NAME], eps)}
    baseline["score"] = score(baseline, rank_by)
    baseline["per_reference"] = per_ref(caps[BASELINE_NAME])
    ranked, best, bad = rank_candidates(rows, rank_by, top, worst)
    for i, r in enumerate(ranked):
        r["rank"] = i + 1
    mix_caps = [c for r in best for c in caps[r["name"]]]
    mix = {"name": MIX_NAME, "layouts": [r["layout"] for r in best], **score_captures(pooled, mix_caps, eps)}
    mix["score"] = score(mix, rank_by)
    mix["per_reference"] = per_ref(mix_caps)

    blocks = []
    for n, r in references:
        blocks.append(reference_block(n, r, score_captures(r, mix_caps, eps)))
    return {
        "reference": reference_block(pooled_name, pooled, ranked[0]),
        "references": blocks,
        "selected": [_brief(r) for r in best],
        "worst": [_brief(r) for r in bad],
        "mix": mix,
        "baseline": baseline,
        "candidates": ranked,
    }


def leave_one_out(sim: Simulation, references: list[tuple[str, dict]], rank_by: str = "total", top: int = 4,
                  eps: float = 1e-3) -> list[dict]:
    """For each reference held out: select the best ``top`` rigs against the pool of the others, and score that
    selection's mix -- and the Holden random baseline -- on the held-out reference (cross-validation of the
    selection). Rows: held_out, level, selected_on, selected, selected_mix {scores}, random {scores},
    ratio_total = mix kl_total / random kl_total."""
    from occlu.analysis.reference import pool_references

    if len(references) < 2:
        raise InputError(None, "--leave-one-out", "needs at least two references")
    out = []
    for k, (held, ref) in enumerate(references):
        others = [references[i] for i in range(len(references)) if i != k]
        pool = pool_references(others) if len(others) > 1 else others[0][1]
        rows = []
        for name, path in sim.candidates:
            row = {"name": name, **score_captures(pool, sim.captures[name], eps)}
            row["score"] = score(row, rank_by)
            rows.append(row)
        _, best, _ = rank_candidates(rows, rank_by, top, 0)
        mix_caps = [c for r in best for c in sim.captures[r["name"]]]
        mix = _scores(score_captures(ref, mix_caps, eps))
        rnd = _scores(score_captures(ref, sim.captures[BASELINE_NAME], eps))
        from occlu.analysis.reference import reference_level
        out.append({"held_out": held, "level": reference_level(ref), "selected_on": [n for n, _ in others],
                    "selected": [r["name"] for r in best], "selected_mix": mix, "random": rnd,
                    "ratio_total": mix["kl_total"] / rnd["kl_total"] if rnd["kl_total"] > 0 else None})
    return out


def run_selection(config: SelectConfig, progress: bool = False) -> dict:
    """Simulate every candidate (and the random baseline) on one motion sample, compare with the reference(s),
    rank. ``config.reference``: one name/path, a comma list, or a list -- several are pooled for the ranking and
    each scored on its own (``per_reference``); ``config.leave_one_out`` adds the cross-validation table.

    Returns the selection dict written as selection.json (docs/kl_select.md).
    """
    from occlu.analysis.reference import load_references

    config.validate()
    t0 = time.perf_counter()
    references = load_references(config.reference)
    sim = simulate(config, progress=progress, references=references)
    config = sim.config
    ref_name = config.reference if isinstance(config.reference, str) else ",".join(config.reference)
    scored = score_simulation(sim, references, config.rank_by, config.top, config.worst, config.eps,
                              reference_name=ref_name)
    sample = [{"sequence": sid, "source": m.source, "start": int(a), "stop": int(b)} for sid, m, a, b in sim.plan]
    out = {
        "kind": SELECTION_KIND,
        "version": SELECTION_VERSION,
        "config": asdict(config),
        "rank_by": config.rank_by,
        "score_terms": list(RANK_BY[config.rank_by]),
        "reference": scored["reference"],
        "references": scored["references"],
        "sample": {"sequences": sample, "frames": sim.frames, "fps": config.fps, "bodies": sim.bodies},
        "selected": scored["selected"],
        "worst": scored["worst"],
        "mix": scored["mix"],
        "baseline": scored["baseline"],
        "candidates": scored["candidates"],
    }
    if config.leave_one_out:
        out["leave_one_out"] = leave_one_out(sim, references, config.rank_by, config.top, config.eps)
    out["seconds"] = round(time.perf_counter() - t0, 2)
    return out


_BRIEF = ("rank", "name", "layout", "cameras", "score", "kl_total", "kl_marker", "kl_region", "kl_gap", "kl_ratio",
          "js_marker", "js_region", "js_gap", "js_ratio", "missing_frac", "rate_diff")


def _brief(row: dict) -> dict:
    return {k: row[k] for k in _BRIEF if k in row}


def selection_table(result: dict) -> str:
    """A plain-text ranking table (what the CLI prints)."""
    lines = [f"{'rank':>4} {'candidate':<22} {'cams':>4} {'KL tot':>7} {'KL mrk':>7} {'KL reg':>7} {'KL gap':>7} "
             f"{'KL rat':>7} {'JS mrk':>6} {'JS gap':>6} {'occl %':>7}"]

    def line(tag, r):
        return (f"{tag:>4} {r['name'][:22]:<22} {str(r.get('cameras', '-')):>4} {r['kl_total']:7.3f} "
                f"{r['kl_marker']:7.3f} {r['kl_region']:7.3f} {r['kl_gap']:7.3f} {r['kl_ratio']:7.3f} "
                f"{r['js_marker']:6.3f} {r['js_gap']:6.3f} {100 * r['missing_frac']:7.2f}")

    sel = {r["name"] for r in result["selected"]}
    bad = {r["name"] for r in result["worst"]}
    for r in result["candidates"]:
        mark = "*" if r["name"] in sel else ("w" if r["name"] in bad else "")
        lines.append(line(f"{r['rank']}{mark}", r))
    lines.append(line("mix", result["mix"]))
    lines.append(line("rnd", result["baseline"]))
    lines.append(f"{'ref':>4} {result['reference']['name'][:22]:<22} {'':>4} {'':>7} {'':>7} {'':>7} {'':>7} {'':>7} "
                 f"{'':>6} {'':>6} {100 * result['reference']['missing_frac']:7.2f}")
    refs = result.get("references") or []
    if len(refs) > 1:
        lines.append("")
        lines.append(per_reference_table(result))
    if result.get("leave_one_out"):
        lines.append("")
        lines.append(leave_one_out_table(result["leave_one_out"]))
    return "\n".join(lines)


def per_reference_table(result: dict) -> str:
    """KL total (marker + gap; region + gap for region-level references) of every row against every reference,
    and the mean over references."""
    refs = [r["name"] for r in result["references"]]
    w = max(7, max(len(n) for n in refs[:12]) + 1)
    head = f"{'KL total per reference':<27}" + "".join(f"{n[:w - 1]:>{w}}" for n in refs) + f"{'mean':>{w}}"
    lines = [head, f"{'(level)':<27}" + "".join(f"{r['level'][:w - 1]:>{w}}" for r in result["references"])]
    rows = [(r["name"], r) for r in result["candidates"]] + [("mix", result["mix"]), ("rnd " + BASELINE_NAME,
                                                                                     result["baseline"])]
    for tag, r in rows:
        pr = r.get("per_reference", {})
        vals = [pr[n]["kl_total"] for n in refs if n in pr]
        lines.append(f"{tag[:27]:<27}" + "".join(f"{pr[n]['kl_total']:{w}.3f}" if n in pr else f"{'-':>{w}}"
                                                 for n in refs) + (f"{np.mean(vals):{w}.3f}" if vals else ""))
    return "\n".join(lines)


def leave_one_out_table(rows: list[dict]) -> str:
    """The cross-validation table: per held-out reference, the mix selected on the others vs Holden random."""
    lines = [f"{'held out':<16} {'level':<7} {'selected on the others':<34} {'KL mrk':>7} {'KL gap':>7} "
             f"{'KL tot':>7} | {'rnd mrk':>7} {'rnd gap':>7} {'rnd tot':>7} {'tot/rnd':>7}"]
    for r in rows:
        m, a = r["selected_mix"], r["random"]
        ratio = f"{r['ratio_total']:7.2f}" if r["ratio_total"] is not None else f"{'-':>7}"
        lines.append(f"{r['held_out'][:16]:<16} {r['level'][:7]:<7} {','.join(r['selected'])[:34]:<34} "
                     f"{m['kl_marker']:7.3f} {m['kl_gap']:7.3f} {m['kl_total']:7.3f} | {a['kl_marker']:7.3f} "
                     f"{a['kl_gap']:7.3f} {a['kl_total']:7.3f} {ratio}")
    return "\n".join(lines)


def write_json_atomic(obj, path: str | os.PathLike) -> Path:
    from occlu.core.atomic import write_json

    return write_json(path, obj)
