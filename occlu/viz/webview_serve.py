"""The live view (``--serve``): the same :class:`occlu.viz.webview.ViewScene` served by viser (an optional
dependency: ``pip install 'cmu-occlu[view]'``), which ships its own three.js client and needs no network. A frame
slider, play, a marker list that selects one marker (its label, its trajectory coloured by state through its gaps,
and for generated data the rays of the cameras that see it, the in-view-but-blocked ones dim), a click in the scene
selects the marker nearest the clicked ray (viser reports clicks, not hovering), checkboxes for labels / body mesh /
skeleton / cameras / rays; markers coloured as in the HTML page. The body mesh (generated data) is skinned here,
one frame at a time, from the scene's skinning matrices, and its vertices sent to the client.

:func:`build_live_view` makes the server and returns a :class:`LiveView`; :func:`serve` blocks until Ctrl-C.
No click here.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from occlu.core.errors import InputError

MARKER_SIZE = 0.022  # metres
BODY_COLOR = (150, 158, 182)
RAY_SEEN = (235, 175, 0)  # darker than the page's #ffe066: viser's background is white
RAY_BLOCKED = (150, 70, 95)
PICK_RADIUS = 0.05  # metres: how close to the clicked ray a marker must be to be picked


def _rgb(hex_colors) -> np.ndarray:
    return np.array([[int(h[i:i + 2], 16) for i in (1, 3, 5)] for h in hex_colors], dtype=np.uint8)


def import_viser():
    """viser, or an InputError saying how to install it."""
    try:
        import viser
    except ImportError:
        raise InputError(None, "--serve", "the live view needs viser: pip install 'cmu-occlu[view]' "
                                          "(or write a static page with --html)") from None
    return viser


class LiveView:
    """A viser server showing one scene; :meth:`show` draws a frame."""

    def __init__(self, server, scene):
        self.server, self.scene = server, scene
        self.colors = _rgb(scene.state_colors)
        self.frame = 0
        gui = server.gui
        gui.add_markdown(f"**{scene.title}**  \n{scene.subtitle}")
        self.slider = gui.add_slider("frame", 0, max(0, scene.num_frames - 1), 1, 0)
        self.play = gui.add_checkbox("play", False)
        self.marker = gui.add_dropdown("marker", ["(none)", *scene.labels], initial_value="(none)")
        self.info = gui.add_markdown("click a marker, or pick it in the list")
        self.prev_gap = gui.add_button("◀ previous gap")
        self.next_gap = gui.add_button("next gap ▶")
        self.prev_gap.on_click(lambda _event: self.jump_gap(-1))
        self.next_gap.on_click(lambda _event: self.jump_gap(1))
        self.labels = gui.add_checkbox("all labels", False)
        self.trail = gui.add_number("trail ± s (0: all)", 2.0, min=0.0, step=0.5)
        has_body, has_rays = scene.body is not None, scene.camera_seen is not None
        self.mesh = gui.add_checkbox("body mesh", has_body, visible=has_body)
        self.skeleton = gui.add_checkbox("skeleton", scene.joints is not None, visible=scene.joints is not None)
        self.cams = gui.add_checkbox("cameras", bool(scene.cameras), visible=bool(scene.cameras))
        self.rays = gui.add_checkbox("camera rays", has_rays, visible=has_rays)
        gui.add_markdown("  \n".join(f"<span style='color:{c}'>●</span> {n}"
                                     for n, c in zip(scene.state_names, scene.state_colors)))
        server.scene.set_up_direction("+z")
        server.scene.add_grid("/floor", 10.0, 10.0, cell_size=0.5, section_size=1.0)
        self._frame_camera()
        self.body_handle = None
        if has_body:
            self.body_handle = server.scene.add_mesh_simple("/body", scene.body.posed(0),
                                                            np.asarray(scene.body.faces, np.uint32),
                                                            color=BODY_COLOR, side="front")
        self._ray_counts = (0, 0)
        self.label_handles = [server.scene.add_label(f"/labels/{m}", name, position=(0.0, 0.0, 0.0), visible=False)
                              for m, name in enumerate(scene.labels)]
        server.scene.on_click()(self._on_click)
        if scene.cameras:
            seg = []
            for c in scene.cameras:
                corners = np.asarray(c["corners"])
                for k in range(4):
                    seg += [[c["centre"], corners[k]], [corners[k], corners[(k + 1) % 4]]]
            self.cam_lines = server.scene.add_line_segments("/cameras", np.asarray(seg, np.float32),
                                                            (120, 135, 170), thickness=2.0,
                                                            thickness_units="screen")
            for c in scene.cameras:
                server.scene.add_label(f"/camera_names/{c['name']}", c["name"], position=tuple(c["centre"]))
        for handle in (self.slider, self.marker, self.labels, self.skeleton, self.cams, self.mesh, self.rays,
                       self.trail):
            handle.on_update(lambda _event: self.show(int(self.slider.value)))
        self.show(0)

    def _frame_camera(self) -> None:
        """Start the browser's camera looking at the markers from the front-left, above the floor."""
        pos = self.scene.positions.reshape(-1, 3)
        pos = pos[np.isfinite(pos).all(1)]
        centre = np.median(pos, 0) if len(pos) else np.array([0.0, 0.0, 1.0])
        ini = self.server.initial_camera
        ini.look_at = tuple(float(v) for v in centre)
        ini.position = tuple(float(v) for v in centre + np.array([2.6, -3.4, 1.2]))
        ini.up = (0.0, 0.0, 1.0)

    def pick(self, origin, direction) -> int:
        """The marker of the shown frame nearest the ray ``origin + s * direction`` (within
        :data:`PICK_RADIUS`), or -1."""
        o, d = np.asarray(origin, np.float64), np.asarray(direction, np.float64)
        d = d / (np.linalg.norm(d) or 1.0)
        pos = self.scene.positions[self.frame].astype(np.float64)
        rel = pos - o
        along = rel @ d
        dist = np.linalg.norm(rel - along[:, None] * d, axis=1)
        dist[~np.isfinite(dist) | (along <= 0)] = np.inf
        best = int(np.argmin(dist)) if len(dist) else -1
        return best if best >= 0 and dist[best] <= PICK_RADIUS else -1

    def _on_click(self, event) -> None:
        m = self.pick(event.ray_origin, event.ray_direction)
        if m >= 0:
            self.marker.value = self.scene.labels[m]
            self.show(self.frame)

    def gap_runs(self, m: int) -> list[tuple[int, int]]:
        """(first, last) embedded frames of each run of marker ``m``'s samples not in state 0 (or missing)."""
        sc = self.scene
        gap = (sc.state[:, m] != 0) | ~np.isfinite(sc.positions[:, m]).all(1)
        edges = np.diff(np.r_[0, gap.astype(np.int8), 0])
        return list(zip(np.nonzero(edges == 1)[0].tolist(), (np.nonzero(edges == -1)[0] - 1).tolist()))

    def jump_gap(self, direction: int) -> None:
        """To the start of the selected marker's next (``direction`` > 0) or previous gap."""
        sc = self.scene
        if self.marker.value not in sc.labels:
            return
        starts = [a for a, _ in self.gap_runs(sc.labels.index(self.marker.value))]
        later = [a for a in starts if a > self.frame]
        earlier = [a for a in starts if a < self.frame]
        to = (later[0] if later else None) if direction > 0 else (earlier[-1] if earlier else None)
        if to is not None:
            self.slider.value = to
            self.show(to)

    def describe(self, m: int) -> str:
        """The selected marker in words: state, its gaps, and (generated data) which cameras see it now."""
        sc, t = self.scene, self.frame
        txt = f"**{sc.labels[m]}** · {sc.state_names[sc.state[t, m]]}"
        runs = self.gap_runs(m)
        inside = [i for i, (a, b) in enumerate(runs) if a <= t <= b]
        if inside:
            a, b = runs[inside[0]]
            txt += (f" · gap {inside[0] + 1} of {len(runs)}: frames {int(sc.frame_numbers[a])}–"
                    f"{int(sc.frame_numbers[b])}")
        else:
            txt += f" · {len(runs)} gap{'s' if len(runs) != 1 else ''}"
        if sc.camera_count is not None:
            txt += f" · seen by {int(sc.camera_count[t, m])} of {len(sc.cameras)} cameras"
            if sc.min_cameras:
                txt += f" ({sc.min_cameras} needed)"
        if sc.camera_seen is not None:
            names = [c["name"] for c in sc.cameras]
            seen = [n for n, f in zip(names, sc.camera_seen[t, m]) if f]
            blocked = [n for n, f, v in zip(names, sc.camera_seen[t, m], sc.camera_in_view[t, m]) if v and not f]
            if seen:
                txt += ": " + ", ".join(seen)
            if blocked:
                txt += "  \nin view but blocked: " + ", ".join(blocked)
        return txt

    def show(self, frame: int) -> None:
        """Draw frame ``frame`` (an index among the scene's frames)."""
        sc, api = self.scene, self.server.scene
        t = max(0, min(sc.num_frames - 1, int(frame)))
        self.frame = t
        pos, state = sc.positions[t], sc.state[t]
        ok = np.isfinite(pos).all(1)
        api.add_point_cloud("/markers", pos[ok].astype(np.float32), self.colors[state[ok]], point_size=MARKER_SIZE,
                            point_shape="circle")
        if sc.joints is not None:
            par = np.asarray(sc.joint_parents)
            child = np.nonzero(par >= 0)[0]
            seg = np.stack([sc.joints[t][child], sc.joints[t][par[child]]], 1)
            seg = seg[np.isfinite(seg).all((1, 2))]
            api.add_line_segments("/skeleton", seg.astype(np.float32), (50, 50, 50), thickness=3.0,
                                  thickness_units="screen", visible=bool(self.skeleton.value))
        if sc.cameras:
            self.cam_lines.visible = bool(self.cams.value)
        if self.body_handle is not None:
            if self.mesh.value:
                self.body_handle.vertices = sc.body.posed(t)
            self.body_handle.visible = bool(self.mesh.value)
        sel = sc.labels.index(self.marker.value) if self.marker.value in sc.labels else -1
        self._show_rays(sel)
        self.info.content = self.describe(sel) if sel >= 0 else "click a marker, or pick it in the list"
        for m, handle in enumerate(self.label_handles):  # only the shown labels are moved (one message each)
            show = bool(ok[m] and (bool(self.labels.value) or m == sel))
            if show:
                handle.position = tuple(float(v) for v in pos[m])
            if handle.visible != show:
                handle.visible = show
        seg = np.zeros((0, 2, 3), np.float32)
        if sel >= 0:  # the trail: the selected marker +-trail seconds about the frame, each piece in its state's colour
            lo, hi = self.trail_range(t)
            track, st = sc.positions[lo:hi, sel], sc.state[lo:hi, sel]
            good = np.isfinite(track).all(1)
            pair = good[1:] & good[:-1]
            seg = np.stack([track[:-1], track[1:]], 1)[pair]
            col = self.colors[np.maximum(st[:-1], st[1:])[pair]]
        if len(seg):
            api.add_line_segments("/trajectory", seg.astype(np.float32), np.repeat(col[:, None], 2, 1),
                                  thickness=2.0, thickness_units="screen")
        else:
            api.add_line_segments("/trajectory", np.zeros((1, 2, 3), np.float32), (0, 0, 0), visible=False)

    def trail_range(self, t: int) -> tuple[int, int]:
        """Frames [lo, hi) of the selected marker's trajectory around frame ``t`` (all with a trail of 0)."""
        sc = self.scene
        secs = float(self.trail.value or 0.0)
        if secs <= 0:
            return 0, sc.num_frames
        step = sc.frame_numbers[1] - sc.frame_numbers[0] if sc.num_frames > 1 else 1
        half = max(1, int(round(secs * sc.fps / max(1, step))))
        return max(0, t - half), min(sc.num_frames, t + half + 1)

    def _show_rays(self, sel: int) -> None:
        sc, api, t = self.scene, self.server.scene, self.frame
        seen_seg, blocked_seg = [], []
        x = sc.positions[t, sel] if sc.true_positions is None else sc.true_positions[t, sel]  # rays end where it is
        if sel >= 0 and sc.camera_seen is not None and bool(self.rays.value) and np.isfinite(x).all():
            for c, cam in enumerate(sc.cameras):
                if sc.camera_seen[t, sel, c]:
                    seen_seg.append([cam["centre"], x])
                elif sc.camera_in_view[t, sel, c]:
                    blocked_seg.append([cam["centre"], x])
        for name, seg, color, width in (("/rays/seen", seen_seg, RAY_SEEN, 3.5),
                                        ("/rays/blocked", blocked_seg, RAY_BLOCKED, 1.2)):
            arr = np.asarray(seg, np.float32).reshape(-1, 2, 3)
            api.add_line_segments(name, arr if len(arr) else np.zeros((1, 2, 3), np.float32), color,
                                  thickness=width, thickness_units="screen", visible=bool(len(arr)))
        self._ray_counts = (len(seen_seg), len(blocked_seg))
        lit = []  # the frustums of the cameras that see it, in the rays' colour
        for c, cam in enumerate(sc.cameras):
            if seen_seg and sc.camera_seen[t, sel, c] and bool(self.cams.value):
                corners = np.asarray(cam["corners"])
                for k in range(4):
                    lit += [[cam["centre"], corners[k]], [corners[k], corners[(k + 1) % 4]]]
        arr = np.asarray(lit, np.float32).reshape(-1, 2, 3)
        api.add_line_segments("/cameras_seeing", arr if len(arr) else np.zeros((1, 2, 3), np.float32), RAY_SEEN,
                              thickness=3.0, thickness_units="screen", visible=bool(len(arr)))

    def step(self, frames: int = 1) -> None:
        """Advance ``frames`` frames (play), wrapping at the end."""
        nxt = (self.frame + int(frames)) % max(1, self.scene.num_frames)
        self.slider.value = nxt  # viser may or may not run the update callback for a value set here
        if self.frame != nxt:
            self.show(nxt)


def build_live_view(scene, host: str = "127.0.0.1", port: int = 8080) -> LiveView:
    """Start the viser server for ``scene`` (returns at once; the server runs in background threads)."""
    viser = import_viser()
    try:
        server = viser.ViserServer(host=host, port=port, verbose=False)
    except OSError as err:
        raise InputError(None, "--port", f"cannot listen on {host}:{port} ({err.strerror or err})") from None
    return LiveView(server, scene)


def serve(scene, host: str = "127.0.0.1", port: int = 8080, announce=print) -> None:
    """Serve ``scene`` until Ctrl-C; ``announce`` gets the URL."""
    view = build_live_view(scene, host, port)
    announce(f"viewing {scene.title} at http://{host}:{view.server.get_port()}  (Ctrl-C to stop)")
    step = scene.frame_numbers[1] - scene.frame_numbers[0] if scene.num_frames > 1 else 1
    period = float(step) / max(scene.fps, 1e-3)  # seconds per embedded frame
    stop = threading.Event()
    clock, owed = time.monotonic(), 0.0
    try:  # play at the capture's rate: frames are skipped when drawing one takes longer than a frame lasts
        while not stop.is_set():
            now = time.monotonic()
            if view.play.value:
                owed += (now - clock) / period
                if owed >= 1.0:
                    view.step(int(owed))
                    owed -= int(owed)
            else:
                owed = 0.0
            clock = now
            time.sleep(1.0 / 120.0)
    except KeyboardInterrupt:
        pass
    finally:
        view.server.stop()
