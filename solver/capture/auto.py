"""`--fill auto`: per gap, the fill method that the capture's own data says is best.

How it decides (:func:`auto_fill`):

1. Cross-validation holes: runs of *visible* samples are hidden (:func:`cv_holes`; seeded; run lengths spread
   log-uniformly from a few frames to a few seconds, so every gap length the take has is represented), and every
   candidate method fills them. Its error on those samples, per marker and per gap-length class
   (:data:`LENGTH_CLASSES`), is its score.
2. Each real gap takes the method with the lowest score for its marker and length class; where that marker has too
   few scored samples in the class, the class's score over all markers decides, then the method's overall score.
   Two guards against a noisy score: the rigid fill (:data:`DEFAULT_METHOD`) keeps the gap unless another method
   scores below :data:`MARGIN` times its score (the local-frame regression fill: below its score, :data:`MARGINS`),
   and pattern, network and linear (:data:`FALLBACK_ONLY`) only fill what the others leave. A method that cannot
   fill the whole gap hands the frames it leaves to the next best.
3. Measured samples are never touched; the returned ``method`` array records, per sample, ``measured``, the method
   that filled it, or ``""`` where nothing could.

Candidates are plain arrays: for each method, its fill of the take with the real gaps only and its fill of the take
with the CV holes added (NaN where it could not fill). A method whose cost is one whole-take fit (the kinematic fit)
may give the same array for both, computed once on the holed take: its fills of the real gaps then use slightly fewer
samples, which this module does not need to know.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from solver.capture.fills import MEASURED, find_gaps

#: gap-length classes in seconds: [0, 0.1), [0.1, 0.5), [0.5, 2), [2, inf)
LENGTH_CLASSES = (0.1, 0.5, 2.0)
#: a (marker, class) score needs this many hidden samples (a few holes), else the class score over all markers is
#: used: one hole decides nothing (on the real captures' hold-out, 30 let single holes pick the spline on ADemo1,
#: 13 % worse than the rigid fill it replaced; 150 keeps the rigid fill there and is as good or better elsewhere)
MIN_SAMPLES = 150
#: ... and this many holes (long holes give many samples but few independent cases: on PiG_Motion-FlatFoot-Full,
#: two holes of 0.5-2 s made the stacked fill the choice for that class, 1.9x worse on the hold-out)
MIN_HOLES = 5
#: the fill another method must beat by a margin to be chosen instead: CV scores on a few holes are noisy, and
#: on the real captures' hold-out the rigid fill is the most reliable classical method (docs/gapfill_results.md)
DEFAULT_METHOD, MARGIN = "rigid", 0.7
#: ... except these, which need only score below this times the rigid fill's: the local-frame regression fill is the
#: rigid fill with more to it (the same kind of donors' frame, their shape as features), its CV score as steady. On
#: the real captures' hold-out (benchmarks/gapfill.py, auto / rigid on the 33 file-protocol pairs where rigid filled
#: enough): 0.754 with 1.0, 0.768 with 0.9; with the others' 0.7, auto / best classical was 0.796 over all 36
MARGINS = {"regression": 1.0}
#: methods that only fill what the competing ones leave (never chosen on their CV score: on the real captures'
#: hold-out they are never the best, and their CV score on short holes flatters them)
FALLBACK_ONLY = ("pattern", "network", "linear")
#: a skeleton-based fill is not used across a gap where the fit's residual on the neighbouring visible markers
#: exceeds this (metres; :func:`mask_unsupported`)
MAX_NEIGHBOUR_RESIDUAL = 0.005
#: ... counting only neighbour residuals up to this (metres; larger ones are outliers the fit ignores)
OUTLIER = 0.03
#: ... and inf (unsupported) when more than this share of them are outliers
MAX_OUTLIERS = 0.2
#: a trusted skeleton fill replaces the chosen fill of a gap that lies further than this from it (metres;
#: :func:`defer_to_skeleton`)
MAX_DISAGREEMENT = 0.03
#: ... across a gap whose marker is measured in fewer frames than this share of the gap's length
SCARCE = 0.25


def length_class(frames: np.ndarray | int, fps: float) -> np.ndarray:
    """The :data:`LENGTH_CLASSES` index of gaps of ``frames`` frames at ``fps``."""
    return np.searchsorted(np.asarray(LENGTH_CLASSES), np.asarray(frames) / float(fps), side="right")


def cv_holes(visible: np.ndarray, fps: float, rng: np.random.Generator, fraction: float = 0.06,
             min_frames: int = 3, max_seconds: float = 3.0, max_share: float = 0.25, min_gaps: int = 8) -> np.ndarray:
    """(T, N) mask of visible samples to hide for cross-validation, on random markers, whole runs of measured
    samples only, until ``fraction`` of the visible samples are hidden. Run lengths: drawn from the take's own
    interior gap lengths when it has ``min_gaps`` of them (the holes then look like the gaps to fill), else
    log-uniform between ``min_frames`` and ``max_seconds``; at most ``max_share`` of the take."""
    vis = np.asarray(visible, dtype=bool)
    t, n = vis.shape
    hidden = np.zeros_like(vis)
    cols = np.flatnonzero(vis.sum(0) >= 2 * min_frames)
    if t < 2 * min_frames or cols.size == 0:
        return hidden
    hi = max(min_frames + 1, min(int(max_seconds * fps), int(max_share * t)))
    own = np.array([g.stop - g.start for g in find_gaps(vis) if g.interior and g.stop - g.start >= 2])
    own = own[own <= hi]
    target = fraction * vis[:, cols].sum()
    tries = 0
    while hidden.sum() < target and tries < 20 * len(cols) + 1000:
        tries += 1
        c = int(rng.choice(cols))
        length = int(rng.choice(own)) if len(own) >= min_gaps else \
            int(np.exp(rng.uniform(np.log(min_frames), np.log(hi))))
        s = int(rng.integers(0, max(1, t - length)))
        run = slice(s, s + length)
        if vis[run, c].all() and not hidden[max(0, s - 1):s + length + 1, c].any():
            hidden[run, c] = True
    return hidden


@dataclass
class Scores:
    """CV error sums (metres) and sample counts per method: ``[method][marker, class]``; and, for the ranking,
    each method's error sum next to :data:`DEFAULT_METHOD`'s on the same samples (those both filled):
    ``common`` and ``ref`` with counts ``common_count``. A method that only fills the easy holes (the kinematic
    fill where the fit holds the segment) is so compared with the default on those holes, not with the default's
    error on every hole."""

    methods: list[str]
    err: np.ndarray  # (K, N, C)
    count: np.ndarray  # (K, N, C)
    common: np.ndarray | None = None  # (K, N, C) method's error on the samples it and the default filled
    ref: np.ndarray | None = None  # (K, N, C) the default's error on the same samples
    common_count: np.ndarray | None = None  # (K, N, C)
    holes: np.ndarray | None = None  # (K, N, C) CV holes scored (on the samples the default filled too, if any)

    def mean_mm(self) -> dict[str, float]:
        """Each method's overall CV error (mm) over the samples it filled."""
        e, c = self.err.sum((1, 2)), self.count.sum((1, 2))
        return {m: (1000.0 * e[k] / c[k] if c[k] else float("nan")) for k, m in enumerate(self.methods)}

    def method_scores(self, marker: int, cls: int) -> np.ndarray:
        """(K,) each method's CV score for one marker and length class: its error relative to
        :data:`DEFAULT_METHOD`'s on the samples both filled (the default scores 1) where the default was scored,
        else its mean error; taken from the marker's own holes in that class when they hold :data:`MIN_SAMPLES`
        samples in :data:`MIN_HOLES` holes, else from the class's over all markers (the same test), else over
        everything; ``inf`` for a method that filled
        none of the holes."""
        relative = self.common is not None and DEFAULT_METHOD in self.methods
        if relative:
            num, den, cnt = self.common, self.ref, self.common_count
        else:
            num, den, cnt = self.err, None, self.count
        out = np.full(len(self.methods), np.inf)
        hl = self.holes if self.holes is not None else np.full(cnt.shape, MIN_HOLES)
        for k in range(len(self.methods)):
            levels = ((num[k, marker, cls], None if den is None else den[k, marker, cls], cnt[k, marker, cls],
                       hl[k, marker, cls]),
                      (num[k, :, cls].sum(), None if den is None else den[k, :, cls].sum(), cnt[k, :, cls].sum(),
                       hl[k, :, cls].sum()),
                      (num[k].sum(), None if den is None else den[k].sum(), cnt[k].sum(), hl[k].sum()))
            for level, (e, r, c, h) in enumerate(levels):
                if (c >= MIN_SAMPLES and h >= MIN_HOLES) or (level == 2 and c > 0):
                    out[k] = (e / r if r > 0 else (1.0 if e <= 0 else np.inf)) if relative else e / c
                    break
        return out

    def ranking(self, marker: int, cls: int) -> list[int]:
        """Method indices from best to worst for one marker and length class (stable: ties keep the given
        order of the methods). :data:`DEFAULT_METHOD` keeps first place unless another scores below
        :data:`MARGIN` times its score."""
        s = self.method_scores(marker, cls).copy()
        if DEFAULT_METHOD in self.methods:
            # another method wins where its score is below its margin times the default's
            s *= np.array([1.0 if m == DEFAULT_METHOD else MARGIN / MARGINS.get(m, MARGIN) for m in self.methods])
            s[self.methods.index(DEFAULT_METHOD)] *= MARGIN
        fallback = [k for k, m in enumerate(self.methods) if m in FALLBACK_ONLY]
        s[fallback] += 1e6  # after every competing method, in the order of their own scores
        return [int(k) for k in np.argsort(s, kind="stable")]


def _hole_classes(hidden: np.ndarray, fps: float, ids: bool = False):
    """(T, N) the length class of the CV hole each hidden sample belongs to, -1 elsewhere; with ``ids``, also
    (T, N) the hole's number (-1 elsewhere)."""
    out = np.full(hidden.shape, -1, dtype=np.int64)
    hole = np.full(hidden.shape, -1, dtype=np.int64)
    for k, g in enumerate(find_gaps(~hidden)):
        out[g.start:g.stop, g.marker] = length_class(g.stop - g.start, fps)
        hole[g.start:g.stop, g.marker] = k
    return (out, hole) if ids else out


def score_methods(candidates_cv: dict[str, np.ndarray], truth: np.ndarray, hidden: np.ndarray,
                  fps: float) -> Scores:
    """Score each method's fill of the CV holes against the measured ``truth`` (T, N, 3)."""
    methods = list(candidates_cv)
    n = hidden.shape[1]
    hole_class, hole_id = _hole_classes(hidden, fps, ids=True)
    n_cls = len(LENGTH_CLASSES) + 1
    shape = (len(methods), n, n_cls)
    err, common, ref = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    cnt, ccnt = np.zeros(shape, dtype=np.int64), np.zeros(shape, dtype=np.int64)
    holes = np.zeros(shape, dtype=np.int64)
    rows, cols = np.nonzero(hidden)
    cls = hole_class[rows, cols]
    hid = hole_id[rows, cols]
    errs = [np.linalg.norm(np.asarray(candidates_cv[m])[rows, cols] - truth[rows, cols], axis=-1) for m in methods]
    e_def = errs[methods.index(DEFAULT_METHOD)] if DEFAULT_METHOD in methods else None
    for k, e in enumerate(errs):
        ok = np.isfinite(e)
        np.add.at(err[k], (cols[ok], cls[ok]), e[ok])
        np.add.at(cnt[k], (cols[ok], cls[ok]), 1)
        if e_def is not None:
            both = ok & np.isfinite(e_def)
            np.add.at(common[k], (cols[both], cls[both]), e[both])
            np.add.at(ref[k], (cols[both], cls[both]), e_def[both])
            np.add.at(ccnt[k], (cols[both], cls[both]), 1)
        else:
            both = ok
        first = np.unique(hid[both], return_index=True)[1]          # one sample per hole scored
        np.add.at(holes[k], (cols[both][first], cls[both][first]), 1)
    if e_def is None:
        return Scores(methods, err, cnt, holes=holes)
    return Scores(methods, err, cnt, common, ref, ccnt, holes)


@dataclass
class AutoFill:
    positions: np.ndarray  # (T, N, 3) measured samples exact, gaps filled, NaN where nothing could fill
    method: np.ndarray  # (T, N) object: "measured", a method name, or ""
    scores: Scores
    per_gap: list[dict]  # marker, start, stop, method (the one that filled most of it)


def choose_per_gap(positions: np.ndarray, visible: np.ndarray, candidates: dict[str, np.ndarray], scores: Scores,
                   fps: float) -> AutoFill:
    """Fill every real gap of ``positions`` with the best-ranked candidate (see the module docstring)."""
    pos = np.asarray(positions, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    out = np.where(vis[..., None], pos, np.nan)
    method = np.where(vis, MEASURED, "").astype(object)
    arrays = [np.asarray(candidates[m], dtype=np.float64) for m in scores.methods]
    per_gap = []
    for g in find_gaps(vis):
        sl = slice(g.start, g.stop)
        order = scores.ranking(g.marker, int(length_class(g.stop - g.start, fps)))
        todo = np.ones(g.stop - g.start, dtype=bool)
        used: dict[str, int] = {}
        for k in order:
            vals = arrays[k][sl, g.marker]
            ok = todo & np.isfinite(vals).all(-1)
            if ok.any():
                idx = np.flatnonzero(ok) + g.start
                out[idx, g.marker] = vals[ok]
                method[idx, g.marker] = scores.methods[k]
                used[scores.methods[k]] = int(ok.sum())
                todo &= ~ok
            if not todo.any():
                break
        per_gap.append({"marker": g.marker, "start": g.start, "stop": g.stop,
                        "method": max(used, key=used.get) if used else ""})
    return AutoFill(out, method, scores, per_gap)


def anchor_to_edges(predicted: np.ndarray, positions: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """A model's prediction of each gap moved to join the measured samples at its edges: the prediction's error
    at the last measured frame before the gap and the first after is removed, blended linearly across the gap
    (constant where the gap touches the take's start or end). The skeleton's marker offsets and pose are right to
    a few millimetres; what is left is slow, and the edges measure it. Returns the corrected copy (NaN where the
    prediction is NaN)."""
    pred = np.asarray(predicted, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    out = pred.copy()
    t = vis.shape[0]
    for g in find_gaps(vis[:, : pos.shape[1]]):
        c = g.marker
        before = pos[g.start - 1, c] - pred[g.start - 1, c] if g.start > 0 else None
        after = pos[g.stop, c] - pred[g.stop, c] if g.stop < t else None
        if before is not None and not np.isfinite(before).all():
            before = None
        if after is not None and not np.isfinite(after).all():
            after = None
        if before is None and after is None:
            continue
        if before is None:
            corr = np.broadcast_to(after, (g.stop - g.start, 3))
        elif after is None:
            corr = np.broadcast_to(before, (g.stop - g.start, 3))
        else:
            a = (np.arange(g.start, g.stop) - (g.start - 1)) / float(g.stop - (g.start - 1))
            corr = (1.0 - a)[:, None] * before + a[:, None] * after
        out[g.start:g.stop, c] = pred[g.start:g.stop, c] + corr
    return out


def _mix(g: np.ndarray) -> np.ndarray:
    """Weights w >= 0 with sum 1 minimising w^T g w for an error Gram matrix ``g`` (K, K): w proportional to
    g^-1 1 on the active set, the most negative weight dropped until none is (least squares with the sum fixed)."""
    active = list(range(g.shape[0]))
    while True:
        sub = g[np.ix_(active, active)] + 1e-12 * np.trace(g) * np.eye(len(active))
        x = np.linalg.solve(sub, np.ones(len(active)))
        w = np.zeros(g.shape[0])
        if not np.all(np.isfinite(x)) or x.sum() <= 0:
            w[active] = 1.0 / len(active)
            return w
        w[active] = x / x.sum()
        if (w[active] >= 0).all():
            return w
        active.pop(int(np.argmin(w[active])))


def stack_weights(candidates_cv: Sequence[np.ndarray], truth: np.ndarray, hidden: np.ndarray, fps: float,
                  min_samples: int = MIN_SAMPLES) -> np.ndarray:
    """(C, K) per length class, the weights of the K fills in ``sum_k w_k fill_k`` (non-negative, summing to 1)
    that minimise the squared error on the CV holes all K filled: least squares with the fills' error Gram matrix
    (two independent fills with error variances a and b get b / (a + b) and a / (a + b)). Equal weights in a class
    with fewer than ``min_samples`` such samples."""
    rows, cols = np.nonzero(hidden)
    errs = np.stack([np.asarray(c)[rows, cols] - truth[rows, cols] for c in candidates_cv])   # (K, S, 3)
    ok = np.isfinite(errs).all(axis=(0, 2))
    cls = _hole_classes(hidden, fps)[rows, cols]
    k = len(candidates_cv)
    w = np.full((len(LENGTH_CLASSES) + 1, k), 1.0 / k)
    for c in range(len(w)):
        sel = ok & (cls == c)
        if sel.sum() >= min_samples:
            e = errs[:, sel].reshape(k, -1)
            w[c] = _mix(e @ e.T)
    return w


def blend(candidates: Sequence[np.ndarray], visible: np.ndarray, weights: np.ndarray, fps: float) -> np.ndarray:
    """``sum_k w_k fill_k`` per gap with the weights of the gap's length class (:func:`stack_weights`); where some
    fills have no value, the others with their weights rescaled to sum 1 (equal weights if theirs are all 0); NaN
    where none has."""
    arrays = np.stack([np.asarray(c, dtype=np.float64) for c in candidates])               # (K, T, N, 3)
    out = np.full(arrays.shape[1:], np.nan)
    for g in find_gaps(np.asarray(visible, dtype=bool)):
        vals = arrays[:, g.start:g.stop, g.marker]                                          # (K, L, 3)
        have = np.isfinite(vals).all(axis=-1)                                               # (K, L)
        w = weights[int(length_class(g.stop - g.start, fps))][:, None] * have
        tot = w.sum(axis=0)
        w = np.where(tot > 0, w / np.where(tot > 0, tot, 1.0), have / np.maximum(have.sum(axis=0), 1))
        mixed = (np.where(have[..., None], vals, 0.0) * w[..., None]).sum(axis=0)
        out[g.start:g.stop, g.marker] = np.where(have.any(axis=0)[:, None], mixed, np.nan)
    return out


def neighbour_residual(predicted: np.ndarray, positions: np.ndarray, visible: np.ndarray, bones: np.ndarray,
                       parents: np.ndarray) -> list[tuple[int, int, int, float]]:
    """Per gap of ``visible`` (marker, start, stop, r): ``r`` is the skeleton's mean residual (metres) over the
    gap's frames on the *visible* markers that ride the gap marker's bone or a bone next to it (parent or child),
    leaving out residuals over :data:`OUTLIER` (a shifted or mislabelled neighbour, which the fit's robust loss
    ignores, must not condemn the gap: on the synthetic held-out takes, with 7 % of the samples shifted, the plain
    mean masked good skeleton fills, occluded-marker error 2.4 -> 3.7 cm); inf when more than :data:`MAX_OUTLIERS`
    of them are outliers (then the fit does not hold the segment: on the SFU jog, masking those gaps kept the
    skeleton's fill out where it was bad); NaN where none of them is visible in the gap or the marker has no
    bone.

    This is how well the fit holds the segment while the marker is missing. On the real captures' hold-out the
    error of the skeleton's fill across a gap follows it closely (85_02, runs of 10-60 frames: correlation 0.90
    over 88 gaps; gaps with ``r`` under 5 mm were filled to 7 mm, the others to 42 mm)."""
    pred = np.asarray(predicted, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    bones = np.asarray(bones, dtype=np.int64)
    parents = np.asarray(parents, dtype=np.int64)
    with np.errstate(invalid="ignore"):
        res = np.where(vis, np.linalg.norm(pred - pos, axis=-1), np.nan)
    out = []
    for g in find_gaps(vis):
        b = bones[g.marker] if g.marker < bones.size else -1
        if b < 0:
            out.append((g.marker, g.start, g.stop, float("nan")))
            continue
        near = (bones >= 0) & ((bones == b) | (parents[np.maximum(bones, 0)] == b) | (parents[b] == bones))
        near[g.marker] = False
        r = res[g.start:g.stop][:, near]
        r = r[np.isfinite(r)]
        inl = r[r <= OUTLIER]
        if not r.size:
            out.append((g.marker, g.start, g.stop, float("nan")))
        else:
            out.append((g.marker, g.start, g.stop, float(inl.mean()) if inl.size >= (1.0 - MAX_OUTLIERS) * r.size
                        else float("inf")))
    return out


def mask_unsupported(candidate: np.ndarray, positions: np.ndarray, visible: np.ndarray, predicted: np.ndarray,
                     bones: np.ndarray, parents: np.ndarray, max_residual: float = MAX_NEIGHBOUR_RESIDUAL
                     ) -> tuple[np.ndarray, int]:
    """A copy of a skeleton-based ``candidate`` fill with every gap NaN where :func:`neighbour_residual` exceeds
    ``max_residual`` metres (the fit does not hold the segment there, so its fill is not trusted; the next method
    fills). Returns the copy and the number of gaps masked."""
    out = np.array(candidate, dtype=np.float64, copy=True)
    masked = 0
    for c, a, b, r in neighbour_residual(predicted, positions, visible, bones, parents):
        if r > max_residual:
            out[a:b, c] = np.nan
            masked += 1
    return out, masked


def defer_to_skeleton(auto: AutoFill, skeleton: np.ndarray, visible: np.ndarray,
                      max_disagreement: float = MAX_DISAGREEMENT, name: str = "kinematic") -> int:
    """For a gap more than 1 / :data:`SCARCE` times longer than all the frames its marker is measured in: where
    the skeleton's fill is trusted
    (``skeleton`` finite there: :func:`mask_unsupported` has removed the gaps the fit does not hold) and the
    chosen fill lies more than ``max_disagreement`` metres from it on average over the gap, the skeleton's fill
    replaces it (in ``auto``, in place). The CV holes cannot contain this case: the donors of a rigid or pattern
    fill chosen on a few frames and carried across a long gap (on the real captures' hold-out, a marker seen in 13
    frames rebuilt across 310 was 17 cm off by the rigid fill, 1.4 cm by the skeleton; its gap's fill 9 cm off
    after blending, 2.4 cm by the skeleton). Elsewhere the CV-chosen fill stays: where the marker is measured
    often, a skeleton that disagreed by more than 3 cm was the one that was wrong (85_02, HDM05; FunctionalWalk, a
    marker seen in 209 frames missing for 229: rigid 4 mm, skeleton 36 mm). Returns the number of gaps
    replaced."""
    sk = np.asarray(skeleton, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    seen = vis.sum(axis=0)
    n = 0
    for i, g in enumerate(find_gaps(vis)):
        sl = (slice(g.start, g.stop), g.marker)
        s, cur = sk[sl], auto.positions[sl]
        if seen[g.marker] >= SCARCE * (g.stop - g.start) or not np.isfinite(s).all() or \
                auto.per_gap[i]["method"] == name:
            continue
        both = np.isfinite(cur).all(-1)
        d = np.linalg.norm(cur[both] - s[both], axis=-1).mean() if both.any() else np.inf
        if d > max_disagreement:
            auto.positions[sl] = s
            auto.method[sl] = name
            auto.per_gap[i]["method"] = name
            n += 1
    return n
