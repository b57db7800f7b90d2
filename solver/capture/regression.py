"""Local-frame regression fill: a missing marker predicted from the shape of the markers around it.

The rigid fill assumes the target rides rigidly with its donors. Skin markers do not: a thigh marker slides as the
knee bends, a chest marker as the arms rise, and the donors that stay closest to rigid are not always the ones that
see the gap. This fill keeps the rigid fill's frame but lets what the rigid fill treats as noise predict the target.

Per marker, the context is up to ``context`` markers whose distance to it varies least over the take
(:func:`~solver.capture.donors.rank_rigid_donors` with looser thresholds). For each set of context markers visible
in a gap frame:

1. the training frames are those where the target and that set are all measured;
2. the set's mean shape is found by generalised Procrustes (two rounds of Kabsch alignment to the mean);
3. each frame gets a local frame: the set's centroid and the rotation that best aligns the set to the mean shape,
   both weighted by how rigidly each context marker moves with the target (1 / (distance std + 2 mm)^2), so the
   markers riding with the target define the frame and the others mostly feed the regression;
4. features are the set's deviation from the mean shape in that local frame (3 per marker), the output is the
   target in the local frame; a ridge regression maps one to the other (the rigid fill is the special case of a
   constant output), fitted per gap with the training frames weighted by their distance in time from the gap's
   middle (a Gaussian of ``time_scale`` seconds plus a floor of :data:`TIME_FLOOR`, so the whole take still
   counts): how a skin marker slides against its neighbours drifts over a take (the subject warms up, a strap
   settles, a marker base creeps), and the frames near the gap know the current relation best;
5. in the gap, the local frame and features come from the measured set, the regression gives the target's local
   position, the frame puts it back in the room.

Two context sizes, the best-ranked 6 and 8 visible context markers (:data:`CONTEXTS`), each give their own model
and fill, and each missing sample gets their mean (where only one has it, that one). Their errors are partly
independent, and the mean is better than either. Measured on the hidden samples of ``benchmarks/gapfill.py``'s
hold-outs (seeds 0 and 1, this fill alone; its mean error over the best classical fill's, averaged over the 36 and
35 file-protocol pairs): 6 alone 0.667 / 0.590, 6 and 8 0.623 / 0.561; at 512 training frames, 7 alone 0.652 /
0.585, 8 alone 0.652 / 0.590, and 4, 6 and 8 within 0.005 of 6 and 8 (but the best 4 can miss the markers that
carry a sliding one). A frame with fewer visible context markers gives both sizes the same set and model.

A marker that jumps in a frame (further than 2.5 cm from the mean of its neighbouring frames: a ghost, a swap, a
mislabelled frame, the random shifts of the synthetic data) counts as missing there, for the context and the target
alike, so one bad sample can neither tilt a frame nor teach the regression.

Each gap's prediction is then moved to join the measured samples at its edges: the prediction's error in the last
measured frame before the gap and the first after it is removed, blended linearly across the gap (what is left is
slow and the edges measure it). Gaps at a take's edges take the one correction they have. Where a frame's set of
visible context markers has fewer than ``min_train`` training frames (or 6 per context marker), its best-ranked 4,
then 3, are tried. Frames where fewer than ``min_context`` context markers are visible, or no set has enough training
frames, stay NaN (a marker measured in too few frames to learn from is the rigid fill's: in a chain it fills them;
giving such sets the target's mean local position instead was far worse than the rigid fill's donor choice, 9 ->
34 mm on Gait.c3d's long gaps).

On the real captures' hold-out (``benchmarks/gapfill.py``, runs of 10-60 frames) this more than halves the rigid
fill's error on the SFU jog (4.5 -> 1.9 mm) and cuts it by a third on the CMU 41-marker take 85_02 (9.8 -> 6.3 mm);
docs/gapfill_results.md has every take. The time weighting (with one context size) lowered the mean over the 18
takes of its error / the rigid fill's from 0.736 to 0.713 (runs of 10-60 frames) and from 0.686 to 0.667 (60-240)
against one fit per take (``time_scale=None``); scales of 0.5, 2 and 4 s and floors of 0.01 and 0.2 were within
0.012 of that, 4 s and 0.5 s the worst. Deterministic; measured samples are returned bit for bit.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from occlu.core.units import DEFAULT_FPS
from solver.capture.donors import (check_take, distance_stats, missing_runs, output_like,
                                   rank_rigid_donors)
from solver.capture.kabsch import local_frames, procrustes_frames

__all__ = ["fill_regression", "LocalModel"]

MAX_TRAIN = 256    # training frames per model, evenly spread over the take (1,024 gave the same fills, slower;
#                    weighted in time too: 512, 1,024 and 2,048 within 0.001 of each other on the real captures,
#                    and with two context sizes 256 within 0.002 of 512 (0.623 / 0.561 against 0.621 / 0.561
#                    in the module docstring's measure), 128 0.005 worse)
TIME_SCALE = 1.0   # s: the Gaussian width of the training frames' weight around a gap's middle (None: one fit)
TIME_FLOOR = 0.05  # every training frame's weight at least this (relative to a frame at the gap's middle)
TIME_BINS = 10     # training frames are summed in bins of time_scale / this; a gap's weights are the bins' (below)
MAX_SHAPE = 64     # frames for the mean shape (128 gave the same fills)
JUMP = 0.025      # m: a marker this far off the mean of its neighbouring frames has jumped (see _steady)
FRAME_NOISE = 0.002   # m: a context marker's weight in the local frame is 1 / (its distance std to the target + this)^2
CONTEXTS = (6, 8)  # context sizes whose fills are averaged (see the module docstring)


def _spread(rows: np.ndarray, most: int) -> np.ndarray:
    """At most ``most`` of ``rows``, evenly spread (all of them when there are few enough)."""
    if rows.size <= most:
        return rows
    return rows[np.linspace(0, rows.size - 1, most).round().astype(np.int64)]


@nb.njit(cache=True, nogil=True)
def _bin_sums(feats, y, starts):
    """Per run of rows starting at ``starts``: the sums of ``feats`` (N, F), ``y`` (N, 3), their outer products
    feats feats^T (F, F) and feats y^T (F, 3)."""
    nb_, nf = starts.size, feats.shape[1]
    sf, sy = np.zeros((nb_, nf)), np.zeros((nb_, 3))
    sff, sfy = np.zeros((nb_, nf, nf)), np.zeros((nb_, nf, 3))
    for b in range(nb_):
        stop = starts[b + 1] if b + 1 < nb_ else feats.shape[0]
        for t in range(starts[b], stop):
            for i in range(nf):
                fi = feats[t, i]
                sf[b, i] += fi
                for j in range(nf):
                    sff[b, i, j] += fi * feats[t, j]
                for j in range(3):
                    sfy[b, i, j] += fi * y[t, j]
            for j in range(3):
                sy[b, j] += y[t, j]
    return sf, sy, sff, sfy


class LocalModel:
    """The ridge regression of one target marker on one set of context markers (see the module docstring).

    ``weights`` (K,): each context marker's weight in the local frame (its centroid and rotation), so the markers
    that stay rigid with the target define the frame and the others mostly inform the features. ``time_scale``
    (frames): None for one fit to every training frame; else the fit is solved per ``center`` frame (cached),
    the training frames weighted by a Gaussian of this width around it plus :data:`TIME_FLOOR`."""

    def __init__(self, pos: np.ndarray, target: int, cols: np.ndarray, train: np.ndarray, ridge: float,
                 weights: np.ndarray, time_scale: float | None = None):
        self.cols, self.wk = np.asarray(cols), np.asarray(weights, dtype=np.float64) / np.sum(weights)
        self.ridge, self.time_scale = ridge, time_scale
        train = _spread(train, MAX_TRAIN)
        p = np.ascontiguousarray(pos[train[:, None], cols])                       # (N, K, 3)
        self.ref, feats, y = procrustes_frames(p, self.wk, _spread(np.arange(len(p)), MAX_SHAPE),
                                               np.ascontiguousarray(pos[train, target]))
        self._solved: dict[int | None, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        if time_scale is None:
            self._feats, self._y = feats, y
            self.mu, self.y_mean, self.w = self._solve(None)
        else:
            # sums per time bin: a gap's weighted fit is then a weighted sum over the bins, not over the frames
            width = self._width = max(1.0, float(time_scale) / TIME_BINS)
            b = np.floor(train / width).astype(np.int64)                  # train is sorted: bins are runs
            starts = np.flatnonzero(np.concatenate([[True], b[1:] != b[:-1]]))
            self._bin_n = np.diff(np.append(starts, len(b))).astype(np.float64)
            self._bin_t = np.add.reduceat(train.astype(np.float64), starts) / self._bin_n
            self._bin_f, self._bin_y, self._bin_ff, self._bin_fy = _bin_sums(feats, y, starts)

    def _solve(self, center: float | None):
        """(feature mean, output mean, coefficients) of the ridge fit, weighted around ``center`` (None: every
        training frame alike). Weighted, every training frame in a time bin takes the weight of the bin's mean time: a
        Gaussian of ``time_scale`` around ``center`` plus :data:`TIME_FLOOR`."""
        if center is None and self.time_scale is None:
            feats, y = self._feats, self._y
            mu, y_mean = feats.mean(axis=0), y.mean(axis=0)
            a = feats - mu
            g, rhs = a.T @ a, a.T @ (y - y_mean)
        else:
            om = np.ones(len(self._bin_n)) if center is None else \
                np.exp(-0.5 * ((self._bin_t - center) / self.time_scale) ** 2) + TIME_FLOOR     # per frame in a bin
            total = om @ self._bin_n
            mu, y_mean = om @ self._bin_f / total, om @ self._bin_y / total
            g = np.einsum("b,bij->ij", om, self._bin_ff) / total - np.outer(mu, mu)
            rhs = np.einsum("b,bij->ij", om, self._bin_fy) / total - np.outer(mu, y_mean)
        lam = self.ridge * np.trace(g) / g.shape[0] + 1e-12
        return mu, y_mean, np.linalg.solve(g + lam * np.eye(g.shape[0]), rhs)

    def coefficients(self, center: int | None = None):
        """(feature mean, output mean, coefficients) for a gap whose middle is frame ``center`` (rounded to the
        time bins' width: gaps whose middles share a bin share a fit)."""
        if self.time_scale is None:
            return self.mu, self.y_mean, self.w
        if center is None:
            if None not in self._solved:
                self._solved[None] = self._solve(None)
            return self._solved[None]
        key = int(round(center / self._width))
        if key not in self._solved:
            self._solved[key] = self._solve(key * self._width)
        return self._solved[key]

    def _frames(self, p: np.ndarray):
        c, r, dev = local_frames(p, self.wk, self.ref)
        return c, r, dev.reshape(len(p), -1)

    def predict(self, pos: np.ndarray, rows: np.ndarray, centers: np.ndarray | int | None = None) -> np.ndarray:
        """(R, 3) the target at ``rows`` of ``pos`` (NaN where missing), each row with the fit for a gap whose
        middle is its frame in ``centers`` (one for all, or one per row); NaN where a context marker is
        missing."""
        p = pos[rows[:, None], self.cols]
        out = np.full((len(rows), 3), np.nan)
        ok = np.isfinite(p).all(axis=(1, 2))
        if not ok.any():
            return out
        c, r, feats = self._frames(p[ok])
        local = np.empty((len(c), 3))
        cen = [None] * len(c) if centers is None else np.broadcast_to(np.asarray(centers), (len(rows),))[ok]
        for k in ([None] if centers is None else np.unique(cen)):
            sel = slice(None) if k is None else cen == k
            mu, y_mean, w = self.coefficients(None if k is None else int(k))
            local[sel] = y_mean + (feats[sel] - mu) @ w
        out[ok] = np.einsum("nji,nj->ni", r, local) + c
        return out


def _steady(measured: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(T, K) True where marker ``cols[k]`` is measured and did not jump in that frame: its distance from the mean
    of its measured neighbours in time (the frames before and after) is at most :data:`JUMP`; at the end of a
    measured run, its distance from the one neighbour it has is at most twice that. A ghost, a swap or a mislabelled
    frame jumps by centimetres; skin markers at capture rates move a few millimetres between frames, far less off
    the mean of their neighbours."""
    p = measured[:, cols]                                                          # (T, K, 3), NaN where missing
    ok = np.isfinite(p).all(axis=-1)
    if len(p) < 3:
        return ok
    prev = np.concatenate([np.full_like(p[:1], np.nan), p[:-1]])
    nxt = np.concatenate([p[1:], np.full_like(p[:1], np.nan)])
    have_p, have_n = np.isfinite(prev).all(-1), np.isfinite(nxt).all(-1)
    both = np.where((have_p & have_n)[..., None], 0.5 * (np.nan_to_num(prev) + np.nan_to_num(nxt)), np.nan)
    ref = np.where(have_p[..., None] & ~have_n[..., None], prev, np.where(have_n[..., None] & ~have_p[..., None],
                                                                          nxt, both))
    limit = np.where(have_p & have_n, JUMP, 2.0 * JUMP)                            # one side: a step, not a bend
    with np.errstate(invalid="ignore"):
        jumped = np.linalg.norm(p - ref, axis=-1) > limit
    return ok & ~jumped


def _first_bits(bits: np.ndarray, k: int) -> np.ndarray:
    """``bits`` with only the ``k`` lowest set bits of each kept (the ``k`` best-ranked visible context markers)."""
    out = np.zeros_like(bits)
    rest = bits.copy()
    for _ in range(k):
        low = rest & -rest
        out |= low
        rest ^= low
    return out


def _predict_grouped(model, measured: np.ndarray, rows: np.ndarray, keys: np.ndarray,
                     centers: np.ndarray) -> np.ndarray:
    """(R, 3) predictions at ``rows``, each from ``model(key)`` of its context set with the fit for its gap's
    middle frame ``centers`` (NaN where there is no model)."""
    out = np.full((rows.size, 3), np.nan)
    for b in np.unique(keys):
        m = model(int(b))
        if m is not None:
            sel = keys == b
            out[sel] = m.predict(measured, rows[sel], centers[sel])
    return out


def fill_regression(pos: np.ndarray, visible: np.ndarray, context: int | tuple[int, ...] = CONTEXTS,
                    candidates: int = 10, min_context: int = 3, max_std: float = 0.06, max_rel_std: float = 0.3,
                    min_covisible: int = 20, ridge: float = 1e-2, min_train: int = 40, max_gap: int | None = None,
                    donors: list[np.ndarray] | None = None, fps: float = DEFAULT_FPS,
                    time_scale: float | None = TIME_SCALE, only: np.ndarray | None = None) -> np.ndarray:
    """Local-frame regression fill (see the module docstring).

    ``candidates``: context markers per target, ranked by :func:`~solver.capture.donors.rank_rigid_donors` with
    ``max_std``, ``max_rel_std`` and ``min_covisible`` (or ``donors``, a ranked index array per marker); a frame's
    model uses the best-ranked ``context`` of them that are visible. ``context`` may be several sizes (default
    :data:`CONTEXTS`): each gives its own fill, edges joined, and a sample gets the mean of those that have it.
    ``ridge``: the regularisation, relative to the features' mean variance. ``min_train``: the fewest training
    frames a set needs (and at least 6 per context marker). ``max_gap``: only fill gaps up to this many frames.
    ``only``: (T, M) bool, fill only the gaps that hold one of these samples (the others stay NaN): `--fill auto`
    scores the fill on the holes it hid and needs nothing else of that take.
    """
    sizes = (int(context),) if np.isscalar(context) else tuple(int(c) for c in context)
    if not sizes or min(sizes) < 1:
        raise ValueError(f"context must be one or more positive sizes, got {context!r}")
    pos, visible = check_take(pos, visible)
    out = output_like(pos, visible)
    mk, st, sp = missing_runs(visible, max_gap)
    if only is not None and mk.size:
        only = np.asarray(only, dtype=bool)
        if only.shape != visible.shape:
            raise ValueError(f"only must be {visible.shape}, got {only.shape}")
        hits = np.concatenate([np.zeros((1, only.shape[1]), dtype=np.int64), np.cumsum(only, axis=0)])
        wanted = hits[sp, mk] > hits[st, mk]                              # the run holds an ``only`` sample
        mk, st, sp = mk[wanted], st[wanted], sp[wanted]
    if mk.size == 0:
        return out
    t = pos.shape[0]
    measured = np.where(visible[..., None], pos, np.nan)
    clean = measured.copy()
    steady = _steady(measured, np.arange(pos.shape[1]))                  # each marker's test is its own
    stats = distance_stats(pos, visible)
    scale = None if time_scale is None else float(time_scale) * float(fps)
    if scale is not None and not scale > 0:
        raise ValueError(f"time_scale and fps must be positive, got {time_scale} s at {fps} Hz")
    if donors is None:
        donors = rank_rigid_donors(pos, visible, max_std, max_rel_std, min_covisible, candidates, stats)
    for j in np.unique(mk):
        cj = np.asarray(donors[j], dtype=np.int64)[:min(candidates, 62)]
        if cj.size < min_context:
            continue
        keep = steady[:, np.concatenate([[j], cj])]                       # (T, 1 + K): measured, not jumped
        ctx = keep[:, 1:]
        target_ok = visible[:, j] & keep[:, 0]
        visible_bits = (ctx.astype(np.int64) << np.arange(cj.size)).sum(axis=1)
        # one model per context set, shared by the sizes (a frame with few visible context markers gives every
        # size the same set)
        models: dict[int, LocalModel | None] = {}

        def model(b: int) -> LocalModel | None:
            """The model on the visible context set ``b`` (bits over ``cj``); where that set has too few training
            frames, the one on its best-ranked 4, then 3, members."""
            if b not in models:
                members = [i for i in range(cj.size) if (b >> i) & 1]
                m = None
                for size in sorted({len(members), 4, 3}, reverse=True):
                    if size > len(members) or size < min_context or m is not None:
                        continue
                    cols = cj[members[:size]]
                    train = np.flatnonzero(target_ok & ctx[:, members[:size]].all(axis=1))
                    if train.size >= max(min_train, 6 * cols.size):
                        key = sum(1 << i for i in members[:size])
                        m = models.get(key) if key != b else None
                        if m is None:
                            m = LocalModel(pos, int(j), cols, train, ridge,
                                           1.0 / (np.nan_to_num(stats[0][j, cols], posinf=1.0) + FRAME_NOISE) ** 2,
                                           scale)
                            models.setdefault(key, m)
                models[b] = m
            return models[b]

        gs, ge = st[mk == j], sp[mk == j]
        lens = ge - gs
        rows = np.repeat(gs - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens) + np.arange(lens.sum())
        gap_of = np.repeat(np.arange(gs.size), lens)
        middle = (gs + ge - 1) // 2                                       # each gap's fit is weighted around here
        clean[:, cj] = np.where(ctx[..., None], measured[:, cj], np.nan)   # the context without its jumps
        total, count = np.zeros((rows.size, 3)), np.zeros(rows.size)
        done: list[tuple[np.ndarray, np.ndarray]] = []
        for size in sizes:
            bits = _first_bits(visible_bits, size)
            # a size whose context set is another size's in every frame (few candidates) has that one's fill
            same = next((f for b, f in done if np.array_equal(b, bits)), None)
            filled = same if same is not None else \
                _fill_gaps(model, clean, pos[:, j], bits, rows, gap_of, gs, ge, lens, middle, t)
            done.append((bits, filled))
            ok = np.isfinite(filled).all(-1)
            total[ok] += filled[ok]
            count[ok] += 1
        out[rows, j] = np.where(count[:, None] > 0, total / np.maximum(count, 1)[:, None], np.nan)
        clean[:, cj] = measured[:, cj]
    return out


def _fill_gaps(model, clean: np.ndarray, target: np.ndarray, bits: np.ndarray, rows: np.ndarray,
               gap_of: np.ndarray, gs: np.ndarray, ge: np.ndarray, lens: np.ndarray, middle: np.ndarray,
               t: int) -> np.ndarray:
    """(R, 3) one context size's fill of one marker's gap samples ``rows`` (gaps ``gs``-``ge``): each frame's
    prediction from the model of its visible context set ``bits``, joined to the measured ``target`` samples at
    the gap's edges, with the model of the gap frame next to each edge (NaN where there is no model)."""
    r, g = rows.size, gs.size
    # the gap samples and the edge frames before and after each gap, in one pass per context set
    allp = _predict_grouped(model, clean, np.concatenate([rows, np.maximum(gs - 1, 0), np.minimum(ge, t - 1)]),
                            np.concatenate([bits[rows], bits[gs], bits[ge - 1]]),
                            np.concatenate([middle[gap_of], middle, middle]))
    pred, edge_b, edge_a = allp[:r], allp[r:r + g], allp[r + g:]
    has_b, has_a = gs > 0, ge < t
    first, last = np.cumsum(np.concatenate([[0], lens[:-1]])), np.cumsum(lens) - 1
    corr_b = np.where((has_b & np.isfinite(pred[first]).all(-1))[:, None], target[np.maximum(gs - 1, 0)] - edge_b,
                      np.nan)
    corr_a = np.where((has_a & np.isfinite(pred[last]).all(-1))[:, None], target[np.minimum(ge, t - 1)] - edge_a,
                      np.nan)
    ok_b, ok_a = np.isfinite(corr_b).all(-1), np.isfinite(corr_a).all(-1)
    corr_b = np.where(ok_b[:, None], corr_b, np.where(ok_a[:, None], corr_a, 0.0))   # one side: its value
    corr_a = np.where(ok_a[:, None], corr_a, corr_b)
    w = ((rows - (gs[gap_of] - 1)) / (lens[gap_of] + 1.0))[:, None]
    return pred + (1.0 - w) * corr_b[gap_of] + w * corr_a[gap_of]
