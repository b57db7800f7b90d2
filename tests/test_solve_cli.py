"""`mocap-solve INPUT OUTPUT.bvh`: matching, outputs (BVH, npz, filled C3D), errors, BVH maths, Blender import.

CLI paths use a random-weight model built from a small config (the outputs' plumbing is what is tested, not the
accuracy); the BVH maths use exactly consistent synthetic poses on the embedded body's skeleton.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess

import ezc3d
import numpy as np
import pytest
import torch
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from cli.solve_cli import main
from occlu.body.bank import load_body
from occlu.formats.bvh import read_bvh
from occlu.core.marker_names import PRODUCTION53, PRODUCTION56
from solver.capture.smoothing import smooth_positions, smooth_rotations
from solver.capture.solve import DEFAULT_MODEL
from solver.capture.animation import (fit_rotations_to_joints, rest_joint_positions, solved_motion, take_rest_offsets,
                            write_solved_bvh)
from solver.checkpoint import make_checkpoint, save_checkpoint
from solver.model import OpenMoCapSolver, SolverConfig

REF = ("STRN", "L4", "RMWT", "LMWT", "RBWT", "RFWT", "LBWT", "LFWT")


@pytest.fixture(scope="module")
def skel():
    sk = load_body(0, lowres=True).skeleton
    return sk.names, sk.parents, sk.rest_global()[:, :3, 3]


@pytest.fixture(scope="module")
def model_path(tmp_path_factory, skel):
    names, parents, h = skel
    torch.manual_seed(0)
    ref_idx = [PRODUCTION56.index(r) for r in REF]
    ref_shape = torch.randn(len(REF), 3) * 0.1
    cfg = SolverConfig(d_model=16, heads=2, pos_layers=1, rot_layers=1)
    model = OpenMoCapSolver(cfg, len(PRODUCTION56), len(names), ref_idx, ref_shape, 0.5)
    offsets = np.zeros_like(h)
    offsets[1:] = h[1:] - h[parents[1:]]
    ck = make_checkpoint(model, marker_names=PRODUCTION56, joint_names=names, joint_parents=parents,
                         reference_markers=list(REF), rest_offsets=offsets)
    path = tmp_path_factory.mktemp("model") / "random.pt"
    save_checkpoint(path, ck)
    return str(path)


def _capture_points(t=60, m=53, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.uniform(-0.25, 0.25, (m, 3)) + [0, 0, 1.0]
    tt = np.arange(t)[:, None, None] / 60.0
    pts = base[None] + 0.05 * np.sin(2 * np.pi * tt + rng.uniform(0, 6, (1, m, 1)))
    return pts  # metres, Z-up


def write_test_c3d(path, labels, pts_m, gaps, rate=60.0, up="Z", analog=True):
    """A C3D in mm: ``gaps`` (T, M) True = missing (NaN, residual -1); one analog channel at 2x the rate."""
    c = ezc3d.c3d()
    t, m, _ = pts_m.shape
    xyz = pts_m * 1000.0
    if up == "Y":  # file is Y-up: (x, y, z)_file = (X, Z, -Y)
        xyz = np.stack([xyz[..., 0], xyz[..., 2], -xyz[..., 1]], -1)
    data = np.ones((4, m, t))
    data[:3] = np.transpose(xyz, (2, 1, 0))
    data[:3, gaps.T] = np.nan
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = [""] * m
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c.add_parameter("POINT", "Y_SCREEN", "+" + up)
    c["data"]["points"] = data
    c["data"]["meta_points"] = {"residuals": np.where(gaps.T, -1.0, 0.5)[None]}
    if analog:
        c["parameters"]["ANALOG"]["RATE"]["value"] = [2 * rate]
        c["parameters"]["ANALOG"]["USED"]["value"] = [1]
        c["parameters"]["ANALOG"]["LABELS"]["value"] = ["EMG1"]
        c["data"]["analogs"] = np.sin(np.arange(2 * t) / 7.0).reshape(1, 1, -1)
    c.write(str(path))


@pytest.fixture
def c3d_in(tmp_path):
    pts = _capture_points()
    rng = np.random.default_rng(1)
    gaps = rng.random(pts.shape[:2]) < 0.1
    gaps[10:30, 5] = True
    labels = ["Subject:" + n for n in PRODUCTION53] + ["Subject:FOO"]
    pts = np.concatenate([pts, pts[:, :1] + 0.1], 1)
    gaps = np.concatenate([gaps, np.zeros((len(pts), 1), bool)], 1)
    path = tmp_path / "take.c3d"
    write_test_c3d(path, labels, pts, gaps)
    return path


def run(args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


# ------------------------------------------------------------------------------------------------ CLI, C3D in

def test_c3d_in_bvh_npz_filled(tmp_path, c3d_in, model_path):
    out, npz, filled = tmp_path / "out.bvh", tmp_path / "out.npz", tmp_path / "filled.c3d"
    r = run([c3d_in, out, "--model", model_path, "--npz", npz, "--filled", filled, "-q"])
    assert r.exit_code == 0, r.output
    assert "FOO" in r.output and "warning" in r.output          # unknown label: no network prior, classical fills
    assert "frames: 60" in r.output and "residual" in r.output and "gaps filled" in r.output
    assert "filled by" in r.output                                # the per-marker gap table

    m = read_bvh(out)
    assert m.num_frames == 60 and m.skeleton.num_joints == 31
    assert abs(m.fps - 60.0) < 1e-3
    text = out.read_text()
    assert "Frame Time: 0.01666667" in text and "CHANNELS 3 Zrotation Xrotation Yrotation" in text

    z = np.load(npz)
    for key in ("joints", "joint_rotations", "markers", "measured", "fill_method", "labels", "joint_names",
                "marker_names", "fps", "predicted"):
        assert key in z.files
    assert z["joints"].shape == (60, 31, 3) and z["joint_rotations"].shape == (60, 31, 3, 3)
    # columns: the file's 54 markers, then the network's markers the file lacks
    assert z["markers"].shape == (60, 57, 3)
    assert list(z["labels"][54:]) == ["Subject:L4", "Subject:LTSH", "Subject:RTSH"]
    meas = z["measured"]
    assert not meas[:, 54:].any()
    methods = z["fill_method"]
    assert (methods[meas] == "measured").all() and (methods[~meas] != "measured").all()

    src, dst = ezc3d.c3d(str(c3d_in)), ezc3d.c3d(str(filled))
    a, b = src["data"]["points"], dst["data"]["points"]
    assert b.shape == (4, 54 + 3, 60)
    measured = np.isfinite(a[:3]).all(0)
    np.testing.assert_array_equal(b[:3, :54][:, measured], a[:3][:, measured])  # bit-exact
    assert np.isfinite(b[:3, :53]).all()                                       # every model marker filled
    labels = dst["parameters"]["POINT"]["LABELS"]["value"]
    assert labels[:54] == src["parameters"]["POINT"]["LABELS"]["value"]
    assert labels[54:] == ["Subject:L4", "Subject:LTSH", "Subject:RTSH"]
    assert dst["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert dst["header"]["points"]["frame_rate"] == 60.0
    np.testing.assert_array_equal(dst["data"]["analogs"], src["data"]["analogs"])
    # the filled C3D holds the npz's markers (file units: mm) wherever something filled them
    fin = np.isfinite(z["markers"]).all(-1)
    np.testing.assert_allclose(b[:3].transpose(2, 1, 0)[fin], z["markers"][fin] * 1000.0, atol=1e-2)


def test_shape_prior_is_said_in_the_summary_and_keeps_measured_samples(tmp_path, c3d_in, model_path):
    out, summary, filled = tmp_path / "sp.bvh", tmp_path / "sp.json", tmp_path / "sp.c3d"
    r = run([c3d_in, out, "--model", model_path, "--shape-prior", "--summary", summary, "--filled", filled, "-q"])
    assert r.exit_code == 0, r.output
    assert "calibration: body-shape prior from the bank, layout production56" in r.output
    s = json.loads(summary.read_text())
    assert s["shape_prior"]["layout"] == "production56" and s["shape_prior"]["landmarks"] >= 50
    assert s["shape_prior"]["mode"] == "on" and s["shape_prior"]["used"] and s["shape_prior"]["median_u"] >= 0
    a, b = ezc3d.c3d(str(c3d_in))["data"]["points"], ezc3d.c3d(str(filled))["data"]["points"]
    measured = np.isfinite(a[:3]).all(0)
    np.testing.assert_array_equal(b[:3, :54][:, measured], a[:3][:, measured])  # bit-exact
    assert read_bvh(out).num_frames == 60
    # off: the summary has no such line. The default (auto) says what it decided: this 60-frame take with a third of
    # its samples missing is calibrated poorly without the prior (34 mm), so it is calibrated with it too, and
    # its landmarks do not conform after it either
    r = run([c3d_in, tmp_path / "plain.bvh", "--model", model_path, "--shape-prior", "off", "-q"])
    assert r.exit_code == 0 and "body-shape prior" not in r.output
    r = run([c3d_in, tmp_path / "auto.bvh", "--model", model_path, "--summary", tmp_path / "auto.json", "-q"])
    assert r.exit_code == 0 and "calibration: without the body-shape prior (--shape-prior auto)" in r.output
    sa = json.loads((tmp_path / "auto.json").read_text())["shape_prior"]
    assert sa["mode"] == "auto" and not sa["used"] and sa["median_u"] > 3.0 and sa["median_u_without"] > 0


def test_y_up_input_npz_in_input_axes(tmp_path, model_path):
    pts = _capture_points(t=20)
    gaps = np.zeros(pts.shape[:2], bool)
    gaps[3, 4] = True
    path = tmp_path / "yup.c3d"
    write_test_c3d(path, PRODUCTION53, pts, gaps, up="Y", analog=False)
    r = run([path, tmp_path / "o.bvh", "--model", model_path, "--npz", tmp_path / "o.npz", "--filled",
             tmp_path / "f.c3d", "-q"])
    assert r.exit_code == 0, r.output
    z = np.load(tmp_path / "o.npz")
    raw = ezc3d.c3d(str(path))["data"]["points"][:3].transpose(2, 1, 0) / 1000.0  # file axes, metres
    meas = z["measured"][:, :53]
    np.testing.assert_allclose(z["markers"][:, :53][meas], raw[meas], atol=1e-6)  # measured samples, file axes
    # rotations are proper rotations in the input's axes too
    rr = z["joint_rotations"].astype(np.float64)
    np.testing.assert_allclose(np.linalg.det(rr), 1.0, atol=1e-4)
    # the filled file keeps the input's axes: re-reading it gives the same Z-up capture where measured
    from occlu.formats import load_capture
    c1, c2 = load_capture(path), load_capture(tmp_path / "f.c3d")
    assert c2.up_axis == "Y" and c2.visible[:, :53].all()
    np.testing.assert_allclose(c2.positions[:, :53][c1.visible], c1.positions[c1.visible], atol=1e-6)


def test_sfu_text_in_smooth(tmp_path, model_path):
    pts = _capture_points(t=30) * 1000.0
    pts[5:9, 2] = 0.0  # SFU gaps are 0 0 0
    yup = np.stack([pts[..., 0], pts[..., 2], -pts[..., 1]], -1)
    head = "Frames\t" + "\t".join(f"Subject:{n} X\tSubject:{n} Y\tSubject:{n} Z" for n in PRODUCTION53)
    rows = [f"{i}\t" + "\t".join(f"{v:.3f}" for v in yup[i].ravel()) for i in range(len(yup))]
    path = tmp_path / "take.txt"
    path.write_text(head + "\n" + "\n".join(rows) + "\n")
    r = run([path, tmp_path / "o.bvh", "--model", model_path, "--smooth", "--filled", tmp_path / "f.c3d", "-q"])
    assert r.exit_code == 0, r.output
    assert read_bvh(tmp_path / "o.bvh").num_frames == 30
    f = ezc3d.c3d(str(tmp_path / "f.c3d"))
    assert f["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert np.isfinite(f["data"]["points"][:3]).all()


def test_marker_map(tmp_path, model_path):
    pts = _capture_points(t=10)
    labels = [f"M{i:02d}" for i in range(53)]
    path = tmp_path / "odd.c3d"
    write_test_c3d(path, labels, pts, np.zeros(pts.shape[:2], bool), analog=False)
    r = run([path, tmp_path / "o.bvh", "--model", model_path, "-q"])
    assert r.exit_code == 2 and "only 0 of the model's 56 markers" in r.output
    mp = tmp_path / "map.yaml"
    mp.write_text("markers:\n" + "".join(f"  {lab}: {n}\n" for lab, n in zip(labels, PRODUCTION53)))
    r = run([path, tmp_path / "o.bvh", "--model", model_path, "--marker-map", mp, "-q"])
    assert r.exit_code == 0, r.output
    assert "53 of 56" in r.output


# ------------------------------------------------------------------------------------------------ errors

def _assert_clean_failure(r, folder, *needles):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    for n in needles:
        assert n in lines[0]
    leftovers = [p.name for p in folder.iterdir() if p.suffix in (".bvh", ".npz") or "tmp" in p.name]
    assert leftovers == []


def test_corrupt_and_empty_c3d(tmp_path, model_path):
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"\x02P" + os.urandom(600))
    out = tmp_path / "out"
    out.mkdir()
    r = run([bad, out / "o.bvh", "--model", model_path, "--npz", out / "o.npz", "-q"])
    _assert_clean_failure(r, out, "bad.c3d")
    empty = tmp_path / "empty.c3d"
    empty.write_bytes(b"")
    r = run([empty, out / "o.bvh", "--model", model_path, "-q"])
    _assert_clean_failure(r, out, "empty.c3d")


def test_no_visible_marker_is_refused(tmp_path, model_path):
    pts = _capture_points(t=8)
    path = tmp_path / "blind.c3d"
    write_test_c3d(path, list(PRODUCTION53), pts, np.ones((8, 53), bool), analog=False)
    out = tmp_path / "out"
    out.mkdir()
    r = run([path, out / "o.bvh", "--model", model_path, "--npz", out / "o.npz", "-q"])
    _assert_clean_failure(r, out, "blind.c3d", "no marker is visible")
    assert list(out.iterdir()) == []


def test_no_matching_labels(tmp_path, model_path):
    pts = _capture_points(t=5, m=12)
    path = tmp_path / "other.c3d"
    write_test_c3d(path, [f"Q{i}" for i in range(10)] + ["LFHD", "RFHD"], pts, np.zeros((5, 12), bool), analog=False)
    out = tmp_path / "out"
    out.mkdir()
    r = run([path, out / "o.bvh", "--model", model_path, "-q"])
    _assert_clean_failure(r, out, "only 2 of the model's 56 markers", "matched: LFHD, RFHD")


def test_missing_output_folder_and_model(tmp_path, c3d_in, model_path, monkeypatch):
    r = run([c3d_in, tmp_path / "nope" / "o.bvh", "--model", model_path, "-q"])
    _assert_clean_failure(r, tmp_path, "does not exist")
    r = run([c3d_in, tmp_path / "o.bvh", "--model", model_path, "--filled", tmp_path / "nope" / "f.c3d", "-q"])
    _assert_clean_failure(r, tmp_path, "--filled")
    import solver.capture.solve as solve_module
    monkeypatch.setattr(solve_module, "DEFAULT_MODEL", tmp_path / "absent.pt")
    r = run([c3d_in, tmp_path / "o.bvh", "-q"])
    _assert_clean_failure(r, tmp_path, "--model")


# ------------------------------------------------------------------------------------------------ BVH maths

def _consistent_take(skel, t=40, seed=0):
    """Rest-relative global rotations and the joints they imply on the body's own bones."""
    names, parents, h = skel
    rng = np.random.default_rng(seed)
    j = len(names)
    base = Rotation.random(j, random_state=seed).as_rotvec() * 0.5
    tt = np.arange(t)[:, None, None] / 30.0
    rv = base[None] + 0.3 * np.sin(2 * np.pi * tt + rng.uniform(0, 6, (1, j, 3)))
    q = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(t, j, 3, 3)
    p = np.zeros((t, j, 3))
    p[:, 0] = [0, 0, 1.0] + 0.1 * np.sin(tt[:, 0] * [1, 2, 3])
    for k in range(1, j):
        p[:, k] = p[:, parents[k]] + np.einsum("tab,b->ta", q[:, parents[k]], h[k] - h[parents[k]])
    return q, p


def test_bvh_fk_reproduces_joints(tmp_path, skel):
    names, parents, h = skel
    q, p = _consistent_take(skel)
    for rest in (h, None):
        m = solved_motion(p, q, names, parents, rest, 30.0)
        np.testing.assert_allclose(m.joint_positions(), p, atol=1e-9)
    # the rest pose is a T-pose: arms along +-X, legs down, spine up
    off = dict(zip(names, solved_motion(p, q, names, parents, h, 30.0).skeleton.offsets))
    for child, axis in (("LeftForeArm", [1, 0, 0]), ("RightForeArm", [-1, 0, 0]), ("LeftLeg", [0, 0, -1]),
                        ("Spine1", [0, 0, 1])):
        assert np.dot(off[child] / np.linalg.norm(off[child]), axis) > 0.999
    # written and read back (cm, Y-up in the file): same joints
    write_solved_bvh(tmp_path / "t.bvh", m)
    back = read_bvh(tmp_path / "t.bvh")
    assert back.meta["unit"] == "cm"
    np.testing.assert_allclose(back.joint_positions(), p, atol=2e-5)


def test_take_rest_offsets_and_fit(skel):
    names, parents, h = skel
    q, p = _consistent_take(skel, seed=3)
    np.testing.assert_allclose(rest_joint_positions(take_rest_offsets(p, q, parents), parents), h - h[0], atol=1e-9)
    # rotations off by a random tilt: fitting to the joints restores FK of every joint
    noise = Rotation.from_rotvec(np.random.default_rng(4).normal(0, 0.2, (q.shape[0] * q.shape[1], 3)))
    qn = noise.as_matrix().reshape(q.shape) @ q
    raw = solved_motion(p, qn, names, parents, h, 30.0, fit_joints=False).joint_positions()
    fit = solved_motion(p, qn, names, parents, h, 30.0, fit_joints=True).joint_positions()
    assert np.abs(raw - p).max() > 0.02
    np.testing.assert_allclose(fit, p, atol=1e-7)
    assert fit_rotations_to_joints(q, p, np.zeros((len(names), 3)), parents).shape == q.shape


def test_smoothing(skel):
    q, p = _consistent_take(skel, t=200, seed=5)
    rng = np.random.default_rng(6)
    noise = Rotation.from_rotvec(rng.normal(0, 0.05, (q.shape[0] * q.shape[1], 3))).as_matrix().reshape(q.shape)
    qn = noise @ q
    qs = smooth_rotations(qn, 2.0)
    np.testing.assert_allclose(np.linalg.det(qs), 1.0, atol=1e-9)

    def ang(a, b):
        return np.degrees(Rotation.from_matrix((np.swapaxes(a, -1, -2) @ b).reshape(-1, 3, 3)).magnitude()).mean()
    assert ang(qs, q) < 0.6 * ang(qn, q)
    const = np.broadcast_to(q[:1], q.shape)
    np.testing.assert_allclose(smooth_rotations(const, 3.0), const, atol=1e-9)
    root = p[:, 0]  # slow root motion
    pn = root + rng.normal(0, 0.005, root.shape)
    assert np.abs(smooth_positions(pn, 2.0) - root).mean() < 0.6 * np.abs(pn - root).mean()


# ------------------------------------------------------------------------------------------------ Blender

BLENDER_SCRIPT = r"""
import json, sys, bpy
import io_anim_bvh.import_bvh as ib, builtins
ib.open = lambda f, m='r', *a, **k: builtins.open(f, m.replace('U', ''), *a, **k)
path, out, frames = sys.argv[sys.argv.index('--') + 1:][:3]
bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, update_scene_fps=True, update_scene_duration=True)
arm = [o for o in bpy.context.scene.objects if o.type == 'ARMATURE'][0]
act = arm.animation_data.action
res = {'bones': len(arm.data.bones), 'frame_range': list(act.frame_range), 'heads': {}}
for f in [int(x) for x in frames.split(',')]:
    bpy.context.scene.frame_set(f)
    res['heads'][f] = {pb.name: list(arm.matrix_world @ pb.head) for pb in arm.pose.bones}
json.dump(res, open(out, 'w'))
"""


def blender_heads(bvh, tmp_path, frames):
    exe = shutil.which("blender")
    if exe is None:
        pytest.skip("Blender is not installed (Debian: apt-get install -y --no-install-recommends blender)")
    script = tmp_path / "check.py"
    script.write_text(BLENDER_SCRIPT)
    out = tmp_path / "blender.json"
    subprocess.run([exe, "-b", "--factory-startup", "--python", str(script), "--", str(bvh), str(out),
                    ",".join(map(str, frames))], check=True, capture_output=True, timeout=240)
    return json.loads(out.read_text())


def test_blender_imports_bvh(tmp_path, skel):
    names, parents, _ = skel
    q, p = _consistent_take(skel, t=24, seed=7)
    m = solved_motion(p, q, names, parents, None, 30.0)
    write_solved_bvh(tmp_path / "t.bvh", m, units="m")
    frames = [1, 12, 24]
    res = blender_heads(tmp_path / "t.bvh", tmp_path, frames)
    assert res["bones"] == 31
    assert res["frame_range"][1] - res["frame_range"][0] + 1 == 24
    for f in frames:
        heads = np.array([res["heads"][str(f)][n] for n in names])
        # Blender's import (forward -Z, up Y) maps the file's Y-up back onto our Z-up world
        np.testing.assert_allclose(heads, p[f - 1], atol=1e-4)


# ------------------------------------------------------------------------------------------------ real data

def test_real_captures_with_default_model(tmp_path, shared_data):
    if not DEFAULT_MODEL.exists():
        pytest.skip(f"no packaged default model yet ({DEFAULT_MODEL})")
    squat = shared_data / "c3d" / "nimblephysics" / "squat.c3d"
    out, filled, npz = tmp_path / "squat.bvh", tmp_path / "squat_filled.c3d", tmp_path / "squat.npz"
    r = run([squat, out, "--filled", filled, "--npz", npz, "--device", "cpu", "-q"])
    assert r.exit_code == 0, r.output
    assert "53 of 56" in r.output and "skeleton: kinematic" in r.output
    m = read_bvh(out)
    # the BVH is the fitted skeleton: its forward kinematics give the fitted joints, with constant bone lengths
    from occlu.core.units import to_z_up
    from occlu.formats import load_capture

    z = np.load(npz)
    fitted = to_z_up(z["joints"].astype(np.float64), load_capture(squat).up_axis)
    fk = m.joint_positions()
    np.testing.assert_allclose(fk, fitted, atol=1e-3)
    bone = np.linalg.norm(fk[:, 1:] - fk[:, m.skeleton.parents[1:]], axis=-1)
    assert (bone.max(0) - bone.min(0)).max() < 1e-4
    src = ezc3d.c3d(str(squat))
    n = src["data"]["points"].shape[2]
    assert m.num_frames == n
    a, b = src["data"]["points"], ezc3d.c3d(str(filled))["data"]["points"]
    ok = np.isfinite(a[:3]).all(0)
    np.testing.assert_array_equal(b[:3, : a.shape[1]][:, ok], a[:3][:, ok])
    if shutil.which("blender"):
        frames = [1, n // 2, n]
        res = blender_heads(out, tmp_path, frames)
        assert res["bones"] == 31 and res["frame_range"][1] - res["frame_range"][0] + 1 == n
        p = m.joint_positions() * 100.0  # Blender imports the centimetre file at scale 1
        for f in frames:
            heads = np.array([res["heads"][str(f)][nm] for nm in m.skeleton.names])
            np.testing.assert_allclose(heads, p[f - 1], atol=1e-2)


def test_cuda_unavailable_is_a_user_error(tmp_path, c3d_in, model_path):
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    r = run([c3d_in, tmp_path / "o.bvh", "--model", model_path, "--device", "cuda", "-q"])
    _assert_clean_failure(r, tmp_path, "--device")
