"""The body-bank shape prior of the subject calibration (solver/capture/shape_prior.py): the packaged statistics,
their convention against generated ground truth, the Gaussian algebra, and what the prior does in a calibration."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from solver.capture import kinematic as K
from solver.capture import shape_prior as SP

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_packaged_statistics_equal_a_fresh_computation_from_the_bank():
    assert SP.PRIOR_FILE.is_file(), "run scripts/export_shape_prior.py"
    from occlu.analysis.shape_stats import bank_rest_offsets

    packaged = SP.shape_bank()
    fresh = SP.ShapeBank.from_arrays(bank_rest_offsets())
    assert packaged.body_names == fresh.body_names and packaged.joint_names == fresh.joint_names
    assert packaged.layouts == fresh.layouts
    np.testing.assert_array_equal(packaged.parents, fresh.parents)
    np.testing.assert_allclose(packaged.bone_offsets, fresh.bone_offsets, atol=1e-6)
    for lay in fresh.layouts:
        assert packaged.marker_names[lay] == fresh.marker_names[lay]
        assert packaged.marker_bones[lay] == fresh.marker_bones[lay]
        np.testing.assert_allclose(packaged.marker_offsets[lay], fresh.marker_offsets[lay], atol=1e-6)
        np.testing.assert_allclose(packaged.marker_normals[lay], fresh.marker_normals[lay], atol=1e-6)
        np.testing.assert_allclose(packaged.marker_sigmas[lay], fresh.marker_sigmas[lay], atol=1e-7)


def test_bank_offsets_are_the_ground_truth_of_generated_takes(tmp_path):
    """Offsets in the solver's convention (rotations relative to the rest pose) measured on a generated take with
    no placement jitter are the bank's numbers for its body."""
    import h5py

    from occlu.pipeline.generate import GenerateConfig, generate
    from solver.capture.take import marker_bones

    out = tmp_path / "g.h5"
    generate(GenerateConfig(layouts=["rig8"], motions=["builtin:stand"], fps=30, window=60, seed=4,
                            placement_jitter=0.0), out, quiet=True)
    with h5py.File(out) as f:
        names = [str(n) for n in f.attrs["marker_names"]]
        jn = [str(n) for n in f.attrs["joint_names"]]
        a, n = int(f["sequences"]["start"][0]), int(f["sequences"]["length"][0])  # the first sequence's body
        x, p, r = (np.asarray(f[k][a:a + n], np.float64) for k in ("markers", "joints", "joint_rotations"))
        body = json.loads(f["sequences"]["body"][0])
    bones = K.marker_bone_indices(marker_bones(names), names, jn)
    measured = np.median(np.einsum("tmki,tmk->tmi", r[:, bones], x - p[:, bones]), axis=0)
    bank = SP.shape_bank()
    b = bank.body_names.index(body["bank_name"])
    lay = body["placement"]
    idx = [bank.marker_names[lay].index(n) for n in names]
    err = np.linalg.norm(measured - bank.marker_offsets[lay][b, idx], axis=-1) * 1000
    # most landmarks ride one bone rigidly; those on skin blended between bones (sternum, shoulders, hands) move
    # with the pose, so away from the rest pose their offsets differ (stand: up to 8 cm, the sternum)
    assert np.median(err) < 1.5 and (err < 3.0).mean() > 2 / 3, dict(zip(names, err.round(1)))
    jidx = [bank.joint_names.index(n) for n in jn]
    bone = K.bone_offsets_from_poses(p, r, np.asarray([jn.index(bank.joint_names[k]) if k >= 0 else -1
                                                       for k in bank.parents[jidx]]))
    np.testing.assert_allclose(bone[1:], bank.bone_offsets[b, jidx][1:], atol=1e-4)


def _toy_gaussian(rng, n_bodies=40):
    """A prior over 2 bone rows and 2 marker rows whose samples are one shape direction (a scale) plus noise."""
    base = np.array([[0, 0, 0], [0, 0, 0.4], [0.05, 0, 0.1], [0, 0.04, 0.2]], float)
    s = rng.uniform(0.8, 1.2, n_bodies)
    samples = base[None] * s[:, None, None] + rng.normal(scale=0.002, size=(n_bodies, 4, 3))
    mean = samples.mean(0)
    floor = np.broadcast_to(np.eye(3) * 1e-6, (4, 3, 3)).copy()
    return SP.ShapeGaussian(mean, samples, floor, 2, np.ones(4, bool)), base


def test_gaussian_blocks_and_conditional_means_are_those_of_the_samples():
    rng = np.random.default_rng(0)
    g, base = _toy_gaussian(rng)
    mu, prec = g.block([1, 2, 3])
    d = (g.samples[:, 1:] - g.mean[1:]).reshape(len(g.samples), -1)
    cov = d.T @ d / (len(d) - 1) + np.kron(np.eye(3), np.eye(3) * 1e-6)
    np.testing.assert_allclose(prec @ cov, np.eye(9), atol=1e-6)
    np.testing.assert_allclose(mu, g.mean[1:].ravel())
    # the bone of a 1.1x subject, given its markers: about 1.1x the base bone (the shape direction), not the mean
    pred = g.conditional_mean([2, 3], 1.1 * base[2:], [1])[0]
    assert abs(pred[2] - 0.44) < 0.01 and abs(g.mean[1, 2] - 0.44) > 0.02


def test_gaussian_for_a_take_covers_known_landmarks_on_their_bones_only():
    bank = SP.shape_bank()
    jn = list(bank.joint_names)
    names = ["LKNE", "RKNE", "C7", "MYSTERY", "LFHD"]
    bones = np.array([jn.index("LeftUpLeg"), jn.index("RightUpLeg"), jn.index("Neck"), -1, jn.index("Spine")])
    g = SP.gaussian(jn, names, bones)
    j = len(jn)
    # LFHD rides the head in every layout, not the spine: no prior for it; MYSTERY is nobody's landmark
    assert list(g.has[j:]) == [True, True, True, False, False]
    assert g.has[:j].all()
    lay = SP.best_layout(bank, names)
    i = bank.marker_names[lay].index("LKNE")
    np.testing.assert_allclose(g.mean[j], bank.marker_offsets[lay][:, i].mean(0))
    # leaving bodies out changes the statistics; another skeleton gets no prior
    g2 = SP.gaussian(jn, names, bones, exclude_bodies=bank.body_names[:5])
    assert len(g2.samples) == len(bank.body_names) - 5
    assert SP.gaussian(jn[:-1] + ["Tail"], names, bones) is None
    assert SP.best_layout(bank, ["nothing", "known"]) is None


def _toy_prior(take, rng, floor_m: float = 0.002) -> SP.ShapeGaussian:
    """A prior over the toy skeleton of test_kinematic and its take's markers: 40 bodies that differ from the take's
    by a scale (0.85-1.15) and 1 mm of noise, with an isotropic floor of ``floor_m``."""
    from test_kinematic import OFFSETS

    j, n_m = len(OFFSETS), len(take["bones"])
    scales = rng.uniform(0.85, 1.15, 40)
    samples = np.concatenate([OFFSETS[None] * scales[:, None, None], take["mo"][None] * scales[:, None, None]], 1)
    samples = samples + rng.normal(scale=0.001, size=samples.shape)
    floor = np.broadcast_to(np.eye(3) * floor_m ** 2, (j + n_m, 3, 3)).copy()
    return SP.ShapeGaussian(samples.mean(0), samples, floor, j, np.ones(j + n_m, bool))


def test_a_shape_prior_fixes_what_the_take_leaves_to_the_initialisation():
    """A chain the markers leave ambiguous: on the toy skeleton of test_kinematic, bodies that differ by a scale
    (and a little noise); the subject is one more such body. The initialisation's rotations carry a constant bias
    on the upper arm, which the markers' offsets absorb without a prior; the shape prior removes it."""
    from test_kinematic import FPS, PARENTS, _network, _take

    take = _take(t_len=200, seed=5)
    g = _toy_prior(take, np.random.default_rng(7))
    pj, pr, pm = _network(take)
    bias = K._expmap(__import__("torch").as_tensor([0.0, 0.0, np.radians(25.0)], dtype=K._DT)).numpy()
    pr = pr.copy()
    pr[:, 4:7] = pr[:, 4:7] @ bias  # the left arm's frames, constantly twisted
    vis = np.ones(take["observed"].shape[:2], bool)
    errs = {}
    for name, shape in (("none", None), ("prior", g)):
        cal = K.calibrate(take["observed"], vis, take["bones"], PARENTS, pj, pr, init_markers=pm, shape=shape)
        fit = K.fit_take(take["observed"], vis, PARENTS, pj, pr, cal, fps=FPS)
        rel = np.einsum("tjba,tjbc->tjac", fit.rotations[:, 4:7], take["rot"][:, 4:7])
        errs[name] = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1))).mean()
        errs[name + "_mo"] = np.linalg.norm(cal.marker_offsets - take["mo"], axis=-1).mean() * 1000
    assert errs["none"] > 15.0, errs  # without a prior the bias stays
    assert errs["prior"] < 3.0 and errs["prior_mo"] < errs["none_mo"] / 3, errs



def test_the_conformity_check_measures_with_its_own_floor_and_leaves_the_calibration_alone():
    """``shape_check`` (the same rows, a wider floor) changes the median discrepancy the auto mode reads, never the
    calibrated offsets: the fit's floor and the check's threshold are set apart (KinematicConfig.shape_check_floor)."""
    from test_kinematic import PARENTS, _network, _take

    take = _take(t_len=120, seed=6)
    tight = _toy_prior(take, np.random.default_rng(8))
    wide = replace(tight, floor=np.broadcast_to(np.eye(3) * 0.01 ** 2, tight.floor.shape).copy())
    pj, pr, pm = _network(take)
    vis = np.ones(take["observed"].shape[:2], bool)
    args = (take["observed"], vis, take["bones"], PARENTS, pj, pr)
    a = K.calibrate(*args, init_markers=pm, shape=tight)
    b = K.calibrate(*args, init_markers=pm, shape=tight, shape_check=wide)
    np.testing.assert_array_equal(a.offsets, b.offsets)
    np.testing.assert_array_equal(a.marker_offsets, b.marker_offsets)
    ua, ub = a.info["shape_median_u"], b.info["shape_median_u"]
    assert ua is not None and ub is not None and ub < 0.5 * ua, (ua, ub)

def test_student_t_releases_the_row_the_rest_of_the_shape_does_not_predict():
    rng = np.random.default_rng(3)
    g, base = _toy_gaussian(rng)
    rows = [1, 2, 3]
    mu, prec = g.block(rows)
    z = (1.1 * base[1:]).reshape(-1)          # a 1.1x subject: every row agrees with the others
    agree = SP.robust_inflation(prec, z - mu)
    assert np.allclose(agree, 1.0, atol=0.5), agree
    z_off = z.copy()
    z_off[3:6] += [0.05, 0.0, 0.0]              # the first landmark carried 5 cm elsewhere
    infl = SP.robust_inflation(prec, z_off - mu)
    assert infl[1] > 50 and infl[1] > 10 * max(infl[0], infl[2]), infl
    # the inflated prior lets that row go: its variance grows several times, the others' hardly
    _, prec2 = g.block(rows, infl)
    grow = (np.diag(np.linalg.inv(prec2)) / np.diag(np.linalg.inv(prec))).reshape(3, 3).mean(1)
    assert grow[1] > 4 and grow[0] < 1.5 and grow[2] < 1.5, grow


def test_auto_falls_back_on_a_real_capture_whose_markers_sit_elsewhere(shared_data):
    """squat.c3d's landmarks do not sit where the production layout puts them on bank bodies (median discrepancy
    after the calibration without the prior about 60 against 6-28 on generated takes): auto does not calibrate with
    the prior at all, and the solve is the one without, bit for bit."""
    from occlu.formats import load_capture
    from solver.capture.matching import match_markers
    from solver.capture.solve import default_model_path
    from solver.capture.take import format_take_summary, solve_take, summarise_take
    from solver.checkpoint import load_checkpoint

    path = shared_data / "c3d" / "nimblephysics" / "squat.c3d"
    if not path.is_file():
        pytest.skip(f"{path} not in ../shared/data")
    model, ck = load_checkpoint(default_model_path(), "cpu")
    cap = load_capture(path)
    cap = replace(cap, positions=cap.positions[:600], visible=cap.visible[:600])  # 5 s of the take
    match = match_markers(cap, ck["marker_names"])
    off = solve_take(cap, model=model, checkpoint=ck, match=match, shape_prior="off")
    auto = solve_take(cap, model=model, checkpoint=ck, match=match, shape_prior="auto")
    info = auto.info["calibration"]["shape_prior"]
    from solver.capture.take import PRE_CHECK_MEDIAN_U

    assert info["mode"] == "auto" and not info["used"] and info["median_u_without"] > PRE_CHECK_MEDIAN_U
    assert info.get("median_u") is None  # no second calibration was paid for
    np.testing.assert_array_equal(auto.joints, off.joints)
    np.testing.assert_array_equal(np.nan_to_num(auto.positions), np.nan_to_num(off.positions))
    assert "without the body-shape prior" in format_take_summary(summarise_take(auto))
    with pytest.raises(Exception, match="unknown mode"):
        solve_take(cap, model=model, checkpoint=ck, match=match, shape_prior="maybe")


def test_auto_that_tries_the_prior_and_rejects_it_gives_the_solve_without(shared_data):
    """cmu_dribble_shoot_basketball.c3d is near enough the prior before it to be calibrated with it (median
    discrepancy about 38 <= PRE_CHECK_MEDIAN_U), and does not conform after it (about 4.4): the calibration without the
    prior, made first, is the one kept, so the solve is bit-identical to ``off``."""
    from occlu.formats import load_capture
    from solver.capture.matching import match_markers
    from solver.capture.solve import default_model_path
    from solver.capture.take import PRE_CHECK_MEDIAN_U, solve_take
    from solver.checkpoint import load_checkpoint

    path = shared_data / "c3d" / "nimblephysics" / "cmu_dribble_shoot_basketball.c3d"
    if not path.is_file():
        pytest.skip(f"{path} not in ../shared/data")
    model, ck = load_checkpoint(default_model_path(), "cpu")
    cap = load_capture(path)
    match = match_markers(cap, ck["marker_names"])
    off = solve_take(cap, model=model, checkpoint=ck, match=match, shape_prior="off")
    auto = solve_take(cap, model=model, checkpoint=ck, match=match, shape_prior="auto")
    info = auto.info["calibration"]["shape_prior"]
    assert info["median_u_without"] <= PRE_CHECK_MEDIAN_U and info["median_u"] > SP.CONFORMING_MEDIAN_U, info
    assert not info["used"]
    np.testing.assert_array_equal(auto.joints, off.joints)
    np.testing.assert_array_equal(auto.rotations, off.rotations)
