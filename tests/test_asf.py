"""ASF/AMC reader, ASF discovery, load_motion dispatch, and every real AMC file in the shared data."""
from __future__ import annotations

import gzip
import os
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlu.core.errors import InputError
from occlu.formats.asf import read_amc, read_asf
from occlu.formats.bvh import Y_UP_TO_Z_UP, read_bvh, write_bvh
from occlu.formats.asf import find_asf
from occlu.formats import load_motion

SHARED_DATA = Path(os.environ.get("OCCLU_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))

ASF = """# test skeleton
:version 1.10
:name TEST
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name lfemur
     direction 0.34202 -0.939693 0
     length 7.0
     axis 0 0 20  XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name ltibia
     direction 0 -1 0
     length 7.5
     axis 10 -30 20   XYZ
    dof rx rz
    limits (-10.0 170.0)
           (-20.0 20.0)
  end
  begin
     id 3
     name lowerback
     direction 0 1 0
     length 2.0
     axis 0 0 0   XYZ
    dof ry
    limits (-30 30)
  end
  begin
     id 4
     name head
     direction 0 1 0.1
     length 3.0
     axis 0 0 0   XYZ
  end
:hierarchy
  begin
    root lfemur lowerback
    lfemur ltibia
    lowerback head
  end
"""

AMC = """# comment line
:FULLY-SPECIFIED
:DEGREES
1
root 1 17 -2 10 20 30
lfemur -20 5 10
ltibia 45 -5
lowerback 12
2
root 1.5 17.2 -2.5 -10 0 90
lfemur 30 -15 0
ltibia 0 10
lowerback -25
"""

U = 0.0254 / 0.45


def _expected(vals: list[list[float]]) -> dict[str, np.ndarray]:
    """Acclaim FK written out by hand in the file frame: R_b = R_parent C M C^-1, tip = start + R_b dir len."""
    def E(order, ang):
        return Rotation.from_euler(order, ang, degrees=True).as_matrix()
    out = {}
    c_f, c_t = E("xyz", [0, 0, 20]), E("xyz", [10, -30, 20])
    d_f = np.array([0.34202, -0.939693, 0]); d_f /= np.linalg.norm(d_f)
    d_h = np.array([0, 1, 0.1]); d_h /= np.linalg.norm(d_h)
    for r in vals:
        root_p, root_r = np.array(r[0:3]), E("xyz", r[3:6])
        r_f = root_r @ c_f @ E("xyz", r[6:9]) @ c_f.T
        r_t = r_f @ c_t @ E("xz", r[9:11]) @ c_t.T
        r_b = root_r @ E("y", r[11])
        knee = root_p + r_f @ d_f * 7.0
        ankle = knee + r_t @ np.array([0, -1.0, 0]) * 7.5
        neck = root_p + r_b @ np.array([0, 1.0, 0]) * 2.0
        head_tip = neck + r_b @ d_h * 3.0  # head has no dof: it turns with lowerback
        for k, v in dict(root=root_p, lfemur=root_p, ltibia=knee, lowerback=root_p, head=neck,
                         ankle=ankle, head_tip=head_tip).items():
            out.setdefault(k, []).append(v)
    return {k: np.array(v) for k, v in out.items()}


@pytest.fixture()
def pair(tmp_path: Path) -> tuple[Path, Path]:
    asf = tmp_path / "test.asf"
    asf.write_text(ASF)
    amc = tmp_path / "test_01.amc.gz"
    with gzip.open(amc, "wt") as fh:
        fh.write(AMC)
    return asf, amc


def test_asf_parse(pair):
    a = read_asf(pair[0])
    assert a.joint_names == ["root", "lfemur", "ltibia", "lowerback", "head"]
    assert a.parents == [-1, 0, 1, 0, 3]
    assert a.length_unit == 0.45 and a.degrees
    assert a.bones[0].limits == [(-160.0, 20.0), (-70.0, 70.0), (-60.0, 70.0)]
    assert a.bones[1].dofs == ["rx", "rz"] and a.bones[3].dofs == []
    sk = a.skeleton()
    assert set(sk.end_sites) == {2, 4}  # leaves: ltibia and head
    np.testing.assert_allclose(sk.offsets[2], (a.bones[0].direction * 7.0) @ Y_UP_TO_Z_UP.T * U)


def test_amc_matches_hand_written_acclaim_fk(pair):
    m = read_amc(pair[1], pair[0])
    assert m.num_frames == 2 and m.fps == 120.0 and m.meta["fps_assumed"]
    vals = [[1, 17, -2, 10, 20, 30, -20, 5, 10, 45, -5, 12],
            [1.5, 17.2, -2.5, -10, 0, 90, 30, -15, 0, 0, 10, -25]]
    exp = _expected(vals)
    pos = m.joint_positions()
    for j, name in enumerate(m.skeleton.names):
        np.testing.assert_allclose(pos[:, j], exp[name] @ Y_UP_TO_Z_UP.T * U, atol=1e-12, err_msg=name)
    g = m.global_transforms()
    for j, key in ((2, "ankle"), (4, "head_tip")):
        tip = np.einsum("tij,j->ti", g[:, j, :3, :3], m.skeleton.end_sites[j]) + g[:, j, :3, 3]
        np.testing.assert_allclose(tip, exp[key] @ Y_UP_TO_Z_UP.T * U, atol=1e-12)


def test_amc_radians_and_fps(pair, tmp_path: Path):
    rad = re.sub(r"(?m)^(\w+) (.*)$", lambda mo: mo.group(1) + " " + " ".join(
        (v if (mo.group(1) == "root" and i < 3) else repr(float(np.deg2rad(float(v)))))
        for i, v in enumerate(mo.group(2).split())), AMC.replace(":DEGREES", ":RADIANS"))
    p = tmp_path / "rad.amc"
    p.write_text(rad)
    a = read_amc(pair[1], pair[0])
    b = read_amc(p, pair[0], fps=60)
    assert b.fps == 60
    np.testing.assert_allclose(a.joint_positions(), b.joint_positions(), atol=1e-12)


def test_amc_to_bvh_round_trip(pair, tmp_path: Path):
    a = read_amc(pair[1], pair[0])
    out = tmp_path / "from_amc.bvh"
    write_bvh(out, a, scale=a.meta["scale"])
    b = read_bvh(out)
    assert np.isclose(b.meta["scale"], U)
    np.testing.assert_allclose(a.joint_positions(), b.joint_positions(), atol=1e-6)


@pytest.mark.parametrize("edit,expect", [
    (lambda s: s.replace("ltibia 45 -5\n", "ltibia 45\n"), "ltibia: expected 2 values, got 1"),
    (lambda s: s.replace("lfemur 30 -15 0", "lfemur 30 x 0"), "non-numeric value 'x'"),
    (lambda s: s.replace("lowerback 12", "spine 12"), "bone 'spine' is not in the ASF"),
    (lambda s: s.replace("lowerback -25\n", ""), "bone lines"),
    (lambda s: s.replace("1\nroot", "root"), "expected a frame number"),
])
def test_malformed_amc(pair, tmp_path: Path, edit, expect):
    p = tmp_path / "bad.amc"
    p.write_text(edit(AMC))
    with pytest.raises(InputError) as ei:
        read_amc(p, pair[0])
    msg = str(ei.value)
    assert msg.startswith(str(p) + ": ") and expect in msg, msg


@pytest.mark.parametrize("edit,expect", [
    (lambda s: s.replace("    lowerback head\n", "    lowerback skull\n"), "unknown bone 'skull'"),
    (lambda s: s.replace("     length 7.5\n", "     length seven\n"), "non-numeric"),
    (lambda s: s.replace("dof rx rz", "dof rx l"), "dof 'l' not supported"),
    (lambda s: s.split(":hierarchy")[0], "missing :hierarchy"),
    (lambda s: s.replace("    root lfemur lowerback\n", "    root lfemur\n"), "not connected to root"),
])
def test_malformed_asf(tmp_path: Path, edit, expect):
    p = tmp_path / "bad.asf"
    p.write_text(edit(ASF))
    with pytest.raises(InputError) as ei:
        read_asf(p)
    assert str(ei.value).startswith(str(p) + ": ") and expect in str(ei.value), str(ei.value)


def test_find_asf_rules(tmp_path: Path):
    for n in ("HDM_mm.asf", "HDM_m.asf", "other.asf", "charleston.asf"):
        (tmp_path / n).write_text(ASF)
    (tmp_path / "HDM_mm_kick_001_120.amc.gz").write_bytes(b"")
    (tmp_path / "other.amc").write_text(AMC)
    assert find_asf(tmp_path / "HDM_mm_kick_001_120.amc.gz").name == "HDM_mm.asf"  # longest prefix
    assert find_asf(tmp_path / "other.amc").name == "other.asf"  # same stem
    (tmp_path / "charleston1.amc").write_text(AMC)
    assert find_asf(tmp_path / "charleston1.amc").name == "charleston.asf"
    (tmp_path / "rory.ASF").write_text(ASF)
    (tmp_path / "x.amc").write_text("#!OML:ASF F:\\VICON\\rory.ASF\n:DEGREES\n" + AMC)
    assert find_asf(tmp_path / "x.amc").name == "rory.ASF"  # named in the AMC header
    (tmp_path / "y.amc").write_text(AMC)
    with pytest.raises(InputError, match="pass asf="):
        find_asf(tmp_path / "y.amc")
    single = tmp_path / "single"
    single.mkdir()
    (single / "skel.asf").write_text(ASF)
    (single / "take.amc").write_text(AMC)
    assert find_asf(single / "take.amc").name == "skel.asf"  # the only ASF in the folder


def test_load_motion_dispatch(pair, tmp_path: Path):
    m = load_motion(pair[1])  # .amc.gz, ASF found by prefix "test"
    assert m.skeleton.names[0] == "root" and m.num_frames == 2
    m2 = load_motion(pair[1], asf=pair[0], fps=30)
    assert m2.fps == 30
    with pytest.raises(InputError, match="unknown motion file type"):
        load_motion(tmp_path / "x.fbx")
    with pytest.raises(InputError, match="file not found"):
        load_motion(tmp_path / "missing.bvh")


def test_load_motion_npz_is_lazy(tmp_path: Path):
    p = tmp_path / "x.npz"
    np.savez(p, foo=np.zeros(3))
    try:
        import occlu.formats.amass  # noqa: F401
    except ModuleNotFoundError:
        with pytest.raises(InputError, match="AMASS"):
            load_motion(p)
    else:
        with pytest.raises(Exception):  # a colleague's reader: a bogus npz must not load silently
            load_motion(p)


# --------------------------------------------------------------------------------------------- real files

def _real_amc() -> list[Path]:
    if not SHARED_DATA.is_dir():
        return []
    return sorted((SHARED_DATA / "motion-extra").rglob("*.amc.gz"))


REAL = _real_amc()


@pytest.mark.parametrize("path", REAL or [None], ids=["/".join(p.parts[-2:]) for p in REAL] or ["no-data"])
def test_real_amc_file(shared_data: Path, path: Path):
    if path is None:
        pytest.skip("no AMC files in the shared data")
    m = load_motion(path)
    with gzip.open(path, "rt", encoding="latin-1") as fh:
        n_frames = sum(1 for line in fh if line.strip().isdigit())
    assert m.num_frames == n_frames and m.fps == 120.0
    assert m.skeleton.names[:3] == ["root", "lhipjoint", "lfemur"]
    pos = m.joint_positions()
    assert np.isfinite(pos).all()
    z = pos[..., 2]
    extent = z.max(1) - z.min(1)
    assert 1.2 <= max(extent[0], np.median(extent)) <= 2.2
    head, root = m.skeleton.index("head"), 0
    # +Z is up: every take starts standing; lie-down / deposit-on-floor clips keep the head low for long spans
    assert z[0, head] > z[0, root] + 0.3 and np.mean(z[:, head] > z[:, root]) > 0.4
    assert np.median(z.min(1)) > -0.2  # feet near the floor, not a sign flip
