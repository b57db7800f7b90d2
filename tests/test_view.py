"""`cmu-occlu view` / `mocap-solve view --html`: the page embeds the right data, bad inputs are one line, exit 2 and
no file, and (where Debian's chromium is installed) the page renders in a real headless browser without console
errors."""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest
from click.testing import CliRunner

from cli.occlu_cli import main as occlu_main
from cli.solve_cli import main as solve_main
from occlu.core.marker_names import PRODUCTION53
from occlu.pipeline.generate import GenerateConfig, generate
from occlu.viz.webview import frame_selection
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
    pages = {"gen": (occlu_main, ["view", dataset]), "sol": (solve_main, ["view", c3d, "--solution", npz])}
    for name, (main, args) in pages.items():
        html, png = tmp_path / f"{name}.html", tmp_path / f"{name}.png"
        assert run(main, [*args, "--html", html]).exit_code == 0
        console = browser_screenshot(html, png, fragment="#frame=3&select=" + page_data(html)["labels"][5])
        assert any("viewer ready" in ln for ln in console), console
        errors = [ln for ln in console if "Uncaught" in ln or "Error" in ln]
        assert not errors, errors
        differs, green = not_blank(png, (800, 600))
        assert differs > 0.01 and green > 20, (name, differs, green)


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
        finally:
            view.server.stop()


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
