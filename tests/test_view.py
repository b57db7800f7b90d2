"""`cmu-occlu view` / `mocap-solve view --html`: the page embeds the right data (body mesh and its skinning, the
per-camera flags of the rays), bad inputs are one line, exit 2 and no file, and (where Debian's chromium is
installed) the page and the live view render in a real headless browser without console errors, with the body mesh
and the selected marker's rays on screen."""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import time
from html.parser import HTMLParser

import numpy as np
import pytest
from click.testing import CliRunner

from cli.occlu_cli import main as occlu_main
from cli.solve_cli import main as solve_main
from occlu.core.marker_names import PRODUCTION53
from occlu.pipeline.generate import GenerateConfig, generate
from occlu.viz.webview import SHIFTED_SHARE, _bytes_per_frame, frame_selection
from test_solve_cli import _capture_points, model_path, skel, write_test_c3d  # noqa: F401  (fixtures)

SMALL = dict(layouts=["rig8"], motions=["builtin:walk"], fps=30, window=40, seed=3)
BACKGROUND = (0x16, 0x18, 0x1D)  # the page's background colour (webview_page.py)
CHROMIUM = next((p for p in ("/usr/bin/chromium", "/usr/bin/chromium-browser") if os.path.exists(p)), None)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "small.h5"
    generate(GenerateConfig(**SMALL), out, quiet=True)
    return out


@pytest.fixture(scope="module")
def solved(tmp_path_factory, model_path):  # noqa: F811
    folder = tmp_path_factory.mktemp("solved")
    pts = _capture_points(t=60)
    gaps = np.random.default_rng(1).random(pts.shape[:2]) < 0.1
    gaps[10:30, 5] = True
    c3d = folder / "take.c3d"
    write_test_c3d(c3d, ["Subject:" + n for n in PRODUCTION53], pts, gaps)
    npz = folder / "take.npz"
    r = CliRunner().invoke(solve_main, [str(c3d), str(folder / "take.bvh"), "--model", model_path, "--npz", str(npz),
                                        "-q"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return c3d, npz


class _Scripts(HTMLParser):
    def __init__(self):
        super().__init__()
        self.scripts, self._in = [], None

    def handle_starttag(self, tag, attrs):
        if tag == "script":
            self._in = dict(attrs)
            self.scripts.append([self._in, ""])

    def handle_endtag(self, tag):
        if tag == "script":
            self._in = None

    def handle_data(self, data):
        if self._in is not None:
            self.scripts[-1][1] += data


def page_data(path) -> dict:
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and "</html>" in text
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)  # nothing fetched from the network
    p = _Scripts()
    p.feed(text)
    data = [body for attrs, body in p.scripts if attrs.get("id") == "scene-data"]
    assert len(data) == 1
    return json.loads(data[0])


def floats(b64: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), dtype="<f4")


def run(main, args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_generated_sequence_page(dataset, tmp_path):
    from occlu.formats.hdf5 import open_dataset

    with open_dataset(dataset) as ds:
        seq = ds.sequence(1)
        m, j = len(ds.marker_names), len(ds.joint_names)
        visible = seq.visible
    out = tmp_path / "v.html"
    r = run(occlu_main, ["view", dataset, "--sequence", seq.name, "--html", out])
    assert r.exit_code == 0, r.output
    assert f"{seq.length} frames, {m} markers" in r.output
    d = page_data(out)
    assert d["frames"] == seq.length and d["markers"] == m and d["joint_count"] == j
    assert d["state_names"] == ["visible", "occluded", "shifted"]
    assert floats(d["positions"]).size == seq.length * m * 3 and floats(d["joints"]).size == seq.length * j * 3
    state = np.frombuffer(base64.b64decode(d["state"]), np.uint8).reshape(seq.length, m)
    np.testing.assert_array_equal(state == 1, ~visible)
    assert len(d["cameras"]) == 8 and len(d["cameras"][0]["corners"]) == 4
    # frame limits
    r = run(occlu_main, ["view", dataset, "--html", tmp_path / "s.html", "--start", 5, "--stride", 3,
                         "--max-frames", 10])
    assert r.exit_code == 0, r.output
    d = page_data(tmp_path / "s.html")
    assert d["frames"] == 10 and d["frame_numbers"] == list(range(5, 35, 3))


def bits(b64: str, shape) -> np.ndarray:
    packed = np.frombuffer(base64.b64decode(b64), np.uint8).reshape(shape[0], shape[1], -1)
    return np.unpackbits(packed, axis=-1, bitorder="little")[..., : shape[2]].astype(bool)


def test_body_mesh_and_camera_flags(dataset, tmp_path):
    """The embedded body is the bank's low-res mesh of the sequence's body with one set of skinning matrices per
    frame; skinned, it wraps the markers; the per-camera flags give the file's camera counts back."""
    from occlu.body.bank import load_body
    from occlu.formats.hdf5 import open_dataset
    from occlu.viz.webview import BodyMesh

    with open_dataset(dataset) as ds:
        seq = ds.sequence(0)
        counts, clean, j = seq.camera_count, seq.markers, len(ds.joint_names)
    out = tmp_path / "v.html"
    assert run(occlu_main, ["view", dataset, "--html", out]).exit_code == 0
    d = page_data(out)
    t, m, c = d["frames"], d["markers"], len(d["cameras"])
    body = d["body"]
    low = load_body(seq.body["name"], lowres=True)
    assert body["name"] == low.name and body["vertex_count"] == 1229 and body["face_count"] == 2454
    assert body["bones"] == j and body["influences"] == low.skin_indices.shape[1]
    faces = np.frombuffer(base64.b64decode(body["faces"]), "<u2").reshape(-1, 3)
    np.testing.assert_array_equal(faces, low.faces)
    mesh = BodyMesh(low.name, floats(body["rest"]).reshape(-1, 3), faces,
                    np.frombuffer(base64.b64decode(body["skin_index"]), np.uint8).reshape(1229, -1),
                    floats(body["skin_weight"]).reshape(1229, -1), floats(body["matrices"]).reshape(t, j, 3, 4))
    for f in (0, t - 1):  # the skinned low-res surface passes within a few cm of every marker (on the full mesh)
        v = mesh.posed(f)
        near = np.linalg.norm(clean[f][:, None] - v[None], axis=-1).min(1)
        assert np.median(near) < 0.03 and near.max() < 0.08, (f, np.median(near), near.max())
    seen, inview = bits(d["camera_seen"], (t, m, c)), bits(d["camera_in_view"], (t, m, c))
    assert (seen <= inview).all()
    assert (seen.sum(-1) == counts).mean() > 0.99 and "matches the file's" in d["rays_note"]
    assert d["min_cameras"] >= 1
    # the true positions of markers drawn elsewhere: exactly the shifted samples, at the clean markers
    state = np.frombuffer(base64.b64decode(d["state"]), np.uint8)
    true_index = np.frombuffer(base64.b64decode(d["true_index"]), "<u4")
    np.testing.assert_array_equal(true_index, np.nonzero(state == 2)[0])
    np.testing.assert_allclose(floats(d["true_positions"]).reshape(-1, 3), clean.reshape(-1, 3)[true_index])
    # --no-mesh leaves the mesh out: ~100 kB once (mesh, weights) and its 3x4 float32 matrices per frame (base64)
    size = {}
    for name, extra in (("full", []), ("short", ["--max-frames", 10]), ("bare", ["--no-mesh"]),
                        ("bare_short", ["--no-mesh", "--max-frames", 10])):
        page = tmp_path / f"{name}.html"
        assert run(occlu_main, ["view", dataset, "--html", page, *extra]).exit_code == 0
        size[name] = page.stat().st_size
    assert page_data(tmp_path / "bare.html")["body"] is None and page_data(tmp_path / "bare.html")["camera_seen"]
    mesh_per_frame = ((size["full"] - size["short"]) - (size["bare"] - size["bare_short"])) / (t - 10)
    assert abs(mesh_per_frame - j * 48 * 4 / 3) < 20, mesh_per_frame
    once = size["short"] - size["bare_short"] - 10 * mesh_per_frame
    assert 80_000 < once < 120_000, once
    per_frame = (size["full"] - size["short"]) / (t - 10)
    assert per_frame <= _bytes_per_frame(m, j, j, c, SHIFTED_SHARE) + 20, per_frame


def test_a_body_outside_the_bank_has_no_mesh_or_rays_and_says_so(dataset, tmp_path, monkeypatch):
    import occlu.viz.webview as webview

    monkeypatch.setattr(webview, "_bank_body", lambda seq: None)  # as for an SMPL body
    scene = webview.dataset_scene(dataset)
    assert scene.body is None and scene.camera_seen is None and scene.cameras
    assert any("not in the bank" in n for n in scene.notes), scene.notes
    d = webview.scene_payload(scene)
    assert d["body"] is None and d["camera_seen"] is None and d["camera_bytes"] == 0


@pytest.mark.parametrize("case", ["physical", "full_occluder"])
def test_camera_flags_of_other_generate_settings(case, tmp_path, monkeypatch):
    """With --sim-params (several rays per marker, the angle to the skin normal; the placement its angle test needs
    is replayed from the sequence's seed) or --occluder full (traced against the full mesh, a chunk of frames at a
    time) the recomputed flags still give the file's camera counts."""
    import occlu.viz.webview as webview
    from occlu.formats.hdf5 import open_dataset
    from occlu.visibility.physical import SimParams
    from occlu.viz.webview import dataset_scene

    out = tmp_path / f"{case}.h5"
    extra = {"sim_params": SimParams.physical().to_dict()} if case == "physical" else {"occluder": "full"}
    monkeypatch.setattr(webview, "FLAG_CHUNK", 7)  # several chunks of the 20 frames
    generate(GenerateConfig(**{**SMALL, "window": 20, **extra}), out, quiet=True)
    scene = dataset_scene(out, mesh=False)
    with open_dataset(out) as ds:
        counts = ds.sequence(0).camera_count
    assert (scene.camera_seen.sum(-1) == counts).mean() > 0.99, scene.rays_note


def test_size_budget_strides_a_long_sequence():
    frames, notes = frame_selection(10_000, bytes_per_frame=1000, max_bytes=1_000_000)
    assert len(frames) <= 1000 and frames[1] - frames[0] == 10 and notes
    frames, notes = frame_selection(100, stride=2, max_frames=5)
    assert list(frames) == [0, 2, 4, 6, 8] and not notes


def test_solution_page(solved, tmp_path):
    c3d, npz = solved
    z = np.load(npz)
    t, m = z["markers"].shape[:2]
    out = tmp_path / "s.html"
    r = run(solve_main, ["view", c3d, "--solution", npz, "--html", out])
    assert r.exit_code == 0, r.output
    d = page_data(out)
    assert d["frames"] == t and d["markers"] == m and d["labels"] == [str(s) for s in z["labels"]]
    assert d["state_names"][0] == "measured" and d["state_names"][-1] == "unfilled"
    state = np.frombuffer(base64.b64decode(d["state"]), np.uint8).reshape(t, m)
    np.testing.assert_array_equal(state == 0, z["measured"])
    filled = [d["state_names"][k] for k in np.unique(state[~z["measured"]])]
    assert set(filled) <= set(str(s) for s in np.unique(z["fill_method"])) | {"unfilled"}
    assert d["joint_count"] == z["joints"].shape[1] and d["joint_parents"] == z["joint_parents"].tolist()
    np.testing.assert_allclose(floats(d["positions"]).reshape(t, m, 3), z["markers"], atol=1e-6)  # Z-up file
    # without a solution: the measured markers only
    r = run(solve_main, ["view", c3d, "--html", tmp_path / "raw.html"])
    assert r.exit_code == 0, r.output
    d = page_data(tmp_path / "raw.html")
    assert d["frames"] == 60 and d["markers"] == 53 and d["joints"] is None


@pytest.mark.parametrize("case", ["missing_file", "unknown_sequence", "bad_stride", "missing_solution",
                                  "wrong_solution", "not_npz"])
def test_bad_input_is_one_line_exit_2_and_no_file(case, dataset, solved, tmp_path):
    c3d, npz = solved
    out = tmp_path / "out.html"
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, markers=np.zeros((7, 2, 3), np.float32), measured=np.ones((7, 2), bool),
             fill_method=np.array([["measured"] * 2] * 7), labels=np.array(["a", "b"]))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    main, args, needle = {
        "missing_file": (occlu_main, ["view", tmp_path / "nope.h5"], "no such dataset file"),
        "unknown_sequence": (occlu_main, ["view", dataset, "--sequence", "nope"], "no sequence named 'nope'"),
        "bad_stride": (occlu_main, ["view", dataset, "--stride", 0], "--stride"),
        "missing_solution": (solve_main, ["view", c3d, "--solution", tmp_path / "nope.npz"], "file not found"),
        "wrong_solution": (solve_main, ["view", c3d, "--solution", wrong], "not the solution of this capture"),
        "not_npz": (solve_main, ["view", c3d, "--solution", tmp_path / "junk.npz"], "not a readable npz"),
    }[case]
    r = run(main, [*args, "--html", out])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], r.output
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".out.html")]


def test_existing_output_needs_force(dataset, tmp_path):
    out = tmp_path / "v.html"
    out.write_text("mine")
    r = run(occlu_main, ["view", dataset, "--html", out])
    assert r.exit_code == 2 and out.read_text() == "mine"
    assert run(occlu_main, ["view", dataset, "--html", out, "--force"]).exit_code == 0


def browser_dom(html, size=(800, 600), fragment="") -> dict:
    """The ``<body>`` attributes after the page's script ran (chromium --dump-dom): what the viewer drew."""
    profile = html.parent / (html.stem + "-dom-profile")
    cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", f"--user-data-dir={profile}",
           f"--window-size={size[0]},{size[1]}", "--dump-dom", html.resolve().as_uri() + fragment]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    tag = re.search(r"<body([^>]*)>", p.stdout)
    assert tag, p.stderr[-2000:]
    return {k: v for k, v in re.findall(r'data-([a-z]+)="([^"]*)"', tag.group(1))}


def mesh_pixels(img) -> int:
    """Pixels in the body mesh's blue-grey (rgb(150, 158, 182), shaded; not the grid, a frustum or a marker, though
    the anti-aliased edges of text and frustum lines give a few)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((b - r >= 20) & (b - r <= 34) & (r >= 70) & (g > r) & (g < b)).sum())


def ray_pixels(img) -> int:
    """Pixels in the colour of a seeing camera's ray (#ffe066)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((r > 220) & (g > 190) & (b < 160) & (b > 50)).sum())


def live_ray_pixels(img) -> int:
    """Pixels in the colour of a seeing camera's ray in the live view (235, 175, 0)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((r > 200) & (g > 140) & (g < 215) & (b < 90)).sum())


def load_png(png) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(png).convert("RGB")).astype(int)


def browser_screenshot(html, png, size=(800, 600), fragment=""):
    """Render ``html`` in headless chromium; returns the console messages it logged."""
    profile = png.parent / (png.stem + "-profile")
    cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", f"--user-data-dir={profile}",
           "--enable-logging=stderr", "--v=0", f"--window-size={size[0]},{size[1]}", f"--screenshot={png}",
           html.resolve().as_uri() + fragment]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    assert png.exists(), p.stderr[-2000:]
    return [ln for ln in p.stderr.splitlines() if ":CONSOLE" in ln]


def not_blank(png, size):
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert img.shape[:2] == (size[1], size[0])
    scene = img[: size[1] - 80]  # the canvas, above the time bar
    differs = (np.abs(scene - np.array(BACKGROUND)).sum(-1) > 40).mean()
    green = (np.abs(scene - np.array([0x3C, 0xCF, 0x6E])).sum(-1) < 40).sum()  # visible / measured markers
    return differs, green


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian: apt-get install chromium); "
                                             "the browser test needs the system browser, it downloads none")
def test_pages_render_in_headless_chromium(dataset, solved, tmp_path):
    c3d, npz = solved
    pages = {"gen": (occlu_main, ["view", dataset]), "sol": (solve_main, ["view", c3d, "--solution", npz]),
             "bare": (occlu_main, ["view", dataset, "--no-mesh"])}
    for name, (main, args) in pages.items():
        html, png = tmp_path / f"{name}.html", tmp_path / f"{name}.png"
        assert run(main, [*args, "--html", html]).exit_code == 0
        console = browser_screenshot(html, png, fragment="#frame=3&select=" + page_data(html)["labels"][5])
        assert any("viewer ready" in ln for ln in console), console
        errors = [ln for ln in console if "Uncaught" in ln or "Error" in ln]
        assert not errors, errors
        differs, green = not_blank(png, (800, 600))
        assert differs > 0.01 and green > 20, (name, differs, green)


def rays_case(dataset):
    """A (frame, label) of the first sequence whose marker two or more cameras see and one is blocked from."""
    from occlu.viz.webview import dataset_scene

    sc = dataset_scene(dataset, mesh=False)
    seen, blocked = sc.camera_seen.sum(-1), (sc.camera_in_view & ~sc.camera_seen).sum(-1)
    t, m = np.argwhere((seen >= 2) & (blocked >= 1) & (sc.state == 0))[len(sc.labels) // 2]
    return int(t), sc.labels[m], int(seen[t, m]), int(blocked[t, m])


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian: apt-get install chromium); "
                                             "the browser test needs the system browser, it downloads none")
def test_body_mesh_and_rays_are_drawn_in_headless_chromium(dataset, tmp_path):
    """The page skins and draws the body (triangle count on the page, its colour on screen, gone with mesh=0) and
    the selected marker's rays (one per seeing camera, dashed for the blocked ones; gone with rays=0)."""
    frame, label, n_seen, n_blocked = rays_case(dataset)
    html = tmp_path / "g.html"
    assert run(occlu_main, ["view", dataset, "--html", html]).exit_code == 0
    base = f"#frame={frame}&select={label}"
    dom = browser_dom(html, fragment=base)
    assert int(dom["triangles"]) > 800 and int(dom["drawn"]) > 40, dom  # about half the 2,454 face the eye
    assert (int(dom["rays"]), int(dom["blocked"]), int(dom["frame"])) == (n_seen, n_blocked, frame), dom
    m = page_data(html)["labels"].index(label)
    from occlu.viz.webview import dataset_scene

    sc = dataset_scene(dataset, mesh=False)
    gap = (sc.state[:, m] != 0) | ~np.isfinite(sc.positions[:, m]).all(1)
    starts = np.nonzero(gap & ~np.r_[False, gap[:-1]])[0]
    if len(starts) >= 2:  # gap=N: the start of the selected marker's N-th gap
        assert int(browser_dom(html, fragment=f"#select={label}&gap=2")["frame"]) == starts[1]
    off = browser_dom(html, fragment=base + "&mesh=0&rays=0")
    assert (off["triangles"], off["rays"], off["blocked"]) == ("0", "0", "0"), off
    shots = {}
    for name, frag in (("on", base), ("off", base + "&mesh=0&rays=0")):
        png = tmp_path / f"{name}.png"
        console = browser_screenshot(html, png, fragment=frag)
        assert not [ln for ln in console if "Uncaught" in ln or "Error" in ln], console
        shots[name] = load_png(png)[: 600 - 80]
    assert mesh_pixels(shots["on"]) > 1500 and mesh_pixels(shots["off"]) < mesh_pixels(shots["on"]) / 8, \
        (mesh_pixels(shots["on"]), mesh_pixels(shots["off"]))
    assert ray_pixels(shots["on"]) > 150 and ray_pixels(shots["off"]) < 10, \
        (ray_pixels(shots["on"]), ray_pixels(shots["off"]))


def test_neither_html_nor_serve_is_an_error(dataset):
    r = run(occlu_main, ["view", dataset])
    assert r.exit_code == 2 and "--serve" in r.output


def test_serve_without_viser_says_how_to_install(dataset, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "viser", None)  # import viser -> ImportError
    r = run(occlu_main, ["view", dataset, "--serve", "--html", tmp_path / "v.html"])
    assert r.exit_code == 2 and "cmu-occlu[view]" in r.output and not (tmp_path / "v.html").exists()


def test_live_view_builds_and_steps(dataset, solved):
    pytest.importorskip("viser", reason="the live view's optional dependency (pip install 'cmu-occlu[view]')")
    import socket

    from occlu.viz.webview import capture_scene, dataset_scene
    from occlu.viz.webview_serve import build_live_view

    for scene in (dataset_scene(dataset), capture_scene(*solved)):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        view = build_live_view(scene, "127.0.0.1", port)
        try:
            view.marker.value = scene.labels[3]
            view.show(5)
            view.step()
            assert view.frame == 6 and view.server.get_port() == port
            x = scene.positions[6, 3].astype(float)
            eye = x + np.array([3.0, -2.0, 0.5])
            assert view.pick(eye, x - eye) == 3 and view.pick(eye, eye - x) == -1  # a click's ray selects
            gap = (scene.state[:, 3] != 0) | ~np.isfinite(scene.positions[:, 3]).all(1)
            starts = np.nonzero(gap & ~np.r_[False, gap[:-1]])[0]
            assert [a for a, _ in view.gap_runs(3)] == starts.tolist()
            if len(starts):  # the gap buttons step through them
                view.show(0)
                view.jump_gap(1)
                assert view.frame == (starts[0] if starts[0] > 0 else (starts[1] if len(starts) > 1 else 0))
                view.show(scene.num_frames - 1)
                view.jump_gap(-1)
                assert view.frame == starts[starts < scene.num_frames - 1][-1]
                assert "gap" in view.info.content
            view.slider.value = 6  # the slider's own update callbacks (run in viser's threads) then draw frame 6 too
            time.sleep(0.3)  # and have run before the frame is drawn here
            view.show(6)
            lo, hi = view.trail_range(6)
            assert lo == 0 and hi == min(scene.num_frames, 7 + int(round(2 * scene.fps)))
            view.trail.value = 0
            assert view.trail_range(6) == (0, scene.num_frames)
            if scene.body is not None:  # generated data: the mesh and the rays of the cameras that see it
                assert view.body_handle is not None and view.body_handle.vertices.shape == (1229, 3)
                np.testing.assert_allclose(view.body_handle.vertices, scene.body.posed(6))
                assert view._ray_counts == (int(scene.camera_seen[6, 3].sum()),
                                            int((scene.camera_in_view[6, 3] & ~scene.camera_seen[6, 3]).sum()))
                assert "seen by" in view.info.content
            else:
                assert view.body_handle is None and view._ray_counts == (0, 0)
        finally:
            view.server.stop()


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian: apt-get install chromium)")
def test_live_view_renders_in_headless_chromium(dataset, tmp_path):
    """viser's own client in the browser (WebGL in software: SwiftShader), the body mesh and rays on screen."""
    pytest.importorskip("viser", reason="the live view's optional dependency (pip install 'cmu-occlu[view]')")
    import socket

    from occlu.viz.webview import dataset_scene
    from occlu.viz.webview_serve import build_live_view

    frame, label, n_seen, _ = rays_case(dataset)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    view = build_live_view(dataset_scene(dataset), "127.0.0.1", port)
    seen = []
    try:
        view.marker.value = label
        view.slider.value = frame
        view.show(frame)
        # the client draws what arrives over its websocket; chromium's virtual time can run ahead of a loaded
        # machine, so a second look with a longer budget before calling it a failure
        for attempt, budget in enumerate((8000, 20000)):
            png = tmp_path / f"live{attempt}.png"
            cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                   "--no-first-run", f"--user-data-dir={tmp_path / f'live-profile{attempt}'}",
                   "--window-size=1000,700", f"--virtual-time-budget={budget}", f"--screenshot={png}",
                   f"http://127.0.0.1:{port}/"]
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=150)
            assert png.exists(), p.stderr[-2000:]
            img = load_png(png)
            seen.append((budget, mesh_pixels(img), live_ray_pixels(img)))
            if mesh_pixels(img) > 800 and live_ray_pixels(img) > 150 * min(n_seen, 2):
                break
    finally:
        view.server.stop()
    assert seen[-1][1] > 800 and seen[-1][2] > 150 * min(n_seen, 2), seen


def test_hostile_labels_stay_inside_the_data(tmp_path):
    from occlu.viz.webview import ViewScene, write_html

    evil = "</script><script>alert(1)</script><!--"
    scene = ViewScene(title=evil, subtitle="s", fps=60.0, frame_numbers=np.arange(2), labels=[evil, "b"],
                      positions=np.zeros((2, 2, 3), np.float32), state=np.zeros((2, 2), np.uint8),
                      state_names=["measured"], state_colors=["#00ff00"])
    out = write_html(scene, tmp_path / "e.html")
    text = out.read_text()
    assert "<script>alert(1)" not in text and text.count("<script") == 2
    assert page_data(out)["labels"][0] == evil
