"""Marker capture readers: C3D, SFU text, TRC, OpenMoCap npz, HDF5 dispatch; label normalisation and regions."""
from __future__ import annotations

import csv
import json

import h5py
import numpy as np
import pytest

from occlu.core.errors import InputError
from occlu.core.capture import Capture, detect_up_axis
from occlu.formats import load_capture, load_captures
from occlu.core.units import to_z_up
from occlu.core.marker_names import (CMU41, OTHER_REGION, PLUG_IN_GAIT39, PRODUCTION53, PRODUCTION56, REGIONS,
                                body_region, normalise_label)
from occlu.analysis.stats import capture_summary, marker_table

ezc3d = pytest.importorskip("ezc3d")


def upright_cloud(T=20, M=12, seed=0):
    """Markers of a standing-ish body in a Z-up world (metres): tall along Z, narrow along X/Y."""
    rng = np.random.default_rng(seed)
    base = np.column_stack([rng.uniform(-0.2, 0.2, M), rng.uniform(-0.15, 0.15, M), np.linspace(0.05, 1.75, M)])
    drift = np.linspace(0, 1.0, T)[:, None, None] * np.array([1.0, 0.3, 0.0])
    return base[None] + drift + rng.normal(0, 0.005, (T, M, 3))


def write_c3d(path, labels, xyz_mm, rate=100.0, y_screen=None, extra=None, units="mm"):
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    pts = np.ones((4, xyz_mm.shape[1], xyz_mm.shape[0]))
    pts[:3] = xyz_mm.transpose(2, 1, 0)
    c["data"]["points"] = pts
    if y_screen:
        c.add_parameter("POINT", "Y_SCREEN", [y_screen])
    for group, value in (extra or {}).items():
        c.add_parameter("POINT", group, value)
    c.write(str(path))


# --------------------------------------------------------------------------------------------- names / regions

def test_normalise_strips_prefix_and_aliases():
    assert normalise_label("Subject0005:ARIEL ") == "ARIEL"
    assert normalise_label("Male:RBAC") == "RBAK"
    assert normalise_label("LHEE") == "LHEL"
    assert normalise_label("L.ASIS") == "LFWT"
    assert normalise_label("lkne") == "LKNE"
    assert normalise_label("L.Sac.Wand") == "L.Sac.Wand"          # unknown names kept as written
    assert normalise_label("LHEE", aliases=False) == "LHEE"


def test_every_known_set_has_regions():
    assert len(PRODUCTION56) == 56 and len(PRODUCTION53) == 53 and len(PLUG_IN_GAIT39) == 39 and len(CMU41) == 41
    for names in (PRODUCTION56, PLUG_IN_GAIT39, CMU41):
        regs = [body_region(n) for n in names]
        assert OTHER_REGION not in regs, [n for n, r in zip(names, regs) if r == OTHER_REGION]
    assert set(body_region(n) for n in PRODUCTION56) == set(REGIONS)
    assert body_region("LFHD") == "head" and body_region("RFWT") == "waist" and body_region("LIHAND") == "hands"
    assert body_region("LTOE") == "feet" and body_region("RKNI") == "legs" and body_region("STRN") == "torso"
    # other labs' names by pattern
    assert body_region("R.Shoulder") == "torso" and body_region("L.Knee") == "legs"
    assert body_region("L.PosteriorFoot") == "feet" and body_region("boite:gauche_ext") == OTHER_REGION


# --------------------------------------------------------------------------------------------- up axis

def test_detect_up_axis_and_rotation():
    z_up = upright_cloud()
    assert detect_up_axis(z_up) == "Z"
    y_up = np.stack([z_up[..., 0], z_up[..., 2], -z_up[..., 1]], axis=-1)  # the same body in a Y-up world
    assert detect_up_axis(y_up) == "Y"
    np.testing.assert_allclose(to_z_up(y_up, "Y"), z_up)
    assert detect_up_axis(np.full((3, 4, 3), np.nan), default="Z") == "Z"


# --------------------------------------------------------------------------------------------- C3D

def test_c3d_synthetic(tmp_path):
    xyz = upright_cloud(T=30, M=5) * 1000.0
    labels = ["Subj:LFHD", "Subj:RFHD", "Subj:LTOE", "*3", "LHipAngles"]
    xyz[5:8, 0] = np.nan            # gap as NaN (ezc3d writes residual -1)
    xyz[0:4, 1] = 0.0               # zero-coded gap at the start of the take
    path = tmp_path / "t.c3d"
    write_c3d(path, labels, xyz, rate=100.0, extra={"ANGLES": ["LHipAngles"]})
    cap = load_capture(path)
    assert isinstance(cap, Capture)
    assert cap.marker_names == ["LFHD", "RFHD", "LTOE"]            # unlabelled and model outputs skipped
    assert cap.labels == ["Subj:LFHD", "Subj:RFHD", "Subj:LTOE"]
    assert cap.fps == 100.0 and cap.units == "mm" and cap.up_axis == "Z"
    assert cap.positions.shape == (30, 3, 3)
    assert np.isnan(cap.positions[5:8, 0]).all() and not cap.visible[5:8, 0].any()
    assert np.isnan(cap.positions[0:4, 1]).all() and cap.visible[4:, 1].all()
    np.testing.assert_allclose(cap.positions[10, 2], xyz[10, 2] / 1000.0, rtol=1e-5)   # mm -> m, Z-up kept
    s = capture_summary(~cap.visible)
    assert s["n_interior_gaps"] == 1 and s["n_edge_gaps"] == 1 and s["max_gap_frames"] == 4


def test_c3d_y_up_by_parameter_and_by_data(tmp_path):
    z_up = upright_cloud(T=10, M=6)
    y_up_mm = np.stack([z_up[..., 0], z_up[..., 2], -z_up[..., 1]], axis=-1) * 1000.0
    labels = [f"M{i}" for i in range(6)]
    for y_screen in ("+Y", None):
        path = tmp_path / f"y_{y_screen is None}.c3d"
        write_c3d(path, labels, y_up_mm, y_screen=y_screen)
        cap = load_capture(path)
        assert cap.up_axis == "Y"
        np.testing.assert_allclose(cap.positions, z_up, atol=1e-4)
    forced = load_capture(tmp_path / "y_True.c3d", up_axis="Z")
    assert forced.up_axis == "Z"


def test_c3d_units_metres(tmp_path):
    xyz = upright_cloud(T=5, M=4)
    write_c3d(tmp_path / "m.c3d", ["A", "B", "C", "D"], xyz, units="m")
    cap = load_capture(tmp_path / "m.c3d")
    np.testing.assert_allclose(cap.positions, xyz, rtol=1e-5)


def test_bad_files_raise_input_error(tmp_path):
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"this is not a c3d file at all" * 20)
    with pytest.raises(InputError) as err:
        load_capture(bad)
    assert "bad.c3d" in str(err.value)
    with pytest.raises(InputError, match="unsupported capture format"):
        p = tmp_path / "x.bvh"
        p.write_text("HIERARCHY")
        load_capture(p)
    with pytest.raises(InputError, match="file not found"):
        load_capture(tmp_path / "missing.c3d")
    empty = tmp_path / "empty.txt"
    empty.write_text("")
    with pytest.raises(InputError, match="empty.txt: header"):
        load_capture(empty)
    empty_trc = tmp_path / "empty.trc"
    empty_trc.write_text("")
    with pytest.raises(InputError, match="PathFileType"):
        load_capture(empty_trc)


# --------------------------------------------------------------------------------------------- SFU text

def write_sfu(path, labels, xyz_mm):
    head = "Frames\t" + "\t".join(f"Subject0005:{n} X\tSubject0005:{n} Y\tSubject0005:{n} Z\t" for n in labels)
    rows = []
    for t in range(xyz_mm.shape[0]):
        cells = [f"{t + 1:4d}"]
        for m in range(len(labels)):
            cells += [f"{v:12.3f}" for v in xyz_mm[t, m]] + [""]
        rows.append("\t".join(cells))
    path.write_text("\n" + head + "\n" + "\n".join(rows) + "\n")


def test_sfu_txt_synthetic(tmp_path):
    z_up = upright_cloud(T=12, M=3)
    y_up_mm = np.stack([z_up[..., 0], z_up[..., 2], -z_up[..., 1]], axis=-1) * 1000.0
    y_up_mm[3:6, 2] = 0.0
    path = tmp_path / "take.txt"
    write_sfu(path, ["ARIEL", "LFWT", "RTOE"], y_up_mm)
    cap = load_capture(path)
    assert cap.marker_names == ["ARIEL", "LFWT", "RTOE"] and cap.fps == 120.0 and cap.up_axis == "Y"
    assert not cap.visible[3:6, 2].any() and cap.visible[:, :2].all()
    ok = cap.visible
    np.testing.assert_allclose(cap.positions[ok], z_up[ok], atol=1e-3)
    assert load_capture(path, fps=60).fps == 60.0


def test_sfu_txt_malformed(tmp_path):
    p = tmp_path / "bad.txt"
    p.write_text("\nFrames\tA X\tA Y\tA Z\t\n1\t1.0\tabc\t3.0\t\n")
    with pytest.raises(InputError, match="bad.txt: line 3"):
        load_capture(p)
    p.write_text("\nTime\tA X\n")
    with pytest.raises(InputError, match="header"):
        load_capture(p)


# --------------------------------------------------------------------------------------------- TRC

def write_trc(path, labels, xyz, units="mm", rate=60.0, blank=None):
    T, M, _ = xyz.shape
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate}\t{rate}\t{T}\t{M}\t{units}\t{rate}\t1\t{T}",
             "Frame#\tTime\t" + "\t\t\t".join(labels) + "\t\t",
             "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(M)),
             ""]
    for t in range(T):
        cells = [str(t + 1), f"{t / rate:.5f}"]
        for m in range(M):
            cells += ["" if blank and (t, m) in blank else f"{v:.5f}" for v in xyz[t, m]]
        lines.append("\t".join(cells))
    path.write_text("\n".join(lines) + "\n")


def test_trc_synthetic(tmp_path):
    z_up = upright_cloud(T=15, M=4)
    y_up_mm = np.stack([z_up[..., 0], z_up[..., 2], -z_up[..., 1]], axis=-1) * 1000.0
    path = tmp_path / "walk.trc"
    write_trc(path, ["LASI", "RASI", "LKNE", "RKNE"], y_up_mm, blank={(4, 1), (5, 1)})
    cap = load_capture(path)
    assert cap.marker_names == ["LFWT", "RFWT", "LKNE", "RKNE"] and cap.labels[0] == "LASI"
    assert cap.fps == 60.0 and cap.up_axis == "Y" and cap.units == "mm"
    assert not cap.visible[4:6, 1].any() and cap.visible.sum() == 15 * 4 - 2
    np.testing.assert_allclose(cap.positions[cap.visible], z_up[cap.visible], atol=1e-4)


def test_trc_malformed(tmp_path):
    path = tmp_path / "bad.trc"
    write_trc(path, ["A", "B"], upright_cloud(T=3, M=2))
    text = path.read_text().splitlines()
    text[2] = text[2].replace("60.0", "fast", 1)
    path.write_text("\n".join(text))
    with pytest.raises(InputError, match="bad.trc: DataRate"):
        load_capture(path)


# --------------------------------------------------------------------------------------------- npz / hdf5

def test_openmocap_npz(tmp_path):
    T = 8
    m1 = np.tile(upright_cloud(T=T, M=56), 1)
    m1[2:4, 10] = 0.0
    np.savez(tmp_path / "seq.npz", M=m1, M1=m1, J_t=np.zeros((T, 24, 3)))
    cap = load_capture(tmp_path / "seq.npz")
    assert cap.marker_names == list(PRODUCTION56) and cap.fps == 120.0
    assert not cap.visible[2:4, 10].any() and np.isnan(cap.positions[2:4, 10]).all()
    assert cap.visible.sum() == T * 56 - 2
    np.savez(tmp_path / "short.npz", M1=m1[:, :50])
    with pytest.raises(InputError, match="short.npz: M1"):
        load_capture(tmp_path / "short.npz")
    np.savez(tmp_path / "nom1.npz", M=m1)
    with pytest.raises(InputError, match="nom1.npz: M1: missing"):
        load_capture(tmp_path / "nom1.npz")


def _write_tiny_h5(path, names, vis, seqs):
    """Sequences in our dataset schema, with the dataset writer when present, else plain h5py."""
    F, M = vis.shape
    obs = np.where(vis[..., None], 1.0, np.nan).astype("f4") * np.ones(3, "f4")
    try:
        from occlu.formats.hdf5 import DatasetHeader, SequenceRecord, write_dataset
    except ImportError:
        with h5py.File(path, "w") as f:
            f["observed"], f["visible"] = obs, vis
            f.attrs["marker_names"] = names
            g = f.create_group("sequences")
            g["start"] = np.array([s for s, _, _, _ in seqs], "i8")
            g["length"] = np.array([n for _, n, _, _ in seqs], "i8")
            g["name"] = np.array([nm for _, _, nm, _ in seqs], dtype=h5py.string_dtype())
            g["fps"] = np.array([fps for _, _, _, fps in seqs])
        return
    header = DatasetHeader(marker_names=names, joint_names=["Hips"], joint_parents=[-1])
    recs = [SequenceRecord(name=nm, markers=np.nan_to_num(obs[s:s + n]), observed=obs[s:s + n],
                           visible=vis[s:s + n], camera_count=vis[s:s + n].astype("u1") * 2,
                           shifted=np.zeros((n, M), bool), joints=np.zeros((n, 1, 3)),
                           joint_rotations=np.tile(np.eye(3), (n, 1, 1, 1)), fps=fps)
            for s, n, nm, fps in seqs]
    write_dataset(path, header, recs)


def test_hdf5_sequences(tmp_path):
    names = ["LFHD", "RFHD", "LTOE"]
    vis = np.ones((30, 3), bool)
    vis[3:5, 0] = False
    path = tmp_path / "d.h5"
    _write_tiny_h5(path, names, vis, [(0, 10, "a", 120.0), (10, 20, "b", 60.0)])
    caps = load_captures(path)
    assert [c.name for c in caps] == ["a", "b"] and [c.n_frames for c in caps] == [10, 20]
    assert caps[1].fps == 60.0 and not caps[0].visible[3:5, 0].any() and np.isnan(caps[0].positions[3:5, 0]).all()
    assert caps[0].visible.sum() == 28
    assert load_capture(path, sequence="b").n_frames == 20
    with pytest.raises(InputError, match="2 sequences"):
        load_capture(path)


# --------------------------------------------------------------------------------------------- real data

def test_sfu_jogging_facts(shared_data):
    cap = load_capture(shared_data / "sfu" / "0005_Jogging001.txt")
    assert cap.positions.shape == (1377, 53, 3) and sorted(cap.marker_names) == sorted(PRODUCTION53)
    s = capture_summary(~cap.visible)
    assert round(100 * s["missing_frac"], 1) == 2.9
    assert s["n_interior_gaps"] == 360 and s["median_interior_gap_frames"] == 3 and s["max_gap_frames"] == 54
    worst = max(marker_table(~cap.visible, cap.marker_names), key=lambda r: r["missing_frac"])
    assert worst["marker"] == "RFWT" and round(100 * worst["missing_frac"], 1) == 26.9
    z = cap.positions[..., 2]
    assert 0.0 <= np.nanmin(z) < 0.1 and 1.5 < np.nanmax(z) < 2.0          # Y-up mm -> Z-up metres


C3D_CHECK = ["nimblephysics/squat.c3d", "btkdata/type1.C3D", "mocaprecovery/03_rolling.c3d",
             "btkdata/PiG_Motion-FlatFoot-Full.c3d", "pycgm/Movement_trial.c3d", "btkdata/sub_labels.c3d",
             "btkdata/Eb015pr.c3d"]


@pytest.mark.parametrize("rel", C3D_CHECK)
def test_c3d_agrees_with_shared_stats(shared_data, rel):
    ref = {e["file"]: e for e in json.loads((shared_data / "c3d" / "_stats" / "c3d_stats.json").read_text())}[rel]
    rows = [r for r in csv.DictReader(open(shared_data / "c3d" / "_stats" / "per_marker_gaps.csv")) if r["file"] == rel]
    cap = load_capture(shared_data / "c3d" / rel)
    assert cap.n_markers == ref["physical_markers"] and cap.fps == ref["rate_hz"] and cap.n_frames == ref["frames"]
    s = capture_summary(~cap.visible)
    assert round(s["missing_frac"], 4) == ref["missing_frac_physical"]
    for key in ("markers_with_any_gap", "markers_never_seen", "n_interior_gaps", "max_gap_frames"):
        assert s[key] == ref[key], key
    assert s["median_interior_gap_frames"] == pytest.approx(ref["median_interior_gap_frames"])
    assert s["p90_interior_gap_frames"] == pytest.approx(ref["p90_interior_gap_frames"])
    table = marker_table(~cap.visible, cap.labels)
    assert [r["marker"] for r in table] == [r["marker"] for r in rows]
    for mine, theirs in zip(table, rows):
        assert round(mine["missing_frac"], 4) == float(theirs["missing_frac"])
        assert mine["n_gaps"] == int(theirs["n_gaps"]) and mine["n_interior_gaps"] == int(theirs["n_interior_gaps"])
        assert mine["max_gap_frames"] == int(theirs["max_gap_frames"])
        assert mine["median_interior_gap_frames"] == pytest.approx(float(theirs["median_interior_gap_frames"]))


def test_squat_is_y_up_and_production53(shared_data):
    cap = load_capture(shared_data / "c3d" / "nimblephysics" / "squat.c3d")
    assert cap.up_axis == "Y" and sorted(cap.marker_names) == sorted(PRODUCTION53)
    head = cap.positions[:, cap.marker_names.index("LFHD"), 2]
    toe = cap.positions[:, cap.marker_names.index("LTOE"), 2]
    assert np.nanmedian(head) > np.nanmedian(toe) + 1.0
