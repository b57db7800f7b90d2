import numpy as np
import pytest

from occlu.corruption import (REFERENCE_MARKERS, CorruptionConfig, corrupt, exempt_mask, gap_mask, jitter,
                              random_occlusion_and_shift)
from occlu.core.errors import InputError


def _markers(t=2000, m=56, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.uniform(-1, 1, size=(1, m, 3))
    return (base + 0.001 * np.arange(t)[:, None, None]).astype(np.float32)


def test_holden_rates_and_shift_bounds():
    x = _markers()
    res = random_occlusion_and_shift(x, np.random.default_rng(1), occlusion_sigma=0.1, shift_sigma=0.1, shift_max=0.3)
    assert res.observed.dtype == np.float32
    # E[min(|N(0, s)|, 2s)] = s*(sqrt(2/pi)*(1-exp(-2)) + 2*2*(1-Phi(2)))  ~= 0.078 for s = 0.1
    occ_rate = 1 - res.visible.mean()
    assert 0.07 < occ_rate < 0.10
    assert np.isnan(res.observed[~res.visible]).all()
    assert not np.isnan(res.observed[res.visible]).any()
    d = res.observed - x
    assert np.abs(d[res.visible & ~res.shifted]).max() == 0
    sh = d[res.shifted]
    assert len(sh) > 0 and np.abs(sh).max() <= 0.3 + 1e-6
    assert np.abs(sh).max() > 0.25  # U(-beta, beta) reaches close to beta
    assert not (res.shifted & ~res.visible).any()
    # the per-frame probability is capped at 2 sigma: no frame loses far more than 20 % (+ binomial noise)
    assert (1 - res.visible.mean(axis=1)).max() < 0.2 + 4 * np.sqrt(0.2 * 0.8 / 56)


def test_deterministic_and_input_untouched():
    x = _markers(300)
    x0 = x.copy()
    cfg = CorruptionConfig(gap_rate=0.5, jitter_sigma=0.002)
    a = corrupt(x, np.random.default_rng(7), cfg)
    b = corrupt(x, np.random.default_rng(7), cfg)
    c = corrupt(x, np.random.default_rng(8), cfg)
    np.testing.assert_array_equal(a.observed, b.observed)
    np.testing.assert_array_equal(a.visible, b.visible)
    np.testing.assert_array_equal(a.shifted, b.shifted)
    assert not np.array_equal(a.visible, c.visible)
    np.testing.assert_array_equal(x, x0)


def test_composes_with_raytraced_mask_and_exempt():
    x = _markers(1000).astype(np.float64)
    rt_visible = np.random.default_rng(3).random(x.shape[:2]) > 0.3
    x_rt = np.where(rt_visible[..., None], x, np.nan)
    names = [f"M{i}" for i in range(52)] + ["STRN", "L4", "RMWT", "LMWT"]
    cfg = CorruptionConfig(occlusion_sigma=0.5, shift_sigma=0.5, gap_rate=1.0, exempt=("STRN", "L4", 3))
    res = corrupt(x_rt, np.random.default_rng(0), cfg, visible=rt_visible, marker_names=names)
    assert not (res.visible & ~rt_visible).any()  # random corruption never makes a marker visible again
    ex = exempt_mask(cfg.exempt, 56, names)
    assert ex.sum() == 3
    np.testing.assert_array_equal(res.visible[:, ex], rt_visible[:, ex])
    assert not res.shifted[:, ex].any()
    assert res.visible[:, ~ex].mean() < rt_visible[:, ~ex].mean() - 0.1
    assert "LFWT" in REFERENCE_MARKERS


def test_gap_lengths_clipped():
    g = gap_mask((5000, 20), np.random.default_rng(2), fps=120, gap_rate=0.05, gap_mean_frames=150,
                 gap_min_frames=10, gap_max_frames=200)
    lengths = []
    for m in range(g.shape[1]):
        col = np.concatenate([[0], g[:, m].astype(np.int8), [0]])
        d = np.diff(col)
        starts, stops = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]
        lengths += list(stops - starts)
    assert len(lengths) > 20
    # overlapping gaps may merge, so only the lower bound is strict per run; most runs respect the upper one
    assert min(lengths) >= 10
    assert np.mean(np.array(lengths) <= 200) > 0.9


def test_jitter_sigma():
    x = np.zeros((4000, 10, 3))
    res = jitter(x, np.random.default_rng(0), 0.005)
    assert abs(res.observed.std() - 0.005) < 0.0002


def test_zero_config_is_identity_on_visible():
    x = _markers(50)
    vis = np.ones(x.shape[:2], bool)
    vis[3, 4] = False
    res = corrupt(x, np.random.default_rng(0), CorruptionConfig(occlusion_sigma=0, shift_sigma=0), visible=vis)
    np.testing.assert_array_equal(res.visible, vis)
    assert np.isnan(res.observed[3, 4]).all()
    np.testing.assert_array_equal(res.observed[vis], x[vis])


@pytest.mark.parametrize("kw,field", [
    (dict(occlusion_sigma=-0.1), "corruption.occlusion_sigma"),
    (dict(shift_sigma=0.6), "corruption.shift_sigma"),
    (dict(shift_max=float("nan")), "corruption.shift_max"),
    (dict(gap_min_frames=0), "corruption.gap_min_frames"),
    (dict(gap_min_frames=50, gap_max_frames=10), "corruption.gap_max_frames"),
    (dict(jitter_sigma=-1), "corruption.jitter_sigma"),
])
def test_config_validation(kw, field):
    with pytest.raises(InputError) as ei:
        CorruptionConfig(**kw)
    assert ei.value.field == field


def test_from_dict_errors_name_file_and_field():
    with pytest.raises(InputError) as ei:
        CorruptionConfig.from_dict({"sigma": 1}, path="gen.yaml")
    assert str(ei.value).startswith("gen.yaml: corruption.sigma:")
    with pytest.raises(InputError):
        exempt_mask(["NOPE"], 3, ["A", "B", "C"])
    cfg = CorruptionConfig.from_dict({"shift_max": 0.1, "exempt": "STRN"})
    assert cfg.exempt == ("STRN",) and CorruptionConfig.from_dict(cfg.to_dict()) == cfg
