"""Fit the physical model's parameters to real captures' occlusion statistics (``cmu-occlu calibrate``, issue 14).

The objective is the KL that ``kl-select`` reports: for each training reference, ``kl_total = kl_marker + kl_gap``
of :func:`occlu.analysis.kl_select.compare_stats` between the reference's statistics and those of the simulated
motion sample; the fit minimises the mean over the training references. A reference that shares no marker name
with the simulated layout (lab-specific labels) counts with its gap term only. ``objective="all"`` adds the
per-frame occluded-ratio KL, ``"rate"`` also |log(simulated / real missing share)| (:data:`OBJECTIVES`). A
reference may be scored on motions of its own (``reference_motions``: a jog capture against simulated jogs).

What is searched (:data:`SPACE`): the marker model (rays, the share that must get through, the maximum angle to
the skin normal), the 2D merge distance, the rig family (one of the given rigs, or all of them with each sequence
on one: the way ``generate`` draws layouts) and the flicker process (rate, median and spread of the drop-out
durations, the boost where a marker has just enough cameras). The floor stays on and the sphere radius at the
rig's value (neither moved the KL in the measurements of docs/visibility.md).

Cheap evaluations: the motion sample (a few windows of a few motions, :func:`occlu.analysis.kl_select.plan_sample`)
is posed once -- markers, skin normals and the occluder mesh per frame are kept -- and the ray tracing of each
(geometry, rig, sequence) is cached, so a candidate that changes only the flicker costs a statistics pass. Flicker
draws come from generators seeded by the sequence id (common random numbers: two candidates differ by their
parameters, not by their luck).

Search: a budgeted evolutionary search, seeded: a first generation of random candidates (the first two are the
physical defaults and the centre-ray model), then each generation mutates the best ones found so far. Every
evaluation is appended to a JSON state file; ``resume`` replays the search from its seed, reading the scores already
in the file, so an interrupted fit goes on where it stopped and ends where an uninterrupted one would.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError
from occlu.visibility.physical import FlickerModel, MarkerModel, SimParams

STATE_KIND = "cmu-occlu calibrate state"

#: the search space: name -> ("choice", values) | ("log", lo, hi) | ("lin", lo, hi)
SPACE: dict[str, tuple] = {
    "rays": ("choice", (1, 3, 5, 7)),
    "min_fraction": ("choice", (0.2, 0.4, 0.6, 0.8, 1.0)),
    "max_normal_angle_deg": ("choice", (40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0, 120.0, 180.0)),
    "merge_px": ("choice", (0.0, 2.0, 4.0, 8.0)),
    "rig": ("choice", None),  # filled per run: 0..len(rigs)-1 one rig, len(rigs) = all of them
    "flicker_rate": ("log", 0.01, 3.0),
    "flicker_median_s": ("log", 0.002, 0.1),
    "flicker_sigma": ("lin", 0.05, 2.5),
    "flicker_boost": ("log", 1.0, 30.0),
}
#: what is minimised (per reference, then the mean): kl-select's rank-by terms. ``total`` is blind to how many
#: markers are lost (both of its terms are shapes); ``all`` adds the per-frame occluded-ratio histogram, which sees
#: the rate (docs/visibility.md: fitted on ``total`` alone the model loses 30 % of the markers)
#: ``rate`` adds ``abs_log_rate``, |log(simulated missing share / the reference's)|: the per-marker and gap terms
#: are shapes and the ratio term sees the rate only weakly (fitted on ``all`` the model lost 5-10 % of the
#: marker-frames against 0.7-3 % in the captures); a rate off by a factor of 2 costs log 2 = 0.69, of the size of
#: the KL terms, and the penalty is symmetric in over- and under-loss
OBJECTIVES = {"total": ("kl_marker", "kl_gap"), "all": ("kl_marker", "kl_gap", "kl_ratio"),
              "rate": ("kl_marker", "kl_gap", "kl_ratio", "abs_log_rate")}
#: the floor of the missing shares in ``abs_log_rate`` (a capture that loses nothing does not give an infinite ratio)
RATE_FLOOR = 1e-3
#: where the search starts (with the centre-ray model beside it): a first-principles guess made before any fit,
#: not the measured defaults of :meth:`SimParams.physical` -- those were fitted on every shipped reference, so a
#: leave-one-out fold starting from them would have seen the reference it is scored on
SEARCH_START = {"marker": dict(rays=5, min_fraction=0.6, max_normal_angle_deg=85.0, floor=True),
                "flicker": dict(rate=0.3, median_s=0.0125, sigma=0.9, max_s=0.25, marginal_boost=4.0)}


@dataclass
class CalibrateConfig:
    references: list[str]  # training references (shipped names or stats JSON paths)
    holdout: list[str] = field(default_factory=list)  # scored with the fitted parameters, never fitted on
    rigs: list[str] = field(default_factory=lambda: ["rig4", "rig6", "floor8", "rig8"])  # the rig family
    motions: list[str] = field(default_factory=list)  # empty = the built-in motions
    max_motions: int | None = 6
    window: int = 240
    windows_per_motion: int = 1
    bodies: int = 2
    fps: float | None = 120.0  # None: the highest frame rate of the references
    seed: int = 0
    budget: int = 60  # evaluations
    population: int = 8
    objective: str = "all"  # kl-select's --rank-by terms: "total" (marker + gap) or "all" (+ the occluded ratio)
    rate_weight: float = 1.0  # with objective "rate": the weight of |log(simulated / real missing share)|
    eps: float = 1e-3
    marker_layout: str = "production56"
    backend: str = "numba"
    #: reference -> its own motions (files, folders, globs): that reference is scored on the sequences of these
    #: motions only (``max_motions`` drawn from them), the others on ``motions`` -- a jog compared with jogs
    reference_motions: dict = field(default_factory=dict)
    #: both upper arms turned this far away from the trunk in every posed frame (a pose experiment, issue 14:
    #: the retargeted CMU arms hang 7-8 deg closer to the trunk's side than the real subject's on the same take)
    arm_abduction_deg: float = 0.0

    def validate(self) -> None:
        if not self.references:
            raise InputError(None, "--reference", "give at least one reference to fit on")
        if set(self.references) & set(self.holdout):
            raise InputError(None, "--holdout", "a held-out reference cannot also be fitted on")
        if not self.rigs:
            raise InputError(None, "--rigs", "give at least one rig")
        if self.budget < 1 or self.population < 2:
            raise InputError(None, "--budget", "--budget must be >= 1 and --population >= 2")
        if self.window < 2 or self.bodies < 1 or self.windows_per_motion < 1:
            raise InputError(None, "--window", "--window >= 2, --bodies >= 1, --windows-per-motion >= 1")
        if self.fps is not None and not self.fps > 0:
            raise InputError(None, "--fps", "must be positive")
        if not (math.isfinite(self.rate_weight) and self.rate_weight >= 0):
            raise InputError(None, "--rate-weight", f"must be >= 0, got {self.rate_weight}")
        if not (math.isfinite(self.arm_abduction_deg) and -45.0 <= self.arm_abduction_deg <= 45.0):
            raise InputError(None, "--arm-abduction", f"must be within -45..45 degrees, got {self.arm_abduction_deg}")
        for ref, specs in self.reference_motions.items():
            if ref not in self.references and ref not in self.holdout:
                raise InputError(None, "--reference-motions", f"{ref!r} is neither a --reference nor a --holdout")
            if not specs:
                raise InputError(None, "--reference-motions", f"{ref}: no motions given")
        if self.objective not in OBJECTIVES:
            raise InputError(None, "--objective", f"must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")

    def digest(self) -> str:
        """What the state file must match to be resumed (everything but the budget)."""
        d = asdict(self)
        d.pop("budget")
        d.pop("holdout")
        if d.get("rate_weight") == 1.0:
            d.pop("rate_weight", None)
        if not d.get("reference_motions"):
            d.pop("reference_motions", None)
        if not d.get("arm_abduction_deg"):
            d.pop("arm_abduction_deg", None)  # state files written before the option stay resumable
        d["start"] = SEARCH_START
        d["space"] = {k: list(v[1:]) if v[1] is not None else None for k, v in SPACE.items()}
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


# --------------------------------------------------------------------------------------------------- the space
def decode(x: dict, rigs: list[str], base: SimParams | None = None) -> SimParams:
    """Parameters (values as in :data:`SPACE`) -> :class:`SimParams` with the rig family as ``layouts``."""
    base = base or SimParams.physical()
    r = int(x["rig"])
    layouts = tuple(rigs) if r >= len(rigs) else (rigs[r],)
    marker = MarkerModel(radius=base.marker.radius, rays=int(x["rays"]), ring=base.marker.ring,
                         min_fraction=float(x["min_fraction"]),
                         max_normal_angle_deg=float(x["max_normal_angle_deg"]), floor=base.marker.floor,
                         floor_height=base.marker.floor_height)
    flicker = FlickerModel(rate=round(float(x["flicker_rate"]), 5), median_s=round(float(x["flicker_median_s"]), 6),
                           sigma=round(float(x["flicker_sigma"]), 4), max_s=base.flicker.max_s,
                           marginal_boost=round(float(x["flicker_boost"]), 4))
    return SimParams(marker=marker, flicker=flicker, merge_px=float(x["merge_px"]) or None,
                     min_marker_px=base.min_marker_px, layouts=layouts)


def encode(params: SimParams, rigs: list[str]) -> dict:
    """The inverse of :func:`decode` (choices snapped to the nearest allowed value)."""
    def snap(name, v):
        vals = SPACE[name][1]
        return vals[int(np.argmin([abs(float(a) - float(v)) for a in vals]))]

    lay = list(params.layouts)
    rig = rigs.index(lay[0]) if len(lay) == 1 and lay[0] in rigs else len(rigs)
    f = params.flicker
    return {"rays": snap("rays", params.marker.rays), "min_fraction": snap("min_fraction", params.marker.min_fraction),
            "max_normal_angle_deg": snap("max_normal_angle_deg", params.marker.max_normal_angle_deg),
            "merge_px": snap("merge_px", params.merge_px or 0.0), "rig": rig,
            "flicker_rate": float(np.clip(f.rate, *SPACE["flicker_rate"][1:])) if f.rate > 0
            else SPACE["flicker_rate"][1],
            "flicker_median_s": float(np.clip(f.median_s, *SPACE["flicker_median_s"][1:])),
            "flicker_sigma": float(np.clip(f.sigma, *SPACE["flicker_sigma"][1:])),
            "flicker_boost": float(np.clip(f.marginal_boost, *SPACE["flicker_boost"][1:]))}


def _choices(name: str, n_rigs: int):
    return tuple(range(n_rigs + 1)) if name == "rig" else SPACE[name][1]


def random_point(rng: np.random.Generator, n_rigs: int) -> dict:
    x = {}
    for name, spec in SPACE.items():
        if spec[0] == "choice":
            ch = _choices(name, n_rigs)
            x[name] = ch[int(rng.integers(len(ch)))]
        elif spec[0] == "log":
            x[name] = float(np.clip(math.exp(rng.uniform(math.log(spec[1]), math.log(spec[2]))), spec[1], spec[2]))
        else:
            x[name] = float(rng.uniform(spec[1], spec[2]))
    return x


def mutate(x: dict, rng: np.random.Generator, n_rigs: int, scale: float = 0.15, p_choice: float = 0.25) -> dict:
    """A neighbour of ``x``: each choice redrawn with probability ``p_choice`` (to a neighbouring value), each
    continuous value moved by a normal step of ``scale`` of its (log) range."""
    y = dict(x)
    for name, spec in SPACE.items():
        if spec[0] == "choice":
            if rng.random() < p_choice:
                ch = _choices(name, n_rigs)
                i = ch.index(x[name]) if x[name] in ch else 0
                j = i + (1 if rng.random() < 0.5 else -1) if name != "rig" else int(rng.integers(len(ch)))
                y[name] = ch[int(np.clip(j, 0, len(ch) - 1))]
        else:
            lo, hi = spec[1], spec[2]
            if spec[0] == "log":
                a, b, v = math.log(lo), math.log(hi), math.log(x[name])
                y[name] = float(np.clip(math.exp(v + scale * (b - a) * rng.standard_normal()), lo, hi))
            else:
                y[name] = float(np.clip(x[name] + scale * (hi - lo) * rng.standard_normal(), lo, hi))
    return y


# --------------------------------------------------------------------------------------------------- the sample
class _Recorder:
    """Stands in for a tracer in :func:`occlu.pipeline.sequence.simulate`: keeps what it is called with."""

    model = MarkerModel(rays=2)  # any non-centre-ray model: simulate then passes the skin normals

    def __init__(self):
        self.markers, self.verts, self.normals = [], [], []

    def __call__(self, markers, verts, merge_px=None, normals=None, **_):
        self.markers.append(np.array(markers, np.float32))
        self.verts.append(np.array(verts, np.float32))
        self.normals.append(np.array(normals, np.float32))
        return np.zeros(markers.shape[:2], np.uint8)


@dataclass
class Posed:
    """One sequence of the sample, posed once: what every tracer needs."""

    sid: str
    markers: np.ndarray  # (T, M, 3) float32
    normals: np.ndarray  # (T, M, 3) float32
    verts: np.ndarray  # (T, V, 3) float32, the occluder mesh
    rest: np.ndarray  # (V, 3) its rest vertices
    faces: np.ndarray
    fps: float
    group: str | None = None  # the reference whose own motions these are (None: the common sample)


class Sample:
    """The motion sample posed once, its ray tracing cached per (geometry, rig, sequence)."""

    def __init__(self, config: CalibrateConfig, progress: bool = False):
        from occlu.analysis.kl_select import SelectConfig, expand_candidates, layout_spec, plan_sample
        from occlu.body.bank import list_bodies
        from occlu.cameras.rig import load_rig
        from occlu.core.marker_names import normalise_labels
        from occlu.pipeline.plan import BUILTIN_PREFIX, GenerateConfig, expand_motions, sequence_seed
        from occlu.pipeline.resources import Resources
        from occlu.pipeline.sequence import draw_subject, place_layout, prepare_target, simulate

        self.config = config
        # rig files, folders of them (sample-rigs), globs or preset names; each rig is named as generate --layout
        # takes it (the preset name, or the absolute path of a file)
        self.rig_paths = {}
        for _name, path in expand_candidates(list(config.rigs)):
            load_rig(path)  # validates
            self.rig_paths[layout_spec(path)] = str(path)
        groups: list[tuple[str | None, list[str]]] = []
        if config.motions or not all(r in config.reference_motions for r in config.references + config.holdout):
            if config.motions:
                sources = expand_motions(list(config.motions))
            else:
                from occlu.motion.builtin import list_builtin

                sources = [BUILTIN_PREFIX + n for n in list_builtin()]
            groups.append((None, sources))
        for ref in sorted(config.reference_motions):
            groups.append((ref, expand_motions(list(config.reference_motions[ref]))))
        rng = np.random.default_rng(sequence_seed(config.seed, "calibrate"))
        bank = list_bodies()
        bodies = sorted(rng.choice(len(bank), size=min(config.bodies, len(bank)), replace=False).tolist())
        sel = SelectConfig(fps=config.fps, window=config.window, windows_per_motion=config.windows_per_motion,
                           max_motions=config.max_motions, seed=config.seed)
        plan, group_of = [], {}
        for gname, srcs in groups:
            r = rng if gname is None else np.random.default_rng(sequence_seed(config.seed, "calibrate:" + gname))
            for sid, m, a, b in plan_sample(sel, srcs, r):
                sid = sid if gname is None else f"{gname}/{sid}"
                plan.append((sid, m, a, b))
                group_of[sid] = gname
        self.groups = sorted({g for g in group_of.values() if g is not None})
        gen = GenerateConfig(layouts=list(self.rig_paths), occlusion="raytrace", marker_layout=config.marker_layout,
                             bodies=[str(b) for b in bodies], fps=config.fps, seed=config.seed,
                             backend=config.backend)
        self.res = Resources(gen, self.rig_paths)
        self.rigs = self.res.rigs
        self.names = normalise_labels(self.res.layout.names)
        self.bodies = [bank[i] for i in bodies]
        self.plan = [(sid, m.source, a, b) for sid, m, a, b in plan]
        self.posed: list[Posed] = []
        for sid, motion, a, b in plan:
            seed = sequence_seed(config.seed, sid)
            r = np.random.default_rng(seed)
            body, yaw = draw_subject(self.res, r)
            target = prepare_target(self.res, motion, a, b, body, yaw, sid)
            placed = place_layout(self.res, body, r)
            occ, inflate = self.res.occluder(body)
            rec = _Recorder()
            G = target.global_transforms()
            if config.arm_abduction_deg:
                from occlu.motion.ops import abduct_arms

                G = abduct_arms(G, _canonical_names(body), body.skeleton.parents, config.arm_abduction_deg)
            simulate(self.res, body, target, G, placed, rec, occluder=occ, inflate=inflate)
            mesh = occ or body
            self.posed.append(Posed(sid, np.concatenate(rec.markers), np.concatenate(rec.normals),
                                    np.concatenate(rec.verts), np.asarray(mesh.rest_vertices), np.asarray(mesh.faces),
                                    float(target.fps), group_of[sid]))
        self.frames = int(sum(p.markers.shape[0] for p in self.posed))
        self._tracers: dict = {}
        self._counts: dict = {}
        self.traced_frames = 0

    def family(self, params: SimParams) -> list[str]:
        return list(params.layouts) if params.layouts else list(self.rig_paths)[:1]

    def rig_of(self, i: int, family: list[str]) -> str:
        """The rig sequence ``i`` is simulated with: one of the family, drawn by the sequence id."""
        if len(family) == 1:
            return family[0]
        from occlu.pipeline.plan import sequence_seed

        r = np.random.default_rng(sequence_seed(self.config.seed, "layout:" + self.posed[i].sid))
        return family[int(r.integers(len(family)))]

    def counts(self, i: int, rig: str, marker: MarkerModel, merge_px: float | None) -> np.ndarray:
        """(T, M) camera counts of sequence ``i`` with ``rig`` and the marker model (cached)."""
        from dataclasses import replace

        from occlu.visibility import make_visibility

        marker = replace(marker, min_fraction=marker.need / marker.rays)  # same decision, same cache entry
        key = (i, rig, marker, merge_px)
        if key not in self._counts:
            p = self.posed[i]
            tkey = (rig, marker, p.verts.shape[1])
            if tkey not in self._tracers:
                self._tracers[tkey] = make_visibility(self.config.backend, self.rigs[rig], p.rest, p.faces,
                                                      model=marker)
            self._counts[key] = self._tracers[tkey](p.markers, p.verts, merge_px=merge_px, normals=p.normals)
            self.traced_frames += p.markers.shape[0]
        return self._counts[key]

    def _members(self, group: str | None) -> list[int]:
        """The sequences a reference is scored on: its own motions' when it has them, else the common sample's."""
        g = group if group in self.groups else None
        return [i for i, p in enumerate(self.posed) if p.group == g]

    def visible(self, params: SimParams, fps: float | None = None, group: str | None = None) -> list:
        """The sample's captures (:class:`occlu.core.capture.Capture`, visibility masks) under ``params``, at
        ``fps`` (default: the simulation's): the ray-traced camera counts are resampled in time (nearest earlier
        simulated frame) and the flicker drawn at that rate, so a reference at another frame rate is compared
        with whole frames of its own (a 200 Hz capture's 5 ms drop-outs)."""
        from occlu.corruption import flicker_mask
        from occlu.pipeline.plan import sequence_seed

        fam = self.family(params)
        out = []
        for i in self._members(group):
            p = self.posed[i]
            rig = self.rig_of(i, fam)
            c = self.counts(i, rig, params.marker, params.merge_px)
            rate = p.fps if fps is None else float(fps)
            if rate != p.fps:
                c = c[_resample_index(c.shape[0], p.fps, rate)]
            mc = self.rigs[rig].min_cameras
            seen = c >= mc
            f = params.flicker
            if f.enabled:
                r = np.random.default_rng(sequence_seed(self.config.seed, f"flicker:{p.sid}@{rate:g}"))
                seen = seen & ~flicker_mask(seen, r, fps=rate, rate=f.rate, median_s=f.median_s, sigma=f.sigma,
                                            max_s=f.max_s, counts=c, min_cameras=mc, marginal_boost=f.marginal_boost)
            out.append(_capture(self.names, seen, rate, p.sid))
        return out

    def holden(self, sigma: float = 0.1, fps: float | None = None, group: str | None = None) -> list:
        """The sample under Holden-style random occlusion (occlusion sigma ``sigma``, no shifts, no cameras), at
        ``fps`` (default: the simulation's; the process is per frame, so it is drawn at that rate)."""
        from occlu.corruption import random_occlusion_and_shift
        from occlu.pipeline.plan import sequence_seed

        out = []
        for i in self._members(group):
            p = self.posed[i]
            rate = p.fps if fps is None else float(fps)
            n = len(_resample_index(p.markers.shape[0], p.fps, rate))
            r = np.random.default_rng(sequence_seed(self.config.seed, f"holden:{p.sid}@{rate:g}"))
            res = random_occlusion_and_shift(np.zeros((n, p.markers.shape[1], 3)), r, visible=np.ones((n, p.markers.shape[1]), bool),
                                             occlusion_sigma=sigma, shift_sigma=0.0)
            out.append(_capture(self.names, res.visible, rate, p.sid))
        return out


def _canonical_names(body) -> list[str]:
    """The body's joint names with the canonical CMU ones where the skeleton maps onto them."""
    from occlu.motion.retarget_maps import resolve_map

    names = list(body.skeleton.names)
    if all(n in names for n in ("Hips", "LeftArm", "RightArm", "Neck")):
        return names
    _, mapping, _ = resolve_map(names, path=getattr(body, "source", None) or body.name)
    back = {src: c for c, src in mapping.items()}
    return [back.get(n, n) for n in names]


def _resample_index(frames: int, fps: float, rate: float) -> np.ndarray:
    """Indices of the ``fps`` frames at the times of ``rate`` frames covering the same take."""
    n = max(1, int(math.floor((frames - 1) * rate / fps)) + 1)
    return np.minimum(frames - 1, np.floor(np.arange(n) * fps / rate + 1e-9).astype(np.int64))


def reference_rate(reference: dict, default: float = 120.0) -> float:
    """A reference's frame rate (the highest of its takes')."""
    rates = [float(i["fps"]) for i in reference.get("inputs", []) if i.get("fps")]
    return max(rates) if rates else default


def _capture(names, visible, fps, sid):
    from occlu.core.capture import Capture

    T, M = visible.shape
    return Capture(marker_names=list(names), positions=np.zeros((T, M, 3)), visible=visible, fps=fps, source="",
                   name=sid)


# --------------------------------------------------------------------------------------------------- scoring
def _signature(reference: dict) -> tuple:
    """What :func:`occlu.analysis.kl_select.stats_like` reads of a reference: two references with the same
    signature get the same statistics of the same captures."""
    from occlu.analysis.reference import reference_level
    from occlu.core.marker_names import REGIONS

    level = reference_level(reference)
    if level == "marker":
        what = tuple(reference["markers"]["names"])
    else:
        what = tuple(g for g in REGIONS if reference.get("regions", {}).get(g, {}).get("samples"))
    return (level, what, tuple(reference["gap_duration"]["bin_edges"]), tuple(reference["occluded_ratio"]["bin_edges"]))


def score_many(references: dict[str, dict], captures, eps: float = 1e-3, grouped: bool = False) -> dict[str, dict]:
    """:func:`score_against` for several references, the statistics computed once per distinct
    :func:`_signature` and frame rate (marker-level references of one marker set share them). ``captures``: a
    list, or a function of a frame rate giving the captures at that rate (each reference is then compared at
    its own, :func:`reference_rate`); with ``grouped``, a function of (rate, reference name): the reference's own
    motions (:attr:`CalibrateConfig.reference_motions`). Each row also gets ``abs_log_rate`` (see
    :data:`OBJECTIVES`)."""
    from occlu.analysis.kl_select import compare_stats, stats_like

    cache: dict[tuple, dict | None] = {}
    by_rate: dict[float, list] = {}
    out = {}
    for name, ref in references.items():
        group = name if grouped else None
        if callable(captures):
            rate = reference_rate(ref)
            if (rate, group) not in by_rate:
                by_rate[(rate, group)] = captures(rate, name) if grouped else captures(rate)
            caps = by_rate[(rate, group)]
        else:
            rate, caps = None, captures
        sig = _signature(ref) + (rate, group)
        if sig not in cache:
            try:
                cache[sig] = stats_like(ref, caps)
            except InputError:
                cache[sig] = None
        st = cache[sig]
        try:
            row = None if st is None else compare_stats(ref, st, eps)
        except InputError:
            row = None
        out[name] = _summary(row) if row is not None else score_against(ref, caps, eps)
        out[name]["abs_log_rate"] = abs_log_rate(out[name]["missing_frac"], ref)
    return out


def abs_log_rate(missing_frac: float, reference: dict) -> float:
    """|log(simulated missing share / the reference's)|, both floored at :data:`RATE_FLOOR`."""
    ref = float(reference.get("totals", {}).get("missing_frac", 0.0))
    return float(abs(math.log(max(float(missing_frac), RATE_FLOOR) / max(ref, RATE_FLOOR))))


def objective(row: dict, which: str = "all", rate_weight: float = 1.0) -> float:
    """The fitted score of one reference's row: the :data:`OBJECTIVES` terms summed (a missing per-marker term
    counts 0: that reference has only its gaps and ratios), ``abs_log_rate`` times ``rate_weight``."""
    return float(sum((row.get(k) or 0.0) * (rate_weight if k == "abs_log_rate" else 1.0)
                     for k in OBJECTIVES[which]))


def _summary(row: dict) -> dict:
    p = np.asarray(row["occlusion_probability"], np.float64)
    order = np.argsort(-p, kind="stable")[:5]
    top = [(row["marker_names"][i], round(100 * float(p[i]), 1)) for i in order]
    return {"kl_marker": row["kl_marker"], "kl_gap": row["kl_gap"], "kl_total": row["kl_total"],
            "kl_ratio": row.get("kl_ratio"), "marker_level": row.get("marker_level", "marker"),
            "missing_frac": row["missing_frac"], "top5": top}


def score_against(reference: dict, captures: list, eps: float = 1e-3) -> dict:
    """kl-select's comparison of ``captures`` with one reference (:func:`occlu.analysis.kl_select.score_captures`:
    per marker for a production-set reference, per body region for another marker set): ``kl_marker``,
    ``kl_gap``, ``kl_total``, ``marker_level``, the missing share and the top-5 lost markers. A reference that
    shares neither markers nor regions counts with its gap term only (``kl_marker`` None)."""
    from occlu.analysis.kl_select import kl_divergence, score_captures
    from occlu.analysis.stats import compute_stats

    try:
        return _summary(score_captures(reference, captures, eps))
    except InputError:
        pass
    st = compute_stats(captures, gap_edges_s=reference["gap_duration"]["bin_edges"],
                       ratio_edges=reference["occluded_ratio"]["bin_edges"])
    kg = kl_divergence(reference["gap_duration"]["interior"]["counts"], st["gap_duration"]["interior"]["counts"], eps)
    kr = kl_divergence(reference["occluded_ratio"]["counts"], st["occluded_ratio"]["counts"], eps)
    p = np.asarray(st["markers"]["occlusion_probability"])
    order = np.argsort(-p, kind="stable")[:5]
    return {"kl_marker": None, "kl_gap": kg, "kl_total": kg, "kl_ratio": kr, "marker_level": "none",
            "missing_frac": float(st["totals"]["missing_frac"]),
            "top5": [(st["markers"]["names"][i], round(100 * float(p[i]), 1)) for i in order]}


def reference_top5(reference: dict, names: list[str] | None = None) -> list:
    """The five most-lost markers of a reference (of ``names`` when given and shared); for a region-level
    reference its most-lost body regions."""
    from occlu.analysis.reference import reference_level

    if reference_level(reference) == "region":
        regs = [(g, float(v["occlusion_probability"])) for g, v in reference.get("regions", {}).items()
                if v.get("samples")]
        return [(g, round(100 * p, 1)) for g, p in sorted(regs, key=lambda r: -r[1])[:5]]
    n = list(reference["markers"]["names"])
    p = np.asarray(reference["markers"]["occlusion_probability"], np.float64)
    keep = [i for i, x in enumerate(n) if names is None or x in names] or list(range(len(n)))
    order = sorted(keep, key=lambda i: -p[i])[:5]
    return [(n[i], round(100 * float(p[i]), 1)) for i in order]


def _load_refs(specs: list[str]) -> dict[str, dict]:
    """spec -> statistics (:func:`occlu.analysis.reference.load_references`: each checked usable)."""
    from occlu.analysis.reference import load_references

    return {s: load_references([s])[0][1] for s in specs}


# --------------------------------------------------------------------------------------------------- the search
def _state_read(path: Path | None, digest: str) -> list[dict]:
    if path is None or not path.is_file():
        return []
    try:
        st = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise InputError(path, None, "not a calibrate state file (invalid JSON)") from None
    if not isinstance(st, dict) or st.get("kind") != STATE_KIND:
        raise InputError(path, "kind", "not a calibrate state file")
    if st.get("digest") != digest:
        raise InputError(path, "digest", "written by a run with other settings; remove it or drop --resume")
    return list(st.get("evaluations", []))


def _state_write(path: Path | None, digest: str, evaluations: list[dict]) -> None:
    if path is None:
        return
    from occlu.core.atomic import write_json

    write_json(path, {"kind": STATE_KIND, "digest": digest, "evaluations": evaluations})


def fit(config: CalibrateConfig, sample: Sample | None = None, state: str | os.PathLike | None = None,
        resume: bool = False, progress: bool = False) -> dict:
    """Run the search; returns ``{"params": SimParams, "best": evaluation, "evaluations": [...], ...}``."""
    from tqdm import tqdm

    config.validate()
    t0 = time.perf_counter()
    refs = _load_refs(config.references)
    sample = sample or Sample(config, progress)
    rigs = list(sample.rig_paths)
    digest = config.digest()
    state_path = Path(state) if state is not None else None
    saved = _state_read(state_path, digest) if resume else []
    if state_path is not None and state_path.exists() and not resume:
        state_path.unlink()
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 14]))
    evals: list[dict] = []
    bar = tqdm(total=config.budget, desc="calibrate", unit="eval", disable=not progress, file=sys.stderr)

    def evaluate(x: dict) -> dict:
        k = len(evals)
        if k < len(saved):
            e = saved[k]
            if e["x"] != json.loads(json.dumps(x)):
                raise InputError(state_path, "evaluations", f"evaluation {k} differs from this run's; not resumable")
        else:
            params = decode(x, rigs)
            per = score_many(refs, lambda rate, name: sample.visible(params, rate, name), config.eps, grouped=True)
            score = float(np.mean([objective(r, config.objective, config.rate_weight) for r in per.values()]))
            e = {"x": json.loads(json.dumps(x)), "score": score,
                 "per_reference": {n: {k2: v for k2, v in r.items() if k2 != "top5"} for n, r in per.items()}}
            _state_write(state_path, digest, evals + [e])
        evals.append(e)
        bar.update(1)
        bar.set_postfix(best=f"{min(v['score'] for v in evals):.3f}")
        return e

    first = [encode(SimParams(marker=MarkerModel(**SEARCH_START["marker"]), flicker=FlickerModel(**SEARCH_START["flicker"]),
                              layouts=tuple(rigs)), rigs),
             encode(SimParams(layouts=tuple(rigs)), rigs)]
    first[1]["flicker_rate"] = SPACE["flicker_rate"][1]  # the centre-ray model: (almost) no flicker
    pop = first[:config.population]
    while len(pop) < config.population:
        pop.append(random_point(rng, len(rigs)))
    for x in pop:
        if len(evals) >= config.budget:
            break
        evaluate(x)
    elite_n = max(2, config.population // 3)
    while len(evals) < config.budget:
        ranked = sorted(evals, key=lambda e: e["score"])[:elite_n]
        for j in range(config.population):
            if len(evals) >= config.budget:
                break
            parent = ranked[j % len(ranked)]["x"]
            scale = 0.2 if j < len(ranked) else 0.08
            evaluate(mutate(parent, rng, len(rigs), scale=scale))
    bar.close()
    best = min(evals, key=lambda e: e["score"])
    return {"params": decode(best["x"], rigs), "best": best, "evaluations": evals,
            "seconds": round(time.perf_counter() - t0, 2), "sample": sample}


def assess(sample: Sample, references: dict[str, dict], params: SimParams, eps: float = 1e-3) -> dict:
    """Per reference: the scores of (a) Holden random sigma 0.1, (b) the centre-ray model with ``params``'s rig
    family, (c) ``params``; with each one's top-5 lost markers and the reference's."""
    rows = {}
    centre = SimParams(layouts=params.layouts)
    sa = score_many(references, lambda rate, name: sample.holden(0.1, rate, name), eps, grouped=True)
    sb = score_many(references, lambda rate, name: sample.visible(centre, rate, name), eps, grouped=True)
    sc = score_many(references, lambda rate, name: sample.visible(params, rate, name), eps, grouped=True)
    for name, ref in references.items():
        rows[name] = {"holden": sa[name], "centre_ray": sb[name], "calibrated": sc[name],
                      "reference_top5": reference_top5(ref, sample.names),
                      "reference_missing_frac": float(ref["totals"]["missing_frac"])}
    return rows


def run_calibration(config: CalibrateConfig, state=None, resume: bool = False, progress: bool = False,
                    loro: bool = False) -> dict:
    """Fit on ``config.references`` and score on ``config.holdout``; with ``loro``, also leave each reference
    out in turn (fit on the others, score on it). Returns a JSON-able report; ``report['params']`` is the fit
    on all training references."""
    config.validate()
    t0 = time.perf_counter()
    sample = Sample(config, progress)
    out = {"config": asdict(config), "sample": {"sequences": [dict(zip(("sequence", "source", "start", "stop"), s))
                                                               for s in sample.plan],
                                                 "groups": sample.groups,
                                                 "frames": sample.frames, "bodies": sample.bodies}}
    result = fit(config, sample, state=state, resume=resume, progress=progress)
    params = result["params"]
    out["params"] = params.to_dict()
    out["best"] = result["best"]
    out["evaluations"] = len(result["evaluations"])
    everything = _load_refs(list(config.references) + list(config.holdout))
    out["assessment"] = assess(sample, everything, params, config.eps)
    for name in out["assessment"]:
        out["assessment"][name]["role"] = "fit" if name in config.references else "held out"
    if loro:
        out["leave_one_out"] = {}
        refs = list(config.references)
        for i, held in enumerate(refs):
            others = refs[:i] + refs[i + 1:]
            if not others:
                continue
            sub = CalibrateConfig(**{**asdict(config), "references": others, "holdout": [held]})
            st = None if state is None else f"{state}.loro-{i}"
            r = fit(sub, sample, state=st, resume=resume, progress=progress)
            row = assess(sample, {held: everything[held]}, r["params"], config.eps)[held]
            row["fitted_on"] = others
            row["params"] = r["params"].to_dict()
            row["fit_score"] = r["best"]["score"]
            out["leave_one_out"][held] = row
    out["traced_frames"] = sample.traced_frames
    out["seconds"] = round(time.perf_counter() - t0, 2)
    return out


def loro_table(report: dict) -> str:
    """The leave-one-reference-out table (markdown) of a :func:`run_calibration` report."""
    def f(v):
        return "–" if v is None else f"{v:.3f}"

    lines = ["| held out | fitted on | model | KL marker (region: by body region) | KL gap | KL total | KL ratio "
             "| missing % | top-5 lost |",
             "|---|---|---|---:|---:|---:|---:|---:|---|"]
    for held, row in report.get("leave_one_out", {}).items():
        lines.append(f"| {held} | – | real capture | | | | | {100 * row['reference_missing_frac']:.2f} | "
                     + ", ".join(f"{n} {p}" for n, p in row["reference_top5"]) + " |")
        for key, label in (("holden", "(a) Holden random σ=0.1"), ("centre_ray", "(b) centre ray, rigs"),
                           ("calibrated", "(c) calibrated, rigs")):
            r = row[key]
            lvl = " (region)" if r.get("marker_level") == "region" else ""
            lines.append(f"| {held} | {', '.join(row['fitted_on'])} | {label} | {f(r['kl_marker'])}{lvl} | "
                         f"{f(r['kl_gap'])} | {f(r['kl_total'])} | {f(r.get('kl_ratio'))} | "
                         f"{100 * r['missing_frac']:.2f} | "
                         + ", ".join(f"{n} {p}" for n, p in r["top5"]) + " |")
    return "\n".join(lines)


def targets(report: dict) -> dict:
    """Issue 14's targets per held-out reference: (c) total <= 0.5 x (a), (c) per-marker < (a)."""
    out = {}
    for held, row in report.get("leave_one_out", {}).items():
        a, c = row["holden"], row["calibrated"]
        out[held] = {"total_half_of_random": c["kl_total"] <= 0.5 * a["kl_total"],
                     "marker_below_random": None if c["kl_marker"] is None else c["kl_marker"] < a["kl_marker"]}
    return out


__all__ = ["CalibrateConfig", "SPACE", "Sample", "fit", "assess", "run_calibration", "score_against", "decode",
           "encode", "loro_table", "targets"]
