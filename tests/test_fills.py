"""Classical gap fills (solver.capture.fills) and the hold-out protocol (solver.capture.holdout).

Synthetic takes with known answers, plus two hold-out checks on real captures that skip without ../shared/data.
"""
from __future__ import annotations

import numpy as np
import pytest

from solver.capture import fills as F
from solver.capture import holdout as H


# ---------------------------------------------------------------------------------------------------------------
# synthetic data


def _rotation(angle: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations about unit ``axis`` by ``angle`` (T,) (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def rigid_take(t: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Markers 0-4 on one rigid body tumbling and translating; marker 5 swings on its own (not rigid with them).
    Returns (pos (T, 6, 3), visible all True)."""
    rng = np.random.default_rng(seed)
    body = rng.normal(size=(5, 3)) * 0.08                         # a 5-marker cluster, ~10 cm across
    time = np.arange(t) / 100.0
    axis = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    rot = _rotation(1.5 * np.sin(2.0 * time), axis)
    trans = np.stack([0.5 * time, 0.2 * np.sin(3 * time), 1.0 + 0.1 * np.cos(time)], axis=1)
    pos = np.einsum("tij,mj->tmi", rot, body) + trans[:, None]
    free = trans + 0.3 * np.stack([np.sin(5 * time), np.cos(7 * time), np.sin(3 * time + 1)], axis=1)
    pos = np.concatenate([pos, free[:, None]], axis=1)
    return pos, np.ones((t, 6), dtype=bool)


def holes(pos: np.ndarray, visible: np.ndarray, spans: list[tuple[int, int, int]]):
    """Copies with samples missing: spans of (marker, start, stop)."""
    vis = visible.copy()
    for m, a, b in spans:
        vis[a:b, m] = False
    p = pos.copy()
    p[~vis] = np.nan
    return p, vis


# ---------------------------------------------------------------------------------------------------------------
# gaps


def test_find_gaps_and_lengths():
    vis = np.ones((10, 3), dtype=bool)
    vis[0:2, 0] = False        # edge at start
    vis[4:7, 0] = False        # interior
    vis[8:10, 1] = False       # edge at end
    vis[:, 2] = False          # never seen: one gap touching both edges
    gaps = F.find_gaps(vis)
    assert [(g.marker, g.start, g.stop, g.at_start, g.at_end) for g in gaps] == [
        (0, 0, 2, True, False), (0, 4, 7, False, False), (1, 8, 10, False, True), (2, 0, 10, True, True)]
    assert gaps[1].length == 3 and gaps[1].interior and not gaps[0].interior
    length, interior = F.gap_lengths(vis)
    assert length[5, 0] == 3 and interior[5, 0] and length[0, 0] == 2 and not interior[0, 0]
    assert length[3, 0] == 0 and length[9, 1] == 2 and not interior[9, 1]
    assert F.find_gaps(np.ones((5, 2), dtype=bool)) == []


def test_max_gap_frames():
    assert F.max_gap_frames(120) == 30
    assert F.max_gap_frames(100, 0.1) == 10
    assert F.max_gap_frames(1, 0.1) == 1


def test_bad_shapes_raise():
    with pytest.raises(ValueError):
        F.fill_linear(np.zeros((5, 2)), np.ones((5, 2), dtype=bool))
    with pytest.raises(ValueError):
        F.fill_rigid(np.zeros((5, 2, 3)), np.ones((5, 3), dtype=bool))
    with pytest.raises(ValueError):
        F.fill(np.zeros((5, 2, 3)), np.ones((5, 2), dtype=bool), methods=["nope"])


# ---------------------------------------------------------------------------------------------------------------
# linear and spline


def test_linear_interior_exact_edges_left_alone():
    t = np.arange(50.0)
    pos = np.stack([t * 0.01, 1 - t * 0.02, np.full_like(t, 0.5)], axis=1)[:, None].repeat(2, axis=1)
    p, v = holes(pos, np.ones((50, 2), dtype=bool), [(0, 10, 20), (0, 45, 50), (1, 0, 5), (1, 30, 33)])
    out = F.fill_linear(p, v)
    np.testing.assert_allclose(out[10:20, 0], pos[10:20, 0], atol=1e-12)
    np.testing.assert_allclose(out[30:33, 1], pos[30:33, 1], atol=1e-12)
    assert np.isnan(out[45:, 0]).all() and np.isnan(out[:5, 1]).all()
    assert np.array_equal(out[v], pos[v])
    short = F.fill_linear(p, v, max_gap=5)
    assert np.isnan(short[10:20, 0]).all() and np.isfinite(short[30:33, 1]).all()


def test_spline_reproduces_cubic_and_respects_max_gap():
    t = np.arange(100.0) / 100.0
    traj = np.stack([t ** 3 - t, 2 * t ** 2, 0.3 - t ** 3], axis=1)
    pos = traj[:, None].repeat(2, axis=1)
    p, v = holes(pos, np.ones((100, 2), dtype=bool), [(0, 40, 60), (1, 10, 80), (1, 95, 100)])
    out = F.fill_spline(p, v, max_gap=30)
    np.testing.assert_allclose(out[40:60, 0], traj[40:60], atol=1e-10)
    assert np.isnan(out[10:80, 1]).all()            # longer than max_gap
    assert np.isnan(out[95:, 1]).all()              # at the edge: never extrapolated
    assert np.array_equal(out[v], pos[v])
    # default max gap: 0.25 s at fps
    assert np.isfinite(F.fill_spline(p, v, fps=100.0)[40:60, 0]).all()
    assert np.isnan(F.fill_spline(p, v, fps=40.0)[40:60, 0]).all()
    assert np.isfinite(F.fill_spline(p, v, max_gap=float("inf"))[10:80, 1]).all()


def test_spline_with_little_support_falls_back_to_low_degree():
    pos = np.zeros((6, 1, 3))
    pos[:, 0, 0] = np.arange(6.0)
    p, v = holes(pos, np.ones((6, 1), dtype=bool), [(0, 1, 5)])   # one visible frame each side
    out = F.fill_spline(p, v)
    np.testing.assert_allclose(out[1:5, 0, 0], [1, 2, 3, 4], atol=1e-12)


# ---------------------------------------------------------------------------------------------------------------
# rigid


def test_rigid_donors_exclude_the_non_rigid_marker():
    pos, vis = rigid_take()
    ranked = F.rank_rigid_donors(pos, vis)
    for j in range(5):
        assert set(ranked[j].tolist()) == set(range(5)) - {j}
    assert 5 not in np.concatenate(ranked[:5])


def test_rigid_fills_rigid_body_exactly_incl_edges():
    pos, vis = rigid_take()
    p, v = holes(pos, vis, [(0, 50, 110), (2, 0, 30), (3, 170, 200)])
    out = F.fill_rigid(p, v)
    assert np.array_equal(out[v], pos[v])
    miss = ~v
    np.testing.assert_allclose(out[miss], pos[miss], atol=1e-9)


def test_rigid_uses_other_donors_when_one_drops_out():
    pos, vis = rigid_take()
    # target 0 missing 40-120; donor 1 also missing in the middle of it, donor 2 at its start
    p, v = holes(pos, vis, [(0, 40, 120), (1, 60, 90), (2, 35, 50)])
    out = F.fill_rigid(p, v)
    np.testing.assert_allclose(out[40:120, 0], pos[40:120, 0], atol=1e-9)


def test_rigid_noisy_body_small_error():
    pos, vis = rigid_take(t=300, seed=3)
    noisy = pos + np.random.default_rng(1).normal(size=pos.shape) * 0.0005    # 0.5 mm noise
    p, v = holes(noisy, vis, [(1, 100, 160), (4, 200, 240)])
    out = F.fill_rigid(p, v)
    err = np.linalg.norm(out[~v] - pos[~v], axis=-1)
    assert err.mean() < 0.002 and np.array_equal(out[v], noisy[v])
    assert np.isnan(F.fill_rigid(p, v, max_error=1e-6)[~v]).all()     # no set predicts 0.5 mm noise that well


def test_rigid_leaves_nan_without_three_donors():
    pos, vis = rigid_take()
    # only markers 0, 1, 2 and the free one: target 0 has 2 rigid donors
    sub = pos[:, [0, 1, 2, 5]]
    p, v = holes(sub, np.ones((200, 4), dtype=bool), [(0, 50, 80)])
    assert np.isnan(F.fill_rigid(p, v)[50:80, 0]).all()
    # enough donors, but all of them missing in part of the gap
    p, v = holes(pos, vis, [(0, 50, 80), (1, 60, 70), (2, 60, 70), (3, 60, 70)])
    out = F.fill_rigid(p, v)
    assert np.isnan(out[60:70, 0]).all()
    np.testing.assert_allclose(out[50:60, 0], pos[50:60, 0], atol=1e-9)


def test_rigid_rejects_collinear_donors():
    t = 100
    rng = np.random.default_rng(0)
    line = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]])      # 4 collinear donors
    target = np.array([[0.1, 0.1, 0.0]])
    body = np.concatenate([target, line])
    rot = _rotation(np.linspace(0, 1, t), np.array([0.0, 0.0, 1.0]))
    pos = np.einsum("tij,mj->tmi", rot, body) + rng.normal(size=(1, 1, 3))
    p, v = holes(pos, np.ones((t, 5), dtype=bool), [(0, 40, 60)])
    assert np.isnan(F.fill_rigid(p, v)[40:60, 0]).all()


def test_rigid_max_gap_and_explicit_donors():
    pos, vis = rigid_take()
    p, v = holes(pos, vis, [(0, 10, 20), (0, 100, 180)])
    out = F.fill_rigid(p, v, max_gap=20)
    assert np.isfinite(out[10:20, 0]).all() and np.isnan(out[100:180, 0]).all()
    donors = [np.array([1, 2, 3])] + [np.zeros(0, dtype=np.int64)] * 5
    out = F.fill_rigid(p, v, donors=donors)
    np.testing.assert_allclose(out[~v], pos[~v], atol=1e-9)


# ---------------------------------------------------------------------------------------------------------------
# pattern


def test_pattern_copies_donor_shape_with_blended_offset():
    t = np.arange(120.0) / 60.0
    donor = np.stack([np.sin(3 * t), np.cos(2 * t), t], axis=1)
    drift = np.stack([0.1 + 0.01 * t, -0.05 + 0 * t, 0.2 - 0.02 * t], axis=1)   # offset linear in time
    other = np.stack([t, t ** 2, np.sin(9 * t)], axis=1)
    pos = np.stack([donor + drift, donor, other], axis=1)
    p, v = holes(pos, np.ones((120, 3), dtype=bool), [(0, 30, 90)])
    out = F.fill_pattern(p, v)
    np.testing.assert_allclose(out[30:90, 0], pos[30:90, 0], atol=1e-12)
    assert F.rank_pattern_donors(p, v)[0][0] == 1


def test_pattern_edge_gap_uses_constant_offset_and_needs_a_visible_donor():
    t = np.arange(80.0) / 40.0
    donor = np.stack([np.sin(t), t, np.cos(t)], axis=1)
    pos = np.stack([donor + [0.1, 0.2, 0.3], donor], axis=1)
    p, v = holes(pos, np.ones((80, 2), dtype=bool), [(0, 60, 80)])
    np.testing.assert_allclose(F.fill_pattern(p, v)[60:, 0], pos[60:, 0], atol=1e-12)
    p, v = holes(pos, np.ones((80, 2), dtype=bool), [(0, 20, 40), (1, 30, 35)])
    assert np.isnan(F.fill_pattern(p, v)[20:40, 0]).all()


# ---------------------------------------------------------------------------------------------------------------
# chain


def test_chain_reports_methods_and_keeps_measured_samples():
    pos, vis = rigid_take()
    p, v = holes(pos, vis, [(0, 50, 110), (5, 20, 25), (5, 190, 200)])
    res = F.fill(p, v, fps=100.0)
    assert res.positions.shape == pos.shape and res.method.shape == vis.shape
    assert (res.method[v] == F.MEASURED).all()
    assert F.DEFAULT_CHAIN[0] == "regression" and (res.method[50:110, 0] == "regression").all()
    assert np.abs(res.positions[50:110, 0] - pos[50:110, 0]).max() < 1e-5   # the free marker's small frame weight
    assert (res.method[20:25, 5] == "spline").all()        # the free marker has no rigid donors (nor context)
    assert (res.method[190:, 5] == "pattern").all()        # edge gap: spline/linear never extrapolate
    assert res.filled.sum() == (~v).sum()
    assert np.array_equal(res.positions[v], pos[v])
    only_linear = F.fill(p, v, methods=["linear"])
    assert (only_linear.method[190:, 5] == "").all() and np.isnan(only_linear.positions[190:, 5]).all()


def test_chain_progressive_uses_earlier_fills():
    pos, vis = rigid_take()
    p, v = holes(pos, vis, [(5, 40, 60)])
    a = F.fill(p, v, methods=["spline"], options={"spline": {"max_gap": 5}})
    assert (a.method[40:60, 5] == "").all()
    b = F.fill(p, v, methods=["linear", "spline"])
    assert (b.method[40:60, 5] == "linear").all()


def test_fills_are_deterministic_and_measured_bits_exact():
    pos, vis = rigid_take(seed=5)
    noisy = pos + np.random.default_rng(2).normal(size=pos.shape) * 1e-3
    p, v = holes(noisy, vis, [(0, 30, 70), (1, 100, 150), (3, 0, 20), (5, 60, 90)])
    for fn in (F.fill_linear, F.fill_spline, F.fill_rigid, F.fill_pattern):
        one, two = fn(p, v), fn(p, v)
        assert np.array_equal(one, two, equal_nan=True)
        assert np.array_equal(one[v].view(np.int64), noisy[v].view(np.int64))
        nan = np.isnan(one)
        assert (nan.all(axis=-1) == nan.any(axis=-1)).all()        # whole samples, never single coordinates


def test_degenerate_takes_do_not_break_any_fill():
    pos, vis = rigid_take(t=50)
    never = vis.copy()
    never[:, 2] = False                                            # a marker that is never seen
    cases = [(pos, vis), (pos, never), (pos[:, :1], vis[:, :1]), (pos[:1], never[:1]), (pos[:0], vis[:0])]
    for p, v in cases:
        p = np.where(v[..., None], p, np.nan)
        for fn in (F.fill_linear, F.fill_spline, F.fill_rigid, F.fill_pattern, lambda a, b: F.fill(a, b).positions):
            out = fn(p, v)
            assert out.shape == p.shape and np.array_equal(out[v], p[v])
    out = F.fill(np.where(never[..., None], pos, np.nan), never)
    assert np.isnan(out.positions[:, 2]).all() and (out.method[:, 2] == "").all()


# ---------------------------------------------------------------------------------------------------------------
# hold-out


#: the mask the protocol as first written in benchmarks/holdout.py drew for the case below (sha256 of packbits): pins the
#: library's draws to it, so hold-out numbers quoted before and after the move are comparable
ORIGINAL_MASK_SHA256 = "e91f785942ae1b26c1ef4a5ef696b978c3c26d1b5c640620affe1753852457a5"


def test_hide_runs_matches_the_original_protocol():
    rng = np.random.default_rng(0)
    vis = rng.random((500, 12)) > 0.05
    cols = np.array([0, 2, 3, 7, 11])
    got = H.hide_runs(vis, cols, 0.1, np.random.default_rng(7))
    import hashlib

    assert hashlib.sha256(np.packbits(got).tobytes()).hexdigest() == ORIGINAL_MASK_SHA256 and got.sum() == 240
    assert not (got & ~vis).any()
    assert not got[:, np.setdiff1d(np.arange(12), cols)].any()
    assert got.sum() >= 0.1 * vis[:, cols].sum()
    assert got.sum() < 0.1 * vis[:, cols].sum() + 60
    long = H.hide_runs(vis, cols, 0.1, np.random.default_rng(7), 60, 240)
    assert not np.array_equal(long, got)
    pos = np.random.default_rng(1).normal(size=(500, 12, 3))
    p, v, hidden = H.make_holdout(pos, vis, 0.1, np.random.default_rng(7), columns=cols)
    assert np.array_equal(hidden, got) and np.array_equal(v, vis & ~got) and np.isnan(p[got]).all()


def test_apply_holdout_and_scores():
    truth = np.zeros((4, 2, 3))
    vis = np.ones((4, 2), dtype=bool)
    hidden = np.zeros((4, 2), dtype=bool)
    hidden[0:3, 0] = True
    p, v = H.apply_holdout(truth, vis, hidden)
    assert np.isnan(p[hidden]).all() and not v[hidden].any() and v[~hidden].all()
    assert np.isfinite(truth).all()                                 # input untouched
    filled = p.copy()
    filled[0, 0] = [0.001, 0, 0]
    filled[1, 0] = [0, 0.003, 0]                                    # frame 2 left unfilled
    s = H.score_holdout(filled, truth, hidden)
    assert (s.n_hidden, s.n_filled) == (3, 2)
    assert s.coverage == pytest.approx(2 / 3)
    assert s.mean_mm == pytest.approx(2.0) and s.median_mm == pytest.approx(2.0) and s.max_mm == pytest.approx(3.0)
    assert s.p95_mm == pytest.approx(np.percentile([1.0, 3.0], 95))
    none = H.score_holdout(p, truth, hidden)
    assert none.n_filled == 0 and np.isnan(none.mean_mm)
    moved = truth.copy()
    moved[3, 1] = [0, 0, 0.004]
    assert H.visible_residual(moved, truth, v) == pytest.approx(4.0 / 5)
    assert H.visible_residual(truth, truth, np.zeros((4, 2), dtype=bool)) != H.visible_residual(truth, truth, v)


def test_usable_columns():
    vis = np.zeros((100, 3), dtype=bool)
    vis[:, 0] = True
    vis[:5, 1] = True            # 5 % of frames: almost never
    vis[:20, 2] = True
    assert H.usable_columns(vis).tolist() == [0, 2]
    assert H.usable_columns(vis, 0.01).tolist() == [0, 1, 2]


# ---------------------------------------------------------------------------------------------------------------
# real captures (skip without ../shared/data)


def _holdout(path, method, lo=10, hi=60):
    from occlu.formats import load_capture

    cap = load_capture(path)
    cols = H.usable_columns(cap.visible)
    hidden = H.hide_runs(cap.visible, cols, 0.1, np.random.default_rng(0), lo, hi)
    p, v = H.apply_holdout(cap.positions, cap.visible, hidden)
    out = method(p, v, cap)
    assert np.array_equal(out[v], cap.positions[v])
    return H.score_holdout(out, cap.positions, hidden)


def test_real_squat_rigid_fill_is_millimetre_accurate(shared_data):
    path = shared_data / "c3d" / "nimblephysics" / "squat.c3d"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    s = _holdout(path, lambda p, v, cap: F.fill_rigid(p, v))
    assert s.coverage > 0.95 and s.mean_mm < 3.0


def test_real_sfu_chain_fills_everything_under_a_centimetre(shared_data):
    path = shared_data / "sfu" / "0005_Jogging001.txt"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    res = {}

    def chain(p, v, cap):
        res["r"] = F.fill(p, v, fps=cap.fps)
        return res["r"].positions

    s = _holdout(path, chain)
    assert s.coverage == 1.0 and s.mean_mm < 5.0
    assert (res["r"].method == F.DEFAULT_CHAIN[0]).sum() > 0.9 * s.n_hidden


def test_distance_stats_are_shared_between_calls_on_the_same_take_and_read_only():
    from solver.capture.donors import distance_stats

    rng = np.random.default_rng(5)
    pos = rng.normal(size=(50, 6, 3))
    vis = rng.random((50, 6)) > 0.2
    a = distance_stats(pos, vis)
    b = distance_stats(pos.copy(), vis.copy())                     # same content: the same result, not recomputed
    assert all(x is y for x, y in zip(a, b))
    with pytest.raises(ValueError):
        a[0][0, 1] = 0.0                                            # read-only: a caller cannot spoil the shared copy
    pos2 = pos.copy()
    pos2[~vis] = 99.0                                               # hidden samples do not matter
    assert distance_stats(pos2, vis)[0] is a[0]
    pos2[vis.nonzero()[0][0], vis.nonzero()[1][0]] += 0.5           # a visible one does
    c = distance_stats(pos2, vis)
    assert c[0] is not a[0] and not np.array_equal(c[1], a[1])
    vis2 = vis.copy()
    vis2[0, 0] = not vis2[0, 0]
    assert distance_stats(pos, vis2)[2][0, 0] != a[2][0, 0]
