"""Camera model, rig YAML validation, preset resolution, candidate rigs, calibration import, 2D marker merging."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from occlu.cameras.calibration import load_anipose_toml, load_calibration, load_easymocap
from occlu.cameras.rig import Camera, RIG_PRESET_DIR, fx_from_fov, list_rig_presets, load_rig, look_at_rotation, resolve_layout, \
    rig_from_dict, save_rig
from occlu.core.errors import InputError
from occlu.analysis.rig_sampling import RigRanges, ring_rig, write_candidate_rigs
from occlu.cameras.triangulation import merge_2d


def base_rig(n=4):
    return ring_rig(n, radius=4.0, heights=(2.5,), target=(0, 0, 1), hfov_deg=60, resolution=(2000, 1000))


def write(tmp_path, data, name="rig.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def test_look_at_axes_and_projection():
    cam = Camera.look_at("c", [4, 0, 2], [0, 0, 1], resolution=(2000, 1000), hfov_deg=60)
    R = cam.R
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    fwd = np.array([-4, 0, -1]) / math.sqrt(17)
    np.testing.assert_allclose(R[2], fwd, atol=1e-12)  # camera z looks at the target
    assert R[1] @ [0, 0, 1] < 0  # image y points down in the world
    np.testing.assert_allclose(cam.position, [4, 0, 2], atol=1e-12)
    uv, z = cam.project(np.array([0.0, 0, 1]))
    np.testing.assert_allclose(uv, [1000, 500], atol=1e-9)
    assert z == pytest.approx(math.sqrt(17))
    assert cam.fx == pytest.approx(1000 / math.tan(math.radians(30)))
    assert cam.hfov_deg == pytest.approx(60)
    # a point to the camera's right (world -Y seen from +X looking at -X... right = z x up) has u > cx
    right = R[0]
    uv2, _ = cam.project(np.array([0.0, 0, 1]) + 0.1 * right)
    assert uv2[0] > 1000


def test_look_at_degenerate():
    with pytest.raises(ValueError, match="zero-length"):
        look_at_rotation([1, 1, 1], [1, 1, 1])
    with pytest.raises(ValueError, match="parallel"):
        look_at_rotation([0, 0, 3], [0, 0, 0], up=[0, 0, 1])


def test_rotation_forms_agree(tmp_path):
    d = base_rig(1)
    cam_la = rig_from_dict(d).cameras[0]
    R = cam_la.R
    for rot in ({"matrix": R.tolist()}, {"rvec": Rotation.from_matrix(R).as_rotvec().tolist()},
                {"quat_xyzw": Rotation.from_matrix(R).as_quat().tolist()},
                {"matrix": R.T.tolist(), "convention": "camera_to_world"}):
        dd = yaml.safe_load(yaml.safe_dump(d))
        c = dd["cameras"][0]
        del c["look_at"], c["up"]
        c["rotation"] = rot
        np.testing.assert_allclose(rig_from_dict(dd).cameras[0].R, R, atol=1e-9)
    dd = yaml.safe_load(yaml.safe_dump(d))
    dd["cameras"][0]["fov_deg"] = None
    dd["cameras"][0]["intrinsics"] = {"fx": cam_la.fx, "cy": 400}
    c = rig_from_dict(dd).cameras[0]
    assert c.fy == pytest.approx(cam_la.fx) and c.cy == 400 and c.cx == 1000


BAD = [
    (lambda d: d["cameras"][3].update(look_at=d["cameras"][3]["position"]), "rig.yaml: cameras[3].look_at: zero-length look direction"),
    (lambda d: d["cameras"][1].pop("position"), "rig.yaml: cameras[1].position: missing field"),
    (lambda d: d["cameras"][0].update(range={"near": -1, "far": 5}), "rig.yaml: cameras[0].range.near: must not be negative, got -1"),
    (lambda d: d["cameras"][0].update(range={"near": 3, "far": 2}), "rig.yaml: cameras[0].range.far: must be greater than near"),
    (lambda d: d["cameras"][2].update(up=[0, 0, 0]), "rig.yaml: cameras[2].up: up vector is parallel"),
    (lambda d: d["cameras"][0].update(resolution=[0, 10]), "rig.yaml: cameras[0].resolution: expected two positive"),
    (lambda d: d["cameras"][0].update(fov_deg={"horizontal": 190}), "rig.yaml: cameras[0].fov_deg.horizontal: must be below 180"),
    (lambda d: d["cameras"][0].update(position=[1, 2]), "rig.yaml: cameras[0].position: expected 3 finite numbers"),
    (lambda d: d["cameras"][0].update(rotation={"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}),
     "rig.yaml: cameras[0]: give either look_at"),
    (lambda d: d["visibility"].update(min_cameras=0), "rig.yaml: visibility.min_cameras: must be positive"),
    (lambda d: d.update(cameras=[]), "rig.yaml: cameras: expected a non-empty list"),
    (lambda d: d.update(obstacles=[{"type": "cone"}]), "rig.yaml: obstacles[0].type: must be box, cylinder or mesh"),
    (lambda d: d.update(obstacles=[{"type": "box", "center": [0, 0, 0], "size": [1, -1, 1]}]),
     "rig.yaml: obstacles[0].size: box sides must be positive"),
    (lambda d: d.update(obstacles=[{"type": "mesh", "file": "nope.obj"}]), "rig.yaml: obstacles[0].file: no such mesh file"),
    (lambda d: d["cameras"][1].update(name="cam01"), "rig.yaml: cameras[1].name: duplicate camera name"),
    (lambda d: d.update(version=2), "rig.yaml: version: unsupported rig version 2"),
]


@pytest.mark.parametrize("mutate,expected", BAD)
def test_bad_rig_yaml_names_file_and_field(tmp_path, monkeypatch, mutate, expected):
    monkeypatch.chdir(tmp_path)
    d = base_rig(4)
    mutate(d)
    write(tmp_path, d)
    with pytest.raises(InputError) as ei:
        load_rig("rig.yaml")
    msg = str(ei.value)
    assert msg.startswith(expected), msg
    assert "\n" not in msg


def test_bad_matrix_and_yaml_syntax(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    d = base_rig(1)
    c = d["cameras"][0]
    del c["look_at"], c["up"]
    c["rotation"] = {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}
    write(tmp_path, d)
    with pytest.raises(InputError, match=r"cameras\[0\].rotation.matrix: not a rotation matrix"):
        load_rig("rig.yaml")
    (tmp_path / "broken.yaml").write_text("cameras: [\n")
    with pytest.raises(InputError, match="invalid YAML"):
        load_rig("broken.yaml")


def test_presets_resolve_by_name_and_local_file_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    names = list_rig_presets()
    for want in ("rig4", "rig6", "rig8", "rig12", "rig16", "floor8", "rig8_table"):
        assert want in names
    assert resolve_layout("rig8") == RIG_PRESET_DIR / "rig8.yaml"
    assert resolve_layout("rig8.yaml") == RIG_PRESET_DIR / "rig8.yaml"
    assert resolve_layout("camera_layouts/rig8.yaml") == RIG_PRESET_DIR / "rig8.yaml"
    write(tmp_path, base_rig(3), "rig8.yaml")
    assert load_rig("rig8.yaml").num_cameras == 3  # the working directory's file wins
    assert load_rig("rig8").num_cameras == 8  # a bare name without such a file is the preset
    with pytest.raises(InputError, match="no such rig file or preset"):
        resolve_layout("rig999")


@pytest.mark.parametrize("name", ["rig4", "rig6", "rig8", "rig12", "rig16", "floor8", "rig8_table"])
def test_presets_see_the_centre(name):
    rig = load_rig(name)
    centre = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.1], [0.0, 0.0, 1.8], [1.5, 1.5, 1.0]])
    seen = np.stack([c.in_view(centre, rig.marker_diameter) for c in rig.cameras], axis=-1)
    assert seen[:3].all(), (name, seen.sum(1))  # the centre column: every camera
    assert seen[3].sum() >= max(rig.num_cameras // 2, rig.min_cameras)  # off-centre: at least half of them
    assert rig.min_cameras == 2
    if name == "rig8_table":
        assert len(rig.obstacles) == 1 and len(rig.obstacles[0].faces) == 12


def test_save_roundtrip(tmp_path):
    rig = load_rig("rig8_table")
    save_rig(rig, tmp_path / "out.yaml", header="copy")
    back = load_rig(tmp_path / "out.yaml")
    for a, b in zip(rig.cameras, back.cameras):
        np.testing.assert_allclose(a.R, b.R, atol=1e-8)
        np.testing.assert_allclose(a.position, b.position, atol=1e-5)
        assert (a.fx, a.width, a.near, a.far) == pytest.approx((b.fx, b.width, b.near, b.far))
    np.testing.assert_allclose(back.obstacles[0].vertices, rig.obstacles[0].vertices)


def test_candidate_rigs_deterministic(tmp_path):
    ranges = RigRanges(count=(5, 9))
    p1 = write_candidate_rigs(tmp_path / "a", 5, np.random.default_rng(7), ranges)
    p2 = write_candidate_rigs(tmp_path / "b", 5, np.random.default_rng(7), ranges)
    assert [p.read_text() for p in p1] == [p.read_text() for p in p2]
    counts = set()
    for p in p1:
        rig = load_rig(p)
        counts.add(rig.num_cameras)
        assert 5 <= rig.num_cameras <= 9
        for c in rig.cameras:
            assert 1.8 <= c.position[2] <= 3.2
            assert 50 - 1e-6 <= c.hfov_deg <= 80 + 1e-6
    assert len(counts) > 1
    p3 = write_candidate_rigs(tmp_path / "c", 5, np.random.default_rng(8), ranges)
    assert [p.read_text() for p in p1] != [p.read_text() for p in p3]


def test_anipose_toml(tmp_path):
    rig8 = load_rig("rig8")
    lines = []
    for i, c in enumerate(rig8.cameras[:3]):
        rv = Rotation.from_matrix(c.R).as_rotvec()
        lines += [f"[cam_{i}]", f'name = "{c.name}"', f"size = [ {c.width}.0, {c.height}.0,]",
                  f"matrix = {c.K.tolist()}", "distortions = [ 0.01, -0.002, 0.0, 0.0,]",
                  f"rotation = {rv.tolist()}", f"translation = {(c.t * 1000).tolist()}", "fisheye = false", ""]
    lines += ["[metadata]", "adjusted = false", "error = 0.5"]
    p = tmp_path / "calib.toml"
    p.write_text("\n".join(lines))
    rig = load_calibration(p, scale=0.001)
    assert rig.num_cameras == 3
    for a, b in zip(rig.cameras, rig8.cameras):
        np.testing.assert_allclose(a.position, b.position, atol=1e-9)
        np.testing.assert_allclose(a.R, b.R, atol=1e-9)
        assert a.fx == pytest.approx(b.fx) and a.width == b.width
        assert a.distortion[0] == pytest.approx(0.01)
    p.write_text("[cam_0]\nname = 'a'\nsize = [10, 10]\n")
    with pytest.raises(InputError, match="cam_0.matrix: missing field"):
        load_anipose_toml(p)


def test_easymocap_yaml(tmp_path):
    rig8 = load_rig("rig8")
    cams = rig8.cameras[:2]

    def mat(a):
        a = np.atleast_2d(a)
        return (f"!!opencv-matrix\n  rows: {a.shape[0]}\n  cols: {a.shape[1]}\n  dt: d\n"
                f"  data: [{', '.join(repr(float(v)) for v in a.ravel())}]")

    intri = ["%YAML:1.0", "---", "names:"] + [f'  - "{c.name}"' for c in cams]
    extri = ["%YAML:1.0", "---", "names:"] + [f'  - "{c.name}"' for c in cams]
    for c in cams:
        intri += [f"K_{c.name}: {mat(c.K)}", f"dist_{c.name}: {mat(np.zeros(5))}"]
        extri += [f"R_{c.name}: {mat(Rotation.from_matrix(c.R).as_rotvec()[:, None])}",
                  f"Rot_{c.name}: {mat(c.R)}", f"T_{c.name}: {mat(c.t[:, None])}"]
    (tmp_path / "intri.yml").write_text("\n".join(intri) + "\n")
    (tmp_path / "extri.yml").write_text("\n".join(extri) + "\n")
    rig = load_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert [c.name for c in rig.cameras] == [c.name for c in cams]
    for a, b in zip(rig.cameras, cams):
        np.testing.assert_allclose(a.position, b.position, atol=1e-9)
        assert (a.width, a.height) == (b.width, b.height)  # 2 * principal point
    assert load_calibration(tmp_path / "extri.yml").num_cameras == 2


def test_merge_2d():
    rig = load_rig("rig8")
    # two markers 3 mm apart merge in every camera at 3 px; a far one stays
    m = np.array([[[0, 0, 1.0], [0.003, 0, 1.0], [0.5, 0.5, 1.0]]])
    f = np.ones((1, 3, 8), bool)
    merged = merge_2d(rig, m, f, 3.0)
    assert not merged[0, :2].any() and merged[0, 2].all()
    assert merge_2d(rig, m, f, 0.1).all()
