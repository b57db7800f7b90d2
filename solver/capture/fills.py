"""Classical gap fills for labelled marker captures: linear, cubic spline, rigid body and pattern, and a chain.

Every fill takes ``pos`` (T, M, 3) float64 metres, NaN where missing, and ``visible`` (T, M) bool, and returns a new
(T, M, 3) array in which visible samples are the input's bit for bit, the samples the method could fill are filled,
and every other missing sample is NaN (so a chain can hand it on to the next method): linear and spline fill
interior gaps only (they never extrapolate at a take's edges); rigid and pattern need donor markers and leave NaN
where they have none (they do fill gaps at a take's edges, from the donors). Everything is deterministic.

====================  =========================================================================================
:func:`fill_linear`   straight line across interior gaps (optionally only gaps up to ``max_gap`` frames)
:func:`fill_spline`   cubic through a few visible frames on each side of interior gaps up to ``max_gap`` frames
:func:`fill_rigid`    donor markers that keep a near-constant distance to the target; per gap the donor set (3-4
                      of them) that best predicts the measured target beside and across the gap; per frame a
                      Kabsch fit of the donors from the nearest reference frames before and after to now, applied
                      to the target and blended
:func:`fill_pattern`  the trajectory of the most correlated donor across the gap, offset to join both edges
:func:`fill_regression`  (:mod:`solver.capture.regression`) the target in the local frame of up to 6 (and, a
                      second fill averaged with it, 8) context markers, regressed on how their shape deviates
                      from its mean: the rigid fill plus skin sliding; each gap joined to its edges
:func:`fill`          a chain of the above; also returns which method filled each sample
====================  =========================================================================================

:func:`find_gaps` lists the gaps (runs of missing samples) of every marker.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Callable, Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from occlu.core.units import DEFAULT_FPS
from solver.capture.donors import check_take as _check
from solver.capture.donors import distance_stats as _distance_stats
from solver.capture.donors import missing_runs as _runs
from solver.capture.donors import output_like as _out
from solver.capture.donors import rank_rigid_donors
from solver.capture.kabsch import rigid_moves
from solver.capture.segments import per_segment

__all__ = ["Gap", "find_gaps", "gap_lengths", "max_gap_frames", "fill_linear", "fill_spline", "fill_rigid",
           "fill_pattern", "fill_regression", "rank_rigid_donors", "rank_pattern_donors", "fill", "FillResult",
           "METHODS", "MEASURED", "DEFAULT_CHAIN", "DEFAULT_SPLINE_SECONDS", "FPS_METHODS", "by_segment"]

MEASURED = "measured"                                # method code of a measured (visible) sample
DEFAULT_SPLINE_SECONDS = 0.25                        # the spline's default longest gap
#: the methods that take the capture rate (``fps=``): the spline's default max gap, the regression's time weighting
FPS_METHODS = ("spline", "regression")
DEFAULT_CHAIN = ("regression", "rigid", "spline", "pattern", "linear")   # best order on the real captures' hold-out


# ---------------------------------------------------------------------------------------------------------------
# gaps


@dataclass(frozen=True)
class Gap:
    """One run of missing samples of one marker: frames ``start`` .. ``stop - 1`` (half-open).

    at_start / at_end: the gap touches the take's first / last frame (nothing measured on that side).
    """

    marker: int
    start: int
    stop: int
    at_start: bool
    at_end: bool

    @property
    def length(self) -> int:
        return self.stop - self.start

    @property
    def interior(self) -> bool:
        return not (self.at_start or self.at_end)


def find_gaps(visible: np.ndarray) -> list[Gap]:
    """Every gap of every marker of a (T, M) visibility mask, ordered by marker then start frame."""
    visible = np.asarray(visible, dtype=bool)
    if visible.ndim != 2:
        raise ValueError(f"visible must be (T, M), got {visible.shape}")
    t = visible.shape[0]
    mk, st, sp = _runs(visible)
    return [Gap(int(a), int(b), int(c), bool(b == 0), bool(c == t)) for a, b, c in zip(mk, st, sp)]


def gap_lengths(visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: the length of the gap it lies in (0 where visible) and whether that gap is interior.

    Returns ``(length, interior)``, both (T, M).
    """
    visible = np.asarray(visible, dtype=bool)
    t = visible.shape[0]
    length = np.zeros(visible.shape, dtype=np.int64)
    interior = np.zeros(visible.shape, dtype=bool)
    for mk, st, sp in zip(*_runs(visible)):
        length[st:sp, mk] = sp - st
        interior[st:sp, mk] = st > 0 and sp < t
    return length, interior


def max_gap_frames(fps: float, seconds: float | None = None) -> int:
    """The longest gap (frames) worth a local fill such as a spline: ``seconds`` (default
    :data:`DEFAULT_SPLINE_SECONDS`) at ``fps``, at least 1 frame."""
    seconds = DEFAULT_SPLINE_SECONDS if seconds is None else seconds
    return max(1, int(round(seconds * float(fps))))


# ---------------------------------------------------------------------------------------------------------------
# local fills: linear and spline


def fill_linear(pos: np.ndarray, visible: np.ndarray, max_gap: int | None = None) -> np.ndarray:
    """Linear interpolation across interior gaps (of at most ``max_gap`` frames when given).

    Gaps touching the first or last frame are not extrapolated: they stay NaN.
    """
    pos, visible = _check(pos, visible)
    out = _out(pos, visible)
    length, interior = gap_lengths(visible)
    todo = interior if max_gap is None else interior & (length <= max_gap)
    frames = np.arange(pos.shape[0], dtype=np.float64)
    for m in np.flatnonzero(todo.any(axis=0)):
        known = np.flatnonzero(visible[:, m])
        rows = np.flatnonzero(todo[:, m])
        for k in range(3):
            out[rows, m, k] = np.interp(frames[rows], known, pos[known, m, k])
    return out


def fill_spline(pos: np.ndarray, visible: np.ndarray, max_gap: float | None = None, fps: float = DEFAULT_FPS,
                spread: float = 0.5) -> np.ndarray:
    """Cubic spline across interior gaps of at most ``max_gap`` frames.

    Per gap of L frames, a cubic spline (not-a-knot) is fitted through, on each side, the two nearest visible frames
    and the visible frames nearest to ``spread`` * L and 2 * ``spread`` * L frames beyond the gap's edge, and
    evaluated on the gap. (The far support points keep the fit from amplifying the noise of the frames next to the
    gap: on the noisy 200 Hz CODA capture, 4 adjacent frames per side gave 2.6x the hold-out error; on clean captures
    the two are about the same.) With fewer than 4 distinct support frames it is a line or parabola. ``max_gap``
    defaults to :func:`max_gap_frames` at ``fps`` (0.25 s); ``float("inf")`` fills every interior gap. Gaps touching the take's
    edges are never extrapolated.
    """
    pos, visible = _check(pos, visible)
    if max_gap is None:
        max_gap = max_gap_frames(fps)
    out = _out(pos, visible)
    t = pos.shape[0]
    mk, st, sp = _runs(visible)
    keep = (st > 0) & (sp < t) & ((sp - st) <= max_gap)
    known_of: dict[int, np.ndarray] = {}
    for m, s, e in zip(mk[keep], st[keep], sp[keep]):
        known = known_of.get(m)
        if known is None:
            known = known_of[m] = np.flatnonzero(visible[:, m])
        i = np.searchsorted(known, s)              # known[:i] before the gap (known[i - 1] == s - 1), known[i:] after
        step = max(1.0, spread * (e - s))
        far = np.array([step, 2.0 * step])
        lo = np.clip(np.searchsorted(known, s - 1 - far, side="right") - 1, 0, i - 1)   # nearest at/below target
        hi = np.clip(np.searchsorted(known, e + far), i, known.size - 1)                # nearest at/above target
        x = np.unique(np.concatenate([known[max(0, i - 2):i + 2], known[lo], known[hi]]))
        rows = np.arange(s, e)
        if x.size < 4:                             # 2 or 3 points: a cubic is not determined; go linear / quadratic
            coef = np.polyfit(x - s, pos[x, m], x.size - 1)
            out[rows, m] = np.stack([np.polyval(coef[:, k], rows - s) for k in range(3)], axis=-1)
        else:
            out[rows, m] = CubicSpline(x, pos[x, m], axis=0)(rows)
    return out


# ---------------------------------------------------------------------------------------------------------------
# rigid fill


_LAST_RESORT = 1.0e3   # added to the score of donor sets that only fill frames no shortlisted set can


def _subsets(k: int, min_size: int, max_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every subset of ``k`` ranked candidates with ``min_size``..``max_size`` members: bit masks (S,), member
    indices (S, max_size) padded with the first member, and 0/1 weights (S, max_size)."""
    combos = [c for size in range(min_size, min(k, max_size) + 1) for c in combinations(range(k), size)]
    width = min(k, max_size)
    masks = np.array([sum(1 << i for i in c) for c in combos], dtype=np.int64)
    idx = np.array([list(c) + [c[0]] * (width - len(c)) for c in combos], dtype=np.int64).reshape(-1, width)
    wts = np.array([[1.0] * len(c) + [0.0] * (width - len(c)) for c in combos]).reshape(-1, width)
    return masks, idx, wts


def _fill_last(flags: np.ndarray) -> np.ndarray:
    """(T, S) bool -> (T, S) index of the last True at or before each row, -1 if none."""
    idx = np.where(flags, np.arange(flags.shape[0], dtype=np.int32)[:, None], np.int32(-1))
    return np.maximum.accumulate(idx, axis=0)


def _fill_next(flags: np.ndarray) -> np.ndarray:
    """(T, S) bool -> (T, S) index of the first True at or after each row, T if none."""
    t = flags.shape[0]
    idx = np.where(flags, np.arange(t, dtype=np.int32)[:, None], np.int32(t))
    return np.minimum.accumulate(idx[::-1], axis=0)[::-1]


def fill_rigid(pos: np.ndarray, visible: np.ndarray, candidates: int = 8, min_donors: int = 3, max_donors: int = 4,
               shortlist: int = 8, max_std: float = 0.03, max_rel_std: float = 0.15, min_covisible: int = 20,
               min_spread: float = 0.005, max_error: float | None = None, max_gap: int | None = None,
               spans: Sequence[float] = (0.5, 1.0), prior: float = 1.0,
               donors: list[np.ndarray] | None = None) -> np.ndarray:
    """Rigid-body fill from donor markers that move rigidly with the target; the donor set is chosen per gap by
    how well it predicts the target where the target is measured.

    Candidates per marker: :func:`rank_rigid_donors` (``candidates`` of them, thresholds ``max_std``,
    ``max_rel_std``, ``min_covisible``), or ``donors`` (a ranked index array per marker). Donor sets are all
    subsets of ``min_donors``..``max_donors`` candidates.

    Choice per gap (validation): the donors' rigid (Kabsch) motion from the last measured frame before the gap to
    the first after it, and from each edge outward over ``spans`` (fractions of the gap's length), must carry the
    target onto its measured position. A set's score is the RMS of those prediction errors (sets not rigid with the
    target, or not with each other, score badly), combined as sqrt(rms^2 + (``prior`` * rigidity)^2) with its
    take-wide rigidity (mean distance std over all pairs of set + target), which steadies the choice where few
    measured frames border a gap (on the real captures: 14 -> 11 mm mean for runs of 60-240 frames, no change for
    10-60). Every set visible in the gap is tested across it and over the first span; the ``shortlist`` best also
    over the other spans.

    Fill per gap frame: the best-scoring set whose donors are all visible in that frame. The donors' motion from
    the nearest reference frame before (target and donors visible) to now moves the target's reference position,
    likewise from the nearest reference frame after; the two estimates are blended linearly in time (one side only
    at a take's edges), so the fill joins the measured trajectory at both ends.

    Samples stay NaN where no set of >= ``min_donors`` candidates is visible, where the donors are near collinear
    (spread off their principal axis below ``min_spread`` m), or where the set's score exceeds ``max_error`` m
    (when given). ``max_gap``: only fill gaps up to this many frames.
    """
    pos, visible = _check(pos, visible)
    out = _out(pos, visible)
    mk, st, sp = _runs(visible, max_gap)
    if mk.size == 0:
        return out
    stats = _distance_stats(pos, visible)
    if donors is None:
        donors = rank_rigid_donors(pos, visible, max_std, max_rel_std, min_covisible, candidates, stats)
    for j in np.unique(mk):
        cj = np.asarray(donors[j], dtype=np.int64)[:min(candidates, 62)]
        if cj.size < min_donors:
            continue
        sel = mk == j
        _fill_rigid_marker(pos, visible, out, int(j), cj, st[sel], sp[sel], min_donors, max_donors,
                           shortlist, min_spread, max_error, tuple(spans), stats[0], prior)
    return out


def _fill_rigid_marker(pos: np.ndarray, visible: np.ndarray, out: np.ndarray, j: int,
                       cj: np.ndarray, gs: np.ndarray, ge: np.ndarray, min_donors: int, max_donors: int,
                       shortlist: int, min_spread: float, max_error: float | None, spans: Sequence[float],
                       std: np.ndarray, prior: float) -> None:
    """:func:`fill_rigid` for one target marker ``j`` with candidates ``cj`` and gaps [gs, ge); writes ``out``."""
    t = pos.shape[0]
    masks, idx, wts = _subsets(cj.size, min_donors, max_donors)
    members = cj[idx]                                                                  # (S, k) marker columns
    # how rigid each set is with the target over the whole take: mean distance std over all pairs of set + target
    pool = np.concatenate([[j], cj])
    pstd = std[np.ix_(pool, pool)]
    pstd = np.where(np.isfinite(pstd), pstd, 1.0)
    np.fill_diagonal(pstd, 0.0)
    nodes = np.concatenate([np.zeros((idx.shape[0], 1), dtype=np.int64), idx + 1], axis=1)
    nw = np.concatenate([np.ones((idx.shape[0], 1)), wts], axis=1)
    pair_w = nw[:, :, None] * nw[:, None, :]
    rigidity = (pstd[nodes[:, :, None], nodes[:, None, :]] * pair_w).sum(axis=(1, 2)) / (
        pair_w.sum(axis=(1, 2)) - nw.sum(axis=1))
    n_sets = masks.size
    bits = (visible[:, cj].astype(np.int64) << np.arange(cj.size)).sum(axis=1)        # (T,) visible candidates
    dvis = (bits[:, None] & masks) == masks                                            # (T, S) set visible
    ref = dvis & visible[:, j:j + 1]                                                   # (T, S) usable reference
    last, nxt = _fill_last(ref), _fill_next(ref)
    lens = ge - gs
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]])
    rows = np.repeat(gs - starts, lens) + np.arange(lens.sum())                        # every gap frame
    gap_of = np.repeat(np.arange(gs.size), lens)
    seen = np.logical_or.reduceat(dvis[rows], starts, axis=0)                          # (G, S) visible in the gap
    # --- validation tests (gap, set, from, to): predict the measured target across and beside the gap
    cols = np.arange(n_sets)
    a0 = np.where(gs[:, None] > 0, last[np.maximum(gs - 1, 0)], -1)                    # last ref before the gap
    b0 = np.where(ge[:, None] < t, nxt[np.minimum(ge, t - 1)], t)                      # first ref after it
    has_a, has_b = (a0 >= 0) & seen, (b0 < t) & seen

    def beside(frac):
        span = np.maximum(1, np.round(frac * lens)).astype(np.int64)[:, None]
        fa = nxt[np.clip(a0 - span, 0, t - 1), cols]                                   # ref at/after a0 - span
        fb = last[np.clip(b0 + span, 0, t - 1), cols]                                  # ref at/before b0 + span
        return [(has_a & (fa < a0), a0, fa), (has_b & (fb > b0), b0, fb)]

    def run(tests, only=None):
        """Summed squared prediction error, test count and a bad-geometry flag per (gap, set)."""
        sq = np.zeros(gs.size * n_sets)
        n = np.zeros(gs.size * n_sets)
        bad = np.zeros(gs.size * n_sets, dtype=bool)
        frm, to, who = [], [], []
        for ok, x, y in tests:
            if only is not None:
                ok = ok & only
            gi, si = np.nonzero(ok)
            frm.append(x[gi, si])
            to.append(y[gi, si])
            who.append(gi * n_sets + si)
        frm, to, who = np.concatenate(frm), np.concatenate(to), np.concatenate(who)
        if who.size:
            si = who % n_sets
            moved, spread = rigid_moves(pos, frm, to, members[si], wts[si], j)
            sq += np.bincount(who, ((moved - pos[to, j]) ** 2).sum(axis=1), minlength=sq.size)
            n += np.bincount(who, minlength=sq.size)
            bad |= np.bincount(who, spread < min_spread, minlength=sq.size) > 0
        return sq, n, bad

    # stage 1, every set visible in the gap: across the gap and half its length outward
    sq, n, bad = run([(has_a & has_b, a0, b0)] + beside(spans[0]))
    with np.errstate(invalid="ignore", divide="ignore"):
        score = np.where((n > 0) & ~bad, np.sqrt(sq / n), np.inf).reshape(gs.size, n_sets)
    # stage 2, the best ``shortlist`` sets per gap: the remaining spans too; the others are kept as a last resort
    # for frames where no shortlisted set is visible
    last_resort = np.zeros(score.shape, dtype=bool)
    if len(spans) > 1 and np.isfinite(score).any():
        rank = np.argsort(np.argsort(score, axis=1, kind="stable"), axis=1, kind="stable")
        top = (rank < shortlist) & np.isfinite(score)
        sq2, n2, bad2 = run([tt for frac in spans[1:] for tt in beside(frac)], only=top)
        sq, n, bad = sq + sq2, n + n2, bad | bad2
        with np.errstate(invalid="ignore", divide="ignore"):
            full = np.where((n > 0) & ~bad, np.sqrt(sq / n), np.inf).reshape(gs.size, n_sets)
        score = np.where(top, full, score)
        last_resort = ~top
    if prior:
        score = np.sqrt(score ** 2 + (prior * rigidity[None]) ** 2)
    if max_error is not None:
        score[score > max_error] = np.inf
    key = score + _LAST_RESORT * last_resort                                          # shortlisted sets first
    # --- fill each gap frame from the best-scoring set visible in it
    sc = np.where(dvis[rows], key[gap_of], np.inf)                                     # (R, S)
    best = np.argmin(sc, axis=1)
    ok = np.isfinite(sc[np.arange(rows.size), best])
    rows, best = rows[ok], best[ok]
    if rows.size == 0:
        return
    before, after = last[rows, best], nxt[rows, best]
    est = np.zeros((rows.size, 3))
    wsum = np.zeros(rows.size)
    good = np.ones(rows.size, dtype=bool)
    for r, other, has_r, has_o in ((before, after, before >= 0, after < t), (after, before, after < t, before >= 0)):
        k = np.flatnonzero(has_r)
        if k.size == 0:
            continue
        moved, spread = rigid_moves(pos, r[k], rows[k], members[best[k]], wts[best[k]], j)
        d_self = np.abs(rows[k] - r[k]).astype(np.float64)
        d_other = np.abs(other[k] - rows[k]).astype(np.float64)
        w = np.where(has_o[k], d_other / (d_self + d_other), 1.0)
        est[k] += w[:, None] * moved
        wsum[k] += w
        good[k[spread < min_spread]] = False
    good &= wsum > 0
    out[rows[good], j] = est[good] / wsum[good, None]


# ---------------------------------------------------------------------------------------------------------------
# pattern fill


def rank_pattern_donors(pos: np.ndarray, visible: np.ndarray, min_covisible: int = 20,
                        max_candidates: int = 8) -> list[np.ndarray]:
    """Per marker, up to ``max_candidates`` donors ranked by the variance of the difference trajectory (target - donor)
    over their co-visible frames, smallest first (the donor that moves most like the target), among donors with at
    least ``min_covisible`` co-visible frames (all of the target's, at least 3, when it has fewer)."""
    pos, visible = _check(pos, visible)
    # sums over co-visible frames as products over frames (matrix products: 20-130x faster than einsum here)
    t, m = visible.shape
    v = visible.astype(np.float64)
    p = np.where(visible[..., None], pos, 0.0)
    n = v.T @ v                                                                # (M, M) co-visible frames
    pv = (p.reshape(t, 3 * m).T @ v).reshape(m, 3, m).transpose(0, 2, 1)     # sum of p_j where d is visible
    qv = (p ** 2).sum(axis=-1).T @ v                                           # sum of |p_j|^2 where d visible
    pm = np.ascontiguousarray(p.transpose(1, 0, 2)).reshape(m, 3 * t)
    pp = pm @ pm.T                                                             # sum of p_j . p_d
    s1 = pv - pv.transpose(1, 0, 2)                                            # sum (p_j - p_d), (M, M, 3)
    s2 = qv + qv.T - 2.0 * pp                                                  # sum |p_j - p_d|^2
    with np.errstate(invalid="ignore", divide="ignore"):
        var = s2 / n - ((s1 / n[..., None]) ** 2).sum(axis=-1)
    need = np.minimum(min_covisible, np.maximum(3, np.diag(n)))[:, None]   # rarely seen target: all its frames
    var[(n < need) | ~np.isfinite(var)] = np.inf
    np.fill_diagonal(var, np.inf)
    ranked = []
    for j in range(pos.shape[1]):
        order = np.argsort(var[j], kind="stable")
        ranked.append(order[np.isfinite(var[j, order])][:max_candidates])
    return ranked


def _pattern_offsets(pos: np.ndarray, j: int, d: np.ndarray, rows: np.ndarray, a: int, b: int) -> np.ndarray:
    """Donors ``d`` (K,) moved onto target ``j`` at ``rows``: donor + offset, the offset measured at edge frames
    ``a`` and ``b`` and blended linearly between them (constant when a == b). Returns (K, R, 3)."""
    off_a = pos[a, j] - pos[a, d]                                              # (K, 3)
    off_b = pos[b, j] - pos[b, d]
    w = np.zeros(rows.size) if a == b else (rows - a) / (b - a)
    off = (1.0 - w)[None, :, None] * off_a[:, None] + w[None, :, None] * off_b[:, None]
    return pos[rows][:, d].transpose(1, 0, 2) + off


def fill_pattern(pos: np.ndarray, visible: np.ndarray, min_covisible: int = 20, candidates: int = 8,
                 max_gap: int | None = None, donors: list[np.ndarray] | None = None) -> np.ndarray:
    """Pattern fill: copy the shape of a donor marker's trajectory across each gap.

    The target is donor + offset, the offset taken from the measured samples at the gap's edges and blended
    linearly across an interior gap (constant for a gap at the take's edge). The donor is the best-ranked of the
    marker's candidates (:func:`rank_pattern_donors`, ``candidates`` of them; or ``donors``, a ranked index array
    per marker) that is visible on the whole gap and its edge frames. (Choosing per gap by trying the fill on
    stretches beside the gap was tried and was worse on average over the real captures.) Gaps without a fully
    visible candidate stay NaN. ``max_gap``: only fill gaps up to this many frames.
    """
    pos, visible = _check(pos, visible)
    out = _out(pos, visible)
    t = pos.shape[0]
    if donors is None:
        donors = rank_pattern_donors(pos, visible, min_covisible, candidates)
    vis_cum = np.vstack([np.zeros((1, visible.shape[1]), dtype=np.int64), np.cumsum(visible, axis=0)])

    def covered(cols: np.ndarray, lo: int, hi: int) -> np.ndarray:
        return (vis_cum[hi, cols] - vis_cum[lo, cols]) == (hi - lo)

    for j, s, e in zip(*_runs(visible)):
        length = e - s
        if (max_gap is not None and length > max_gap) or (s == 0 and e == t):
            continue
        cand = np.asarray(donors[j], dtype=np.int64)[:candidates]
        a = s - 1 if s > 0 else e                                  # measured edge frames of the gap
        b = e if e < t else s - 1
        cand = cand[covered(cand, min(a, b, s), max(a, b, e - 1) + 1)]
        if cand.size == 0:
            continue
        d = cand[0]
        rows = np.arange(s, e)
        out[rows, j] = _pattern_offsets(pos, j, np.array([d]), rows, a, b)[0]
    return out


# ---------------------------------------------------------------------------------------------------------------
# chain

# the local-frame regression fill lives in its own module, which builds on this one's rigid-fill pieces
from solver.capture.regression import fill_regression  # noqa: E402

METHODS: dict[str, Callable[..., np.ndarray]] = {
    "linear": fill_linear,
    "spline": fill_spline,
    "rigid": fill_rigid,
    "regression": fill_regression,
    "pattern": fill_pattern,
}


@dataclass
class FillResult:
    """positions: (T, M, 3), NaN where no method filled. method: (T, M) str, ``"measured"`` for visible samples,
    the method's name for filled ones, ``""`` where still missing."""

    positions: np.ndarray
    method: np.ndarray

    @property
    def filled(self) -> np.ndarray:
        """(T, M) True where a method filled a missing sample."""
        return (self.method != MEASURED) & (self.method != "")


def by_segment(method: Callable[..., np.ndarray], pos: np.ndarray, visible: np.ndarray, cuts=None,
               **kw) -> np.ndarray:
    """``method(pos, visible, **kw)`` on each segment of the take between ``cuts`` (frames where the take jumps,
    :func:`solver.capture.segments.find_cuts`) on its own, so that no gap is filled across a jump (a gap next to
    one is a gap at a take's edge); the plain call without cuts."""
    return per_segment(lambda p, v: method(p, v, **kw), cuts, *_check(pos, visible))


def fill(pos: np.ndarray, visible: np.ndarray, methods: Sequence[str] = DEFAULT_CHAIN,
         options: dict[str, dict] | None = None, progressive: bool = True, fps: float | None = None,
         cuts=None) -> FillResult:
    """Run fills in order; each one only fills what the ones before it left missing; with ``cuts``, each segment
    of the take on its own (:func:`by_segment`).

    options: keyword arguments per method name, e.g. ``{"spline": {"max_gap": 24}}``. fps: the capture rate, for the
    spline's default ``max_gap`` (:func:`max_gap_frames`) and the regression fill's time weighting (120 Hz when not
    given). progressive: later methods treat
    samples filled by earlier ones as known (so, e.g., a spline spans only the part of a gap rigid could not fill);
    with False each method sees only the measured samples.
    """
    pos, visible = _check(pos, visible)
    options = dict(options or {})
    out = _out(pos, visible)
    code = np.where(visible, MEASURED, "").astype("<U16")
    known = visible.copy()
    for name in methods:
        if name not in METHODS:
            raise ValueError(f"unknown fill method {name!r}; expected one of {', '.join(METHODS)}")
        kw = dict(options.get(name, {}))
        if name in FPS_METHODS and fps is not None:
            kw.setdefault("fps", fps)
        src_pos, src_vis = (out, known) if progressive else (pos, visible)
        res = by_segment(METHODS[name], src_pos, src_vis, cuts, **kw)
        new = ~known & np.isfinite(res).all(axis=-1)
        out[new] = res[new]
        code[new] = name
        known |= new
    return FillResult(out, code)
