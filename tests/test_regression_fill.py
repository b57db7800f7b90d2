"""The local-frame regression fill (solver/capture/regression.py): exact on rigid bodies, better than the rigid fill
where skin slides with a joint, bit-exact on measured samples, NaN where it has no context, and on a real capture."""
from __future__ import annotations

import numpy as np
import pytest

from solver.capture import fills as F
from solver.capture import holdout as H
from solver.capture.regression import fill_regression
from tests.test_fills import holes, rigid_take


def _rotation_z(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros((angle.size, 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def sliding_limb(t: int = 600, seed: int = 0, drift: float = 0.0) -> np.ndarray:
    """A thigh (markers 0-3) and a shank (markers 4-6) hinged at a knee that bends 0-90 degrees, the whole limb
    tumbling in the room at 100 Hz; marker 7 is a skin marker on the thigh that slides 4 cm along it as the knee
    bends (as a real thigh marker does); with ``drift``, how far it slides per radian of knee changes by that
    much (metres) from the first frame to the last (a marker base that creeps). Returns pos (T, 8, 3)."""
    rng = np.random.default_rng(seed)
    time = np.arange(t) / 100.0
    knee = 0.8 * (1.0 - np.cos(4.0 * time))                                   # 0 .. 1.6 rad
    thigh = np.array([[0.05, 0.20, 0.0], [-0.04, 0.25, 0.03], [0.0, 0.10, -0.05], [0.05, 0.05, 0.04]])
    shank = np.array([[0.04, -0.10, 0.0], [-0.04, -0.20, 0.03], [0.0, -0.30, -0.04]])
    shank_pos = np.einsum("tij,mj->tmi", _rotation_z(knee), shank)           # about the knee at the origin
    slide = np.stack([0.06 + 0.0 * knee, 0.12 + (0.025 + drift * (time / time[-1] - 0.5)) * knee,
                      0.045 + 0.0 * knee], axis=1)
    local = np.concatenate([np.broadcast_to(thigh, (t, 4, 3)), shank_pos, slide[:, None]], axis=1)
    axis = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    ang = 1.2 * np.sin(0.7 * time)
    rot = np.eye(3) + np.sin(ang)[:, None, None] * k + (1 - np.cos(ang))[:, None, None] * (k @ k)
    trans = np.stack([0.4 * time, 0.1 * np.sin(time), 0.9 + 0.05 * np.cos(2 * time)], axis=1)
    return np.einsum("tij,tmj->tmi", rot, local) + trans[:, None] + rng.normal(size=(t, 8, 3)) * 2e-4


def test_regression_fills_a_rigid_body_exactly():
    pos, vis = rigid_take(t=300)
    p, v = holes(pos, vis, [(0, 40, 90), (2, 150, 200), (1, 0, 25)])
    out = fill_regression(p, v, max_std=0.03)
    gap = ~v[:, :5]
    assert np.isfinite(out[:, :5][gap]).all()
    assert np.abs(out[:, :5][gap] - pos[:, :5][gap]).max() < 1e-9


def test_regression_beats_rigid_on_a_sliding_skin_marker():
    pos = sliding_limb()
    vis = np.ones(pos.shape[:2], dtype=bool)
    spans = [(7, a, a + 120) for a in range(30, 480, 150)]   # 1-2 knee bends per gap
    p, v = holes(pos, vis, spans)
    gap = ~v
    err = {}
    for name, fn in (("rigid", F.fill_rigid), ("regression", fill_regression)):
        out = fn(p, v, max_std=0.1, max_rel_std=0.5)
        assert np.isfinite(out[gap]).all(), name
        err[name] = np.linalg.norm(out[gap] - pos[gap], axis=-1).mean()
    assert err["regression"] < 0.5 * err["rigid"], err
    assert err["regression"] < 2e-3, err


def test_regression_measured_bits_exact_deterministic_and_whole_samples():
    pos = sliding_limb(seed=3)
    vis = np.ones(pos.shape[:2], dtype=bool)
    p, v = holes(pos, vis, [(7, 100, 160), (0, 10, 40), (5, 300, 420), (7, 560, 600)])
    one, two = fill_regression(p, v), fill_regression(p, v)
    assert np.array_equal(one, two, equal_nan=True)
    assert np.array_equal(one[v].view(np.int64), pos[v].view(np.int64))
    nan = np.isnan(one)
    assert (nan.all(axis=-1) == nan.any(axis=-1)).all()
    assert np.isfinite(one[559:600, 7]).all()                                 # a gap at the take's end: filled


def test_regression_weighted_in_time_follows_a_drifting_marker():
    """Where how the marker slides drifts over the take, the fit weighted around each gap (the default) follows
    it; one fit over the take averages it."""
    pos = sliding_limb(drift=0.05)
    vis = np.ones(pos.shape[:2], dtype=bool)
    spans = [(7, a, a + 60) for a in (20, 140, 260, 380, 500)]
    p, v = holes(pos, vis, spans)
    gap = ~v
    local = np.linalg.norm(fill_regression(p, v, fps=100.0)[gap] - pos[gap], axis=-1).mean()
    whole = np.linalg.norm(fill_regression(p, v, fps=100.0, time_scale=None)[gap] - pos[gap], axis=-1).mean()
    assert local < 0.6 * whole, (local, whole)   # 2.0 against 4.4 mm
    assert whole > 2e-3, whole                 # the drift is there to follow
    # without drift the two agree closely, and the time scale is checked
    pos = sliding_limb()
    p, v = holes(pos, vis, spans)
    a, b = fill_regression(p, v, fps=100.0), fill_regression(p, v, fps=100.0, time_scale=None)
    assert np.abs(a[gap] - b[gap]).max() < 1e-3
    with pytest.raises(ValueError, match="time_scale"):
        fill_regression(p, v, time_scale=0.0)


def test_regression_needs_enough_context_and_training():
    pos, vis = rigid_take(t=200)
    p, v = holes(pos, vis, [(0, 50, 80)] + [(m, 40, 100) for m in (1, 2, 3)])   # 1 context marker left in the gap
    out = fill_regression(p, v, max_std=0.03)
    assert np.isnan(out[50:80, 0]).all()
    p, v = holes(pos[:30], vis[:30], [(0, 10, 11)])
    short = fill_regression(p, v, max_std=0.03)
    assert np.isnan(short[10, 0]).all()                                      # 29 training frames < min_train
    loose = fill_regression(p, v, max_std=0.03, min_train=20, context=4)   # 6 x 4 <= 29
    assert np.abs(loose[10, 0] - pos[10, 0]).max() < 1e-9


def test_regression_degenerate_takes():
    pos, vis = rigid_take(t=50)
    never = vis.copy()
    never[:, 2] = False
    for p, v in [(pos, vis), (pos, never), (pos[:, :1], vis[:, :1]), (pos[:1], never[:1]), (pos[:0], vis[:0])]:
        p = np.where(v[..., None], p, np.nan)
        out = fill_regression(p, v)
        assert out.shape == p.shape and np.array_equal(out[v], p[v])


def test_real_sfu_regression_beats_rigid(shared_data):
    path = shared_data / "sfu" / "0005_Jogging001.txt"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    from occlu.formats import load_capture

    cap = load_capture(path)
    hidden = H.hide_runs(cap.visible, H.usable_columns(cap.visible), 0.1, np.random.default_rng(0), 10, 60)
    p, v = H.apply_holdout(cap.positions, cap.visible, hidden)
    rig = H.score_holdout(F.fill_rigid(p, v), cap.positions, hidden)
    reg = H.score_holdout(fill_regression(p, v), cap.positions, hidden)
    assert reg.coverage > 0.95 and reg.mean_mm < 0.75 * rig.mean_mm, (reg, rig)


def test_regression_ignores_context_markers_that_jump(monkeypatch):
    """Single-frame jumps of up to 20 cm on the context markers (as a ghost or a mislabel makes, and the Holden
    shifts of the synthetic data) are left out of the regression's frame, features and training."""
    from solver.capture import regression as R

    pos = sliding_limb(seed=1)
    vis = np.ones(pos.shape[:2], dtype=bool)
    rng = np.random.default_rng(4)
    jumped = pos.copy()
    hit = rng.random(pos.shape[:2]) < 0.05
    hit[:, 7] = False                                                         # the target itself stays clean
    jumped[hit] += rng.uniform(-0.2, 0.2, size=(int(hit.sum()), 3))
    spans = [(7, a, a + 120) for a in range(30, 480, 150)]
    p, v = holes(jumped, vis, spans)
    gap = ~v
    e = np.linalg.norm(fill_regression(p, v)[gap] - pos[gap], axis=-1)
    assert np.isfinite(e).mean() > 0.95                 # frames with fewer than 3 steady context markers: unfilled
    err = np.nanmean(e)
    monkeypatch.setattr(R, "JUMP", np.inf)
    naive = np.nanmean(np.linalg.norm(fill_regression(p, v)[gap] - pos[gap], axis=-1))
    assert err < 5e-3 and naive > 5 * err, (err, naive)


def test_time_weighted_fit_from_bin_sums_is_the_weighted_ridge(monkeypatch):
    """The per-gap fit from per-bin sums is the ridge regression with every training frame weighted: exact with
    bins of one frame, within a fraction of a millimetre with the default bins (0.1 s at a 1 s scale)."""
    from solver.capture import regression as R

    pos = sliding_limb(drift=0.05)
    train = np.arange(0, 600, 2)
    cols, w = np.array([0, 1, 2, 3, 4]), np.ones(5)

    def direct(model, center):
        frames = R._spread(train, R.MAX_TRAIN)
        c, r, feats = model._frames(pos[frames][:, cols])
        y = np.einsum("nij,nj->ni", r, pos[frames, 7] - c)
        t = frames.astype(float)
        wt = np.exp(-0.5 * ((t - center) / model.time_scale) ** 2) + R.TIME_FLOOR
        wt /= wt.sum()
        mu, ym = wt @ feats, wt @ y
        a = feats - mu
        g, rhs = (a * wt[:, None]).T @ a, (a * wt[:, None]).T @ (y - ym)
        lam = model.ridge * np.trace(g) / g.shape[0] + 1e-12
        return mu, ym, np.linalg.solve(g + lam * np.eye(g.shape[0]), rhs)

    rows = np.arange(250, 310)
    monkeypatch.setattr(R, "TIME_BINS", 1e9)                                  # one frame a bin
    exact = R.LocalModel(pos, 7, cols, train, 1e-2, w, time_scale=100.0)
    for center in (0, 280, 599):
        for got, want in zip(exact.coefficients(center), direct(exact, center)):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    monkeypatch.setattr(R, "TIME_BINS", 10)
    binned = R.LocalModel(pos, 7, cols, train, 1e-2, w, time_scale=100.0)
    d = np.linalg.norm(binned.predict(pos, rows, 280) - exact.predict(pos, rows, 280), axis=-1)
    assert d.max() < 5e-4, d.max()
    # no centre: every training frame alike, as the unweighted model
    plain = R.LocalModel(pos, 7, cols, train, 1e-2, w)
    np.testing.assert_allclose(binned.predict(pos, rows), plain.predict(pos, rows), rtol=0, atol=1e-9)


def test_regression_context_sizes_are_averaged():
    """With several context sizes each sample is the mean of the sizes' fills (one size's where only it fills)."""
    pos = sliding_limb(t=400, seed=5)
    extra = pos[:, :4] + np.array([0.0, 0.0, 0.03])            # four more thigh markers: 10 context candidates
    pos = np.concatenate([pos, extra], axis=1)
    vis = np.ones(pos.shape[:2], dtype=bool)
    p, v = holes(pos, vis, [(7, 60, 140), (2, 200, 230), (7, 300, 360)])
    six, eight = fill_regression(p, v, context=6), fill_regression(p, v, context=8)
    both = fill_regression(p, v, context=(6, 8))
    gap = ~v
    assert np.isfinite(six[gap]).all() and np.isfinite(eight[gap]).all()
    assert np.abs(six[gap] - eight[gap]).max() > 1e-6           # the two sizes differ, so the mean is a mean
    assert np.allclose(both[gap], 0.5 * (six[gap] + eight[gap]), rtol=0, atol=1e-12)
    assert np.array_equal(both[v], pos[v])
    with pytest.raises(ValueError, match="context"):
        fill_regression(p, v, context=())


def test_regression_only_fills_the_gaps_asked_for():
    """``only``: the gaps holding one of its samples are filled exactly as without it; the others stay NaN."""
    pos = sliding_limb(t=400, seed=7)
    vis = np.ones(pos.shape[:2], dtype=bool)
    p, v = holes(pos, vis, [(7, 30, 90), (7, 200, 260), (2, 120, 150), (5, 300, 330)])
    full = fill_regression(p, v)
    only = np.zeros_like(v)
    only[40, 7] = only[140, 2] = True                                    # one sample in two of the four gaps
    part = fill_regression(p, v, only=only)
    asked = np.zeros_like(v)
    asked[30:90, 7] = asked[120:150, 2] = True
    assert np.isfinite(full[~v]).all()
    assert np.array_equal(part[asked], full[asked])
    assert np.isnan(part[~v & ~asked]).all() and np.array_equal(part[v], p[v])
    with pytest.raises(ValueError, match="only"):
        fill_regression(p, v, only=only[:10])
