"""BVH reader/writer: conventions, round trips, malformed files, and every real BVH file in the shared data."""
from __future__ import annotations

import gzip
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlu.core.errors import InputError
from occlu.core.atomic import atomic_write
from occlu.formats.bvh import CMU_UNIT, Y_UP_TO_Z_UP, read_bvh, write_bvh, source_options
from occlu.formats import load_motion

SHARED_DATA = Path(os.environ.get("OCCLU_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))

# A small Y-up skeleton in centimetres with odd channel orders, a position channel set on a child, End Sites.
SYNTH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT Spine
  {
    OFFSET 0 20 0
    CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
    JOINT Head
    {
      OFFSET 0 55 5
      CHANNELS 3 Yrotation Xrotation Zrotation
      End Site
      {
        OFFSET 0 20 0
      }
    }
  }
  JOINT LeftUpLeg
  {
    OFFSET 10 -5 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -45 0
      CHANNELS 2 Xrotation Zrotation
      End Site
      {
        OFFSET 0 -45 3
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
1 90 2   10 20 30    0.5 20 1  5 -7 9    11 12 -13   40 -50 60    70 80
-3 91 4  -170 85 3   0 21 0    0 0 0     0 0 0       -20 0 10     95 -30
0 88 0   45 -89.9 0  1 19 -1   30 40 50  180 0 -180  0 90 0       -45 135
"""

ORDERS = {"Hips": "YXZ", "Spine": "XYZ", "Head": "YXZ", "LeftUpLeg": "ZXY", "LeftLeg": "XZ"}


def _expected_positions_yup(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Independent FK of SYNTH in the file's own Y-up centimetre frame (channels written out by hand)."""
    out = {}
    for t, r in enumerate(rows):
        def R(order, ang):
            return Rotation.from_euler(order, ang, degrees=True).as_matrix()
        g_hips = R("YXZ", r[3:6]); p_hips = r[0:3]
        g_spine = g_hips @ R("XYZ", r[9:12]); p_spine = p_hips + g_hips @ r[6:9]  # position channels replace OFFSET
        g_head = g_spine @ R("YXZ", r[12:15]); p_head = p_spine + g_spine @ np.array([0, 55, 5.0])
        p_head_end = p_head + g_head @ np.array([0, 20, 0.0])
        g_ul = g_hips @ R("ZXY", r[15:18]); p_ul = p_hips + g_hips @ np.array([10, -5, 0.0])
        g_ll = g_ul @ R("XZ", r[18:20]); p_ll = p_ul + g_ul @ np.array([0, -45, 0.0])
        p_ll_end = p_ll + g_ll @ np.array([0, -45, 3.0])
        for k, v in dict(Hips=p_hips, Spine=p_spine, Head=p_head, LeftUpLeg=p_ul, LeftLeg=p_ll,
                         Head_end=p_head_end, LeftLeg_end=p_ll_end).items():
            out.setdefault(k, []).append(v)
    return {k: np.array(v) for k, v in out.items()}


def _rows() -> np.ndarray:
    body = SYNTH.split("Frame Time: 0.0333333\n")[1]
    return np.array([[float(x) for x in line.split()] for line in body.strip().split("\n")])


@pytest.fixture()
def synth(tmp_path: Path) -> Path:
    p = tmp_path / "synth.bvh"
    p.write_text(SYNTH)
    return p


def _end_positions(m) -> dict[int, np.ndarray]:
    g = m.global_transforms()
    return {j: np.einsum("tij,j->ti", g[:, j, :3, :3], v) + g[:, j, :3, 3] for j, v in m.skeleton.end_sites.items()}


def test_axis_convention_is_a_proper_rotation_y_to_z():
    assert np.allclose(Y_UP_TO_Z_UP @ Y_UP_TO_Z_UP.T, np.eye(3))
    assert np.isclose(np.linalg.det(Y_UP_TO_Z_UP), 1.0)  # right-handed stays right-handed
    assert np.allclose(Y_UP_TO_Z_UP @ [0, 1, 0], [0, 0, 1])  # BVH up -> our up
    assert np.allclose(Y_UP_TO_Z_UP @ [0, 0, 1], [0, -1, 0])  # BVH facing +Z -> our -Y


def test_synthetic_reader_matches_independent_fk(synth: Path):
    m = read_bvh(synth, scale=0.01)
    assert m.skeleton.names == ["Hips", "Spine", "Head", "LeftUpLeg", "LeftLeg"]
    assert m.num_frames == 3 and np.isclose(m.fps, 1 / 0.0333333)
    assert m.meta["channels"]["LeftLeg"] == ["Xrotation", "Zrotation"]
    exp = _expected_positions_yup(_rows())
    pos = m.joint_positions()
    for j, name in enumerate(m.skeleton.names):
        want = exp[name] @ Y_UP_TO_Z_UP.T * 0.01
        np.testing.assert_allclose(pos[:, j], want, atol=1e-12)
    ends = _end_positions(m)
    np.testing.assert_allclose(ends[2], exp["Head_end"] @ Y_UP_TO_Z_UP.T * 0.01, atol=1e-12)
    np.testing.assert_allclose(ends[4], exp["LeftLeg_end"] @ Y_UP_TO_Z_UP.T * 0.01, atol=1e-12)
    # position channels of the non-root joint land in local_translations, others keep their offsets
    assert m.local_translations is not None
    np.testing.assert_allclose(m.local_translations[0, 1], np.array([0.5, 20, 1]) @ Y_UP_TO_Z_UP.T * 0.01)
    np.testing.assert_allclose(m.local_translations[:, 3], np.broadcast_to(m.skeleton.offsets[3], (3, 3)))


def test_standing_character_stands_along_plus_z(synth: Path):
    m = read_bvh(synth)
    pos = m.joint_positions()
    head, legs = m.skeleton.index("Head"), m.skeleton.index("LeftLeg")
    assert np.all(pos[:, head, 2] > pos[:, legs, 2])
    # rest skeleton: Spine offset (0, 20, 0) cm in Y-up is +Z in ours
    assert m.skeleton.offsets[1][2] > 0 and abs(m.skeleton.offsets[1][1]) < 1e-12


def test_scale_guess_picks_centimetres_metres_and_cmu_units(tmp_path: Path):
    # the same skeleton drawn at a human size in three units
    human_cm = SYNTH.replace("OFFSET 0 55 5", "OFFSET 0 55 5")  # ~1.85 m tall in cm
    p = tmp_path / "cm.bvh"
    p.write_text(human_cm)
    assert read_bvh(p).meta["unit"] == "cm"

    def rescale(text: str, f: float) -> str:
        def fix(mo):
            return "OFFSET " + " ".join(f"{float(v) * f:.6f}" for v in mo.group(1).split())
        return re.sub(r"OFFSET ([-\d. ]+)", fix, text)

    pm = tmp_path / "m.bvh"
    pm.write_text(rescale(SYNTH, 0.01))
    assert read_bvh(pm).meta["unit"] == "m"
    pc = tmp_path / "cmu.bvh"
    pc.write_text(rescale(SYNTH, 0.01 / CMU_UNIT))
    mc = read_bvh(pc)
    assert mc.meta["unit"] == "cmu" and np.isclose(mc.meta["scale"], CMU_UNIT)
    given = read_bvh(pc, scale=0.5)
    assert given.meta["scale"] == 0.5 and not given.meta["scale_guessed"]


def _assert_same_motion(a, b, atol_pos=1e-6, atol_rot=1e-7):
    assert a.skeleton.names == b.skeleton.names
    assert a.num_frames == b.num_frames and np.isclose(a.fps, b.fps, rtol=1e-6)
    ga, gb = a.global_transforms(), b.global_transforms()
    np.testing.assert_allclose(ga[..., :3, 3], gb[..., :3, 3], atol=atol_pos)
    np.testing.assert_allclose(ga[..., :3, :3], gb[..., :3, :3], atol=atol_rot)
    np.testing.assert_allclose(a.rotations, b.rotations, atol=atol_rot)
    ea, eb = _end_positions(a), _end_positions(b)
    assert ea.keys() == eb.keys()
    for k in ea:
        np.testing.assert_allclose(ea[k], eb[k], atol=atol_pos)


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YXZ", "ZYX"])
def test_synthetic_round_trip(synth: Path, tmp_path: Path, order: str):
    a = read_bvh(synth)
    out = tmp_path / f"rt_{order}.bvh"
    write_bvh(out, a, channel_order=order, **source_options(a))
    text = out.read_text()
    assert "Frame Time: 0.03333330" in text
    assert "CHANNELS 6 Xposition Yposition Zposition" in text
    assert f"CHANNELS 6 Xposition Yposition Zposition {' '.join(c + 'rotation' for c in order)}" in text
    b = read_bvh(out)
    assert np.isclose(b.meta["scale"], a.meta["scale"])
    _assert_same_motion(a, b)
    assert b.local_translations is not None
    np.testing.assert_allclose(a.local_translations, b.local_translations, atol=1e-9)


def test_write_in_metres_z_up_and_gzip(synth: Path, tmp_path: Path):
    a = read_bvh(synth)
    out = tmp_path / "rt.bvh.gz"
    write_bvh(out, a, up="z", scale=1.0)
    with gzip.open(out, "rt") as fh:
        assert fh.readline().strip() == "HIERARCHY"
    b = read_bvh(out, up="z", scale=1.0)
    _assert_same_motion(a, b)
    c = load_motion(out, up="z", scale=1.0)
    _assert_same_motion(a, c)


def test_atomic_write_leaves_nothing_on_failure(tmp_path: Path):
    target = tmp_path / "x.bvh"
    with pytest.raises(RuntimeError):
        with atomic_write(target) as fh:
            fh.write("partial")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------------- malformed

def _bad(tmp_path: Path, text: str) -> str:
    p = tmp_path / "bad.bvh"
    p.write_text(text)
    with pytest.raises(InputError) as ei:
        read_bvh(p)
    msg = str(ei.value)
    assert msg.startswith(str(p) + ": ") and "\n" not in msg
    return msg


def test_malformed_missing_row_value(tmp_path: Path):
    lines = SYNTH.split("\n")
    k = lines.index("-3 91 4  -170 85 3   0 21 0    0 0 0     0 0 0       -20 0 10     95 -30")
    lines[k] = lines[k].rsplit(" ", 1)[0]
    msg = _bad(tmp_path, "\n".join(lines))
    assert f"line {k + 1}: expected 20 values, got 19" in msg


def test_malformed_non_numeric(tmp_path: Path):
    lines = SYNTH.split("\n")
    k = len(lines) - 2
    lines[k] = lines[k].replace("135", "abc")
    msg = _bad(tmp_path, "\n".join(lines))
    assert f"line {k + 1}: non-numeric value 'abc'" in msg


def test_malformed_truncated_motion(tmp_path: Path):
    text = SYNTH.rstrip("\n").rsplit("\n", 1)[0] + "\n"  # drop the last frame
    msg = _bad(tmp_path, text)
    assert "truncated MOTION block" in msg and "Frames: 3" in msg and "2 rows" in msg


def test_malformed_more_rows_than_frames(tmp_path: Path):
    msg = _bad(tmp_path, SYNTH.replace("Frames: 3", "Frames: 2"))
    assert "Frames: 2 but there are 3 rows" in msg
    assert f"line {SYNTH.split(chr(10)).index('MOTION') + 6}" in msg


def test_malformed_missing_hierarchy(tmp_path: Path):
    msg = _bad(tmp_path, SYNTH.replace("HIERARCHY\n", ""))
    assert "line 1: missing HIERARCHY" in msg


def test_malformed_channel_count(tmp_path: Path):
    k = SYNTH.split("\n").index("      CHANNELS 3 Yrotation Xrotation Zrotation")
    msg = _bad(tmp_path, SYNTH.replace("CHANNELS 3 Yrotation Xrotation Zrotation", "CHANNELS 4 Yrotation Xrotation Zrotation"))
    assert f"line {k + 1}: CHANNELS 4 but 3 channel names" in msg


@pytest.mark.parametrize("edit,expect", [
    (lambda s: s.replace("      End Site\n      {\n        OFFSET 0 20 0\n      }\n", "      End Site\n      {\n        OFFSET 0 20 0\n"),
     "unbalanced braces"),
    (lambda s: s.replace("MOTION", "}\nMOTION"), "unbalanced braces"),
    (lambda s: s.split("MOTION")[0], "no MOTION block"),
    (lambda s: s.replace("Frame Time: 0.0333333", "Frame Time: fast"), "Frame Time: non-numeric"),
    (lambda s: s.replace("OFFSET 0 -45 0", "OFFSET 0 -45"), "non-numeric"),
])
def test_malformed_structure(tmp_path: Path, edit, expect):
    msg = _bad(tmp_path, edit(SYNTH))
    assert expect in msg and re.search(r": line \d+: ", msg)


# --------------------------------------------------------------------------------------------- real files

def _real_bvh_files() -> list[Path]:
    if not SHARED_DATA.is_dir():
        return []
    return sorted((SHARED_DATA / "bvh").rglob("*.bvh")) + sorted((SHARED_DATA / "motion-extra").rglob("*.bvh.gz"))


def _rel(p: Path) -> str:
    return "/".join(p.parts[-2:])


REAL = _real_bvh_files()


@pytest.mark.parametrize("path", REAL or [None], ids=[_rel(p) for p in REAL] or ["no-data"])
def test_real_bvh_file(shared_data: Path, path: Path):
    if path is None:
        pytest.skip("no BVH files in the shared data")
    m = read_bvh(path)
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as fh:
        head = fh.read()
    frames = int(re.search(r"Frames:\s*(\d+)", head).group(1))
    ft = float(re.search(r"Frame Time:\s*([\d.eE+-]+)", head).group(1))
    assert m.num_frames == frames and np.isclose(m.fps, 1 / ft)
    pos = m.joint_positions()
    assert np.isfinite(pos).all() and np.isfinite(m.rotations).all()
    # plausible human height in metres: first-frame (T-pose in these files) or median vertical extent
    z = pos[..., 2]
    extent = z.max(1) - z.min(1)
    assert 1.2 <= max(extent[0], np.median(extent)) <= 2.2, (m.meta["unit"], extent[0])
    names = [n.lower() for n in m.skeleton.names]
    head_j = next(i for i, n in enumerate(names) if n.endswith("head"))
    hips_j = next(i for i, n in enumerate(names) if "hip" in n and "joint" not in n)
    assert np.mean(z[:, head_j] > z[:, hips_j]) > 0.8  # +Z is up


def test_real_round_trip(shared_data: Path, tmp_path: Path):
    files = [shared_data / "bvh/cmu/01_01.bvh", shared_data / "bvh/cmu-iclone/002_01.bvh",
             shared_data / "motion-extra/cmu-acrnn-daz/salsa/01.bvh.gz"]
    for f in files:
        if not f.exists():
            continue
        a = read_bvh(f)
        out = tmp_path / ("rt_" + f.name)
        write_bvh(out, a, **source_options(a))
        b = read_bvh(out)
        assert b.meta["unit"] == a.meta["unit"]
        _assert_same_motion(a, b, atol_pos=1e-6, atol_rot=1e-6)


def test_parse_speed_biggest_file(shared_data: Path):
    biggest = max(REAL, key=lambda p: p.stat().st_size)
    t0 = time.perf_counter()
    m = read_bvh(biggest)
    dt = time.perf_counter() - t0
    mb = biggest.stat().st_size / 1e6
    print(f"\n{biggest.name}: {mb:.1f} MB, {m.num_frames} frames in {dt:.3f} s")
    assert dt < 5.0
