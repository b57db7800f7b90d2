"""Capture-level solving: the per-gap choice (`--fill auto`), the skeleton anchored to gap edges, stacking, and the
`mocap-solve` doors that use them (batch mode, --static, other marker sets)."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from solver.capture.auto import (DEFAULT_METHOD, anchor_to_edges, blend, choose_per_gap, cv_holes,
                                 defer_to_skeleton, length_class, mask_unsupported, neighbour_residual,
                                 score_methods, stack_weights)
from solver.capture.fills import MEASURED
from test_solve_cli import _capture_points, model_path, run, skel, write_test_c3d  # noqa: F401  (fixtures)

from occlu.core.marker_names import PRODUCTION53


def _take(t=200, n=4, seed=0):
    rng = np.random.default_rng(seed)
    tt = np.arange(t)[:, None, None] / 100.0
    return rng.uniform(-1, 1, (1, n, 3)) + 0.2 * np.sin(3 * tt + rng.uniform(0, 6, (1, n, 3)))


def test_cv_holes_are_seeded_whole_runs_of_measured_samples():
    vis = np.ones((500, 6), bool)
    vis[100:120, 2] = False
    a = cv_holes(vis, 100.0, np.random.default_rng(3))
    b = cv_holes(vis, 100.0, np.random.default_rng(3))
    assert np.array_equal(a, b) and a.any()
    assert not (a & ~vis).any()                          # only measured samples are hidden
    assert 0.03 < a.sum() / vis.sum() < 0.12
    assert not np.array_equal(a, cv_holes(vis, 100.0, np.random.default_rng(4)))


def test_anchor_to_edges_removes_a_constant_and_a_linear_bias():
    truth = _take()
    vis = np.ones(truth.shape[:2], bool)
    vis[50:90, 1] = False          # interior gap
    vis[180:, 2] = False           # gap at the take's end
    pred = truth + np.array([0.01, -0.02, 0.005])                       # constant offset
    pred[:, 1] += np.linspace(0, 0.03, len(truth))[:, None]              # plus a slow drift
    obs = np.where(vis[..., None], truth, np.nan)
    out = anchor_to_edges(pred, obs, vis)
    assert np.abs(out[50:90, 1] - truth[50:90, 1]).max() < 2e-4         # drift is linear: almost exactly removed
    np.testing.assert_allclose(out[180:, 2], truth[180:, 2], atol=1e-12)  # constant offset: exactly
    np.testing.assert_array_equal(out[vis], pred[vis])                   # only gaps are touched


def test_choose_per_gap_takes_the_method_the_holes_score_best():
    truth = _take(n=3)
    vis = np.ones(truth.shape[:2], bool)
    vis[60:70, 0] = False
    hidden = np.zeros_like(vis)
    hidden[120:130, 0] = hidden[20:30, 1] = hidden[150:160, 2] = True
    good = truth + 0.001
    bad = truth + 0.05
    partial = good.copy()
    partial[65:70, 0] = np.nan
    cands_cv = {"bad": bad, "good": good}
    scores = score_methods(cands_cv, truth, hidden, 100.0)
    assert scores.mean_mm()["good"] < scores.mean_mm()["bad"]
    obs = np.where(vis[..., None], truth, np.nan)
    res = choose_per_gap(obs, vis, {"bad": bad, "good": partial}, scores, 100.0)
    assert (res.method[60:65, 0] == "good").all() and (res.method[65:70, 0] == "bad").all()  # hand-over
    assert (res.method[vis] == MEASURED).all()
    np.testing.assert_array_equal(res.positions[vis], truth[vis])
    assert res.per_gap == [{"marker": 0, "start": 60, "stop": 70, "method": "good"}]


def test_a_method_that_fills_only_easy_holes_is_compared_on_those_holes():
    # the default (rigid) is 2 mm off on easy holes and 20 mm on hard ones; "skeleton" fills only the easy ones,
    # 3 mm off: its mean (3 mm) is below the default's over all holes (11 mm), but on the holes both filled it is
    # worse, so the default keeps them
    truth = _take(t=400, n=4)
    hidden = np.zeros(truth.shape[:2], bool)
    hidden[50:80, :] = True     # easy
    hidden[200:230, :] = True   # hard
    rigid = truth.copy()
    rigid[50:80] += [0.002, 0, 0]
    rigid[200:230] += [0.02, 0, 0]
    skel_fill = truth + [0.003, 0, 0]
    skel_fill[200:230] = np.nan
    scores = score_methods({"skeleton": skel_fill, DEFAULT_METHOD: rigid}, truth, hidden, 100.0)
    mm = scores.mean_mm()
    assert mm["skeleton"] < mm[DEFAULT_METHOD]
    k = scores.methods.index("skeleton")
    rel = scores.method_scores(0, int(length_class(30, 100.0)))
    np.testing.assert_allclose(rel, [1.5, 1.0])           # relative to the default on the common holes
    assert scores.ranking(0, int(length_class(30, 100.0)))[0] != k
    # the same method 1 mm off on the easy holes wins them
    skel_fill[50:80] = truth[50:80] + [0.001, 0, 0]
    scores = score_methods({"skeleton": skel_fill, DEFAULT_METHOD: rigid}, truth, hidden, 100.0)
    assert scores.ranking(0, int(length_class(30, 100.0)))[0] == k


def test_skeleton_fill_is_masked_where_the_fit_does_not_hold_the_segment():
    truth = _take(t=300, n=5)
    vis = np.ones(truth.shape[:2], bool)
    vis[40:60, 0] = False        # gap on marker 0 (bone 1), neighbours fitted well
    vis[150:180, 0] = False      # gap on marker 0 where its neighbours are fitted badly
    vis[100:120, 4] = False      # marker 4 has no bone
    bones = np.array([1, 1, 2, 0, -1])
    parents = np.array([-1, 0, 1])
    pred = truth + 0.001
    pred[150:180, 1] += 0.03     # same bone
    pred[150:180, 2] += 0.03     # child bone
    res = {(c, a): r for c, a, b, r in neighbour_residual(pred, truth, vis, bones, parents)}
    assert res[(0, 40)] == pytest.approx(np.sqrt(3) * 0.001)
    assert res[(0, 150)] > 0.02
    assert np.isnan(res[(4, 100)])
    cand = pred.copy()
    out, masked = mask_unsupported(cand, truth, vis, pred, bones, parents, max_residual=0.005)
    assert masked == 1
    assert np.isnan(out[150:180, 0]).all() and np.isfinite(out[40:60, 0]).all() and np.isfinite(out[100:120, 4]).all()
    np.testing.assert_array_equal(out[vis], cand[vis])
    assert not np.isnan(cand).any()                        # the input is not changed


def test_a_long_gap_of_a_rarely_seen_marker_defers_to_a_trusted_skeleton():
    truth = _take(t=200, n=3)
    vis = np.ones(truth.shape[:2], bool)
    vis[:170, 0] = False           # marker 0 seen in 30 frames, missing for 170: scarce evidence
    vis[60:80, 1] = False          # marker 1: an ordinary gap
    hidden = np.zeros_like(vis)
    hidden[100:140, 2] = True
    off = truth + [0.05, 0, 0]     # the chosen fill, 5 cm off everywhere
    skel = truth + [0.002, 0, 0]
    scores = score_methods({DEFAULT_METHOD: off}, truth, hidden, 100.0)
    obs = np.where(vis[..., None], truth, np.nan)
    res = choose_per_gap(obs, vis, {DEFAULT_METHOD: off}, scores, 100.0)
    n = defer_to_skeleton(res, skel, vis)
    assert n == 1
    assert (res.method[:170, 0] == "kinematic").all() and (res.method[60:80, 1] == DEFAULT_METHOD).all()
    np.testing.assert_array_equal(res.positions[:170, 0], skel[:170, 0])
    assert [g["method"] for g in res.per_gap] == ["kinematic", DEFAULT_METHOD]
    # an untrusted skeleton (NaN across the gap, as mask_unsupported leaves it) changes nothing
    res2 = choose_per_gap(obs, vis, {DEFAULT_METHOD: off}, scores, 100.0)
    skel[:170, 0] = np.nan
    assert defer_to_skeleton(res2, skel, vis) == 0 and (res2.method[:170, 0] == DEFAULT_METHOD).all()


def test_stack_weights_find_the_least_squares_mix():
    rng = np.random.default_rng(0)
    truth = _take(t=400, n=5)
    hidden = np.zeros(truth.shape[:2], bool)
    hidden[100:130] = True
    ea = rng.normal(0, 0.01, truth.shape)
    eb = rng.normal(0, 0.02, truth.shape)
    w = stack_weights([truth + ea, truth + eb], truth, hidden, 100.0)
    c = int(length_class(30, 100.0))
    assert abs(w[c, 0] - 0.8) < 0.08                  # independent errors: w = s_b^2 / (s_a^2 + s_b^2) = 0.8
    assert np.allclose(w.sum(axis=1), 1.0)
    vis = ~hidden
    mixed = blend([truth + ea, truth + eb], vis, w, 100.0)
    e_mix = np.linalg.norm(mixed[hidden] - truth[hidden], axis=-1).mean()
    e_a = np.linalg.norm(ea[hidden], axis=-1).mean()
    assert e_mix < e_a
    # a third fill that only adds noise gets no weight; a fill with no value leaves the others' mix rescaled
    ec = ea + rng.normal(0, 0.05, truth.shape)
    w3 = stack_weights([truth + ea, truth + eb, truth + ec], truth, hidden, 100.0)
    assert w3[c, 2] < 0.05 and abs(w3[c, 0] - 0.8) < 0.1 and (w3 >= 0).all()
    b_only = truth + eb
    a_gappy = truth + ea
    a_gappy[100:110] = np.nan
    m2 = blend([a_gappy, b_only], vis, w, 100.0)
    assert np.allclose(m2[100:110], b_only[100:110]) and np.allclose(m2[110:130], mixed[110:130])


def test_batch_mode_solves_skips_and_reports(tmp_path, model_path):  # noqa: F811
    takes = tmp_path / "takes"
    takes.mkdir()
    pts = _capture_points(t=40)
    gaps = np.zeros(pts.shape[:2], bool)
    gaps[10:20, 3] = True
    for name in ("a", "b"):
        write_test_c3d(takes / f"{name}.c3d", ["S:" + n for n in PRODUCTION53], pts, gaps, analog=False)
    (takes / "broken.c3d").write_bytes(b"\x02P" + bytes(700))
    out = tmp_path / "solved"
    r = run([str(takes / "*.c3d"), "--out-dir", out, "--model", model_path, "--also", "filled", "-q"])
    assert r.exit_code == 0, r.output
    assert {p.name for p in out.iterdir()} == {"a.bvh", "a_filled.c3d", "b.bvh", "b_filled.c3d", "summary.csv",
                                               "summary.json"}
    rows = {row["input"].rsplit("/", 1)[-1]: row for row in csv.DictReader((out / "summary.csv").open())}
    assert rows["a.c3d"]["status"] == "solved" and rows["broken.c3d"]["status"] == "error"
    assert "broken.c3d" in rows["broken.c3d"]["error"] and int(rows["a.c3d"]["frames"]) == 40
    js = json.loads((out / "summary.json").read_text())
    assert any(g["marker"].endswith("LBHD") or g["gaps"] for t in js for g in t["gaps"])
    before = (out / "a.bvh").stat().st_mtime_ns
    r = run([str(takes), "--out-dir", out, "--model", model_path, "--also", "filled", "-q"])
    assert r.exit_code == 0 and r.output.count("skipped (exists)") == 2, r.output
    assert (out / "a.bvh").stat().st_mtime_ns == before
    r = run([str(takes), "--out-dir", out, "--model", model_path, "--on-error", "stop", "--force", "-q"])
    assert r.exit_code == 2 and "broken.c3d" in r.output


def test_other_marker_set_gets_classical_fills_and_says_so(tmp_path, model_path):  # noqa: F811
    pts = _capture_points(t=60, m=20)
    gaps = np.zeros(pts.shape[:2], bool)
    gaps[20:30, 4] = True
    path = tmp_path / "pig.c3d"
    write_test_c3d(path, [f"Q{i}" for i in range(20)], pts, gaps, analog=False)
    r = run([path, "--filled", tmp_path / "f.c3d", "--npz", tmp_path / "f.npz", "--model", model_path, "-q"])
    assert r.exit_code == 0, r.output
    assert "network prior: not used" in r.output
    z = np.load(tmp_path / "f.npz")
    assert "joints" not in z.files
    m = z["fill_method"]
    assert set(m[20:30, 4]) <= {"regression", "rigid", "spline", "pattern", "linear"} and (m[~gaps] == "measured").all()
    r = run([path, tmp_path / "o.bvh", "--model", model_path, "-q"])          # a BVH needs the skeleton
    assert r.exit_code == 2 and "only 0 of the model's 56" in r.output
    assert not (tmp_path / "o.bvh").exists()


@pytest.mark.parametrize("fill", ["rigid", "linear", "kinematic"])
def test_named_fill_methods(tmp_path, model_path, fill):  # noqa: F811
    pts = _capture_points(t=50)
    gaps = np.zeros(pts.shape[:2], bool)
    gaps[15:25, 7] = True
    path = tmp_path / "t.c3d"
    write_test_c3d(path, PRODUCTION53, pts, gaps, analog=False)
    r = run([path, tmp_path / "o.bvh", "--npz", tmp_path / "o.npz", "--fill", fill, "--model", model_path, "-q"])
    assert r.exit_code == 0, r.output
    m = np.load(tmp_path / "o.npz")["fill_method"]
    assert (m[15:25, 7] == fill).all()


def test_static_trial_with_other_labels_is_refused(tmp_path, model_path):  # noqa: F811
    pts = _capture_points(t=30)
    motion, static = tmp_path / "motion.c3d", tmp_path / "static.c3d"
    write_test_c3d(motion, PRODUCTION53, pts, np.zeros(pts.shape[:2], bool), analog=False)
    write_test_c3d(static, [f"X{i}" for i in range(53)], pts, np.zeros(pts.shape[:2], bool), analog=False)
    r = run([motion, tmp_path / "o.bvh", "--static", static, "--model", model_path, "-q"])
    assert r.exit_code == 2 and "static.c3d" in r.output and "shares only 0" in r.output
    assert not (tmp_path / "o.bvh").exists()


def test_network_stride_frames_and_interpolation():
    from scipy.spatial.transform import Rotation

    from solver.capture.take import interpolate_frames, strided_frames

    assert strided_frames(10, 4).tolist() == [0, 4, 8, 9]            # every 4th and the last
    assert strided_frames(9, 4).tolist() == [0, 4, 8]
    assert strided_frames(5, 1).tolist() == [0, 1, 2, 3, 4]
    keep = strided_frames(9, 4)
    pts = np.stack([np.full((2, 3), float(k)) for k in keep])          # the value is the frame number
    ang = np.radians(np.array([0.0, 80.0, 170.0]))                      # about z, and past 180 deg between keys
    rot = np.stack([Rotation.from_rotvec([[0, 0, a], [a, 0, 0]]).as_matrix() for a in ang])
    rot[2, 1] = Rotation.from_rotvec([-190.0 * np.pi / 180, 0, 0]).as_matrix()   # the same as +170 deg
    p, j, r = interpolate_frames(keep, 9, pts, pts[:, :1], rot)
    assert np.allclose(p[:, 0, 0], np.arange(9)) and np.allclose(j[:, 0, 0], np.arange(9))
    assert np.array_equal(r[keep], rot)                               # solved frames are kept exactly
    got = Rotation.from_matrix(r[:, 0]).as_rotvec()[:, 2]
    # frame 2 is halfway between 0 and 80 deg about one axis: 40 deg (nlerp of a fixed axis is exact at halfway)
    assert np.degrees(got[2]) == pytest.approx(40.0, abs=1e-6)
    assert np.all(np.diff(np.degrees(got)) > 0)                       # monotone between keys
    # between 80 and +170 (stored as -190) deg about x the shorter way is through 125, not through -55
    mid = Rotation.from_matrix(r[6, 1]).as_rotvec()
    assert np.degrees(np.linalg.norm(mid)) == pytest.approx(125.0, abs=1e-6) and mid[0] > 0
    assert np.allclose(np.einsum("tjab,tjcb->tjac", r, r), np.eye(3), atol=1e-12)   # rotations stay rotations


def test_network_stride_follows_the_frame_rate():
    from solver.capture.take import MAX_NETWORK_STRIDE, network_stride

    assert network_stride(30.0) == 1 and network_stride(25.0) == 1 and network_stride(60.0) == 2
    assert network_stride(100.0) == 3 and network_stride(120.0) == 4
    assert network_stride(480.0) == MAX_NETWORK_STRIDE == 4
