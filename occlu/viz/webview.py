"""A self-contained HTML viewer for a generated sequence (``cmu-occlu view``) or a capture and its solution
(``mocap-solve view``): one file, no server, no network, its data embedded as base64 float32 / uint8 and drawn by
the small hand-written canvas renderer in :mod:`occlu.viz.webview_page`.

The scene handed to the page (:class:`ViewScene`, world metres, Z-up):

* ``positions`` (T, M, 3) marker positions, NaN where nothing is drawn; ``state`` (T, M) an index into
  ``state_names`` / ``state_colors`` (generated data: visible / occluded / shifted; a solved capture: measured /
  filled by each method / unfilled);
* optional ``joints`` (T, J, 3) with ``joint_parents`` (the skeleton as lines), ``cameras`` (name, centre and the
  four corners of a short frustum), ``camera_count`` (T, M) shown on hover;
* generated data also carries ``body`` (:class:`BodyMesh`: the bank's low-res mesh of the sequence's body, 1,229
  vertices / 2,454 triangles, and per frame its J skinning matrices; the page skins it on the fly) and, recomputed
  for the embedded frames with the generator's own tracer (the file stores camera counts only),
  ``camera_seen`` / ``camera_in_view`` (T, M, C): which cameras see each marker and which have it in their field
  of view (in view but not seen: blocked by the body, an obstacle or a merged blob). The page draws the selected
  marker's rays from them.

:func:`dataset_scene` and :func:`capture_scene` build scenes from files, :func:`write_html` writes one atomically.
No click here.
"""
from __future__ import annotations

import base64
import html
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError

#: the default budget of embedded data; a longer sequence is strided to fit (and the CLI says so)
DEFAULT_MAX_BYTES = 40_000_000
FRUSTUM_DEPTH = 0.45  # metres: how far the drawn camera frustums reach
FLAG_CHUNK = 256  # frames posed and traced at a time when the per-camera flags are recomputed
SHIFTED_SHARE = 0.1  # the share of shifted samples the size budget allows for (the default corruption: ~7 %)

GENERATED_STATES = (("visible", "#3ccf6e"), ("occluded", "#e5484d"), ("shifted", "#f5a524"))
MEASURED_COLOR = "#3ccf6e"
UNFILLED = "unfilled"
#: colours of the solver's fill methods (solver/capture/fills.py, take.py); unknown methods get the spare ones
METHOD_COLORS = {"rigid": "#4e9af1", "spline": "#b57cf2", "pattern": "#f28bd0", "linear": "#f5a524",
                 "kinematic": "#2ec4c4", "network": "#ff7a45", "blend": "#d6c84a", "regression": "#8a7cff"}
SPARE_COLORS = ("#c9d14b", "#8fd18f", "#d18f8f", "#8f8fd1", "#d1b38f")


@dataclass
class BodyMesh:
    """A body mesh and its skinning per embedded frame: ``v(t) = sum_k w_k * matrices[t, idx_k] @ [rest, 1]``."""

    name: str
    rest: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int
    skin_indices: np.ndarray  # (V, K) bone indices
    skin_weights: np.ndarray  # (V, K) float32, rows sum to 1
    matrices: np.ndarray  # (T, J, 3, 4) float32 skinning matrices

    def posed(self, t: int) -> np.ndarray:
        """The mesh's vertices (V, 3) float32 at embedded frame ``t``."""
        mats = self.matrices[t].astype(np.float64)[self.skin_indices]  # (V, K, 3, 4)
        blend = np.einsum("vk,vkij->vij", self.skin_weights.astype(np.float64), mats)
        return (np.einsum("vij,vj->vi", blend[..., :3], self.rest) + blend[..., 3]).astype(np.float32)


@dataclass
class ViewScene:
    """What the page draws; see the module docstring."""

    title: str
    subtitle: str
    fps: float
    frame_numbers: np.ndarray  # (T,) frame numbers in the source
    labels: list[str]
    positions: np.ndarray  # (T, M, 3)
    state: np.ndarray  # (T, M) uint8
    state_names: list[str]
    state_colors: list[str]
    joints: np.ndarray | None = None  # (T, J, 3)
    joint_parents: list[int] = field(default_factory=list)
    joint_names: list[str] = field(default_factory=list)
    cameras: list[dict] = field(default_factory=list)
    camera_count: np.ndarray | None = None  # (T, M) uint8
    body: BodyMesh | None = None
    camera_seen: np.ndarray | None = None  # (T, M, C) bool: camera c sees marker m
    camera_in_view: np.ndarray | None = None  # (T, M, C) bool: marker m inside camera c's field of view
    true_positions: np.ndarray | None = None  # (T, M, 3) where the markers are (rays end there; shifted: not drawn)
    min_cameras: int = 0  # cameras needed to reconstruct a marker (0: unknown)
    rays_note: str = ""  # how the recomputed per-camera flags agree with the file's camera counts
    notes: list[str] = field(default_factory=list)  # what was cut (stride, frame limit), for the CLI to print

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_markers(self) -> int:
        return int(self.positions.shape[1])


def frame_selection(length: int, start: int = 0, max_frames: int | None = None, stride: int | None = None,
                    bytes_per_frame: int = 1, max_bytes: int = DEFAULT_MAX_BYTES) -> tuple[np.ndarray, list[str]]:
    """Frame numbers to embed: from ``start`` every ``stride`` frames, at most ``max_frames``; with no stride given,
    the smallest stride that keeps the data under ``max_bytes``. Returns (frames, notes)."""
    if length <= 0:
        raise InputError(None, "frames", "the sequence has no frames")
    if start < 0 or start >= length:
        raise InputError(None, "--start", f"frame {start} outside the sequence (0..{length - 1})")
    if stride is not None and stride < 1:
        raise InputError(None, "--stride", "must be at least 1")
    if max_frames is not None and max_frames < 1:
        raise InputError(None, "--max-frames", "must be at least 1")
    notes = []
    frames = np.arange(start, length, stride or 1)
    if max_frames is not None:
        frames = frames[:max_frames]
    budget = max(1, max_bytes // max(1, bytes_per_frame))
    if stride is None and len(frames) > budget:
        step = -(-len(frames) // budget)
        frames = frames[::step]
        nth = {1: "st", 2: "nd", 3: "rd"}.get(step % 10 if step % 100 not in (11, 12, 13) else 0, "th")
        notes.append(f"every {step}{nth} frame embedded to stay under {max_bytes / 1e6:.0f} MB "
                     "(--stride / --max-frames to choose)")
    return frames, notes


def _bytes_per_frame(m: int, j: int, skin_joints: int = 0, cameras: int = 0, shifted_share: float = 0.0) -> int:
    """Embedded bytes per frame (base64): float32 positions, states, camera counts, joints, the body mesh's 3x4
    float32 skinning matrices, two bit-packed per-camera flags per marker, and for the share of samples drawn away
    from their true position (shifted) that position and its index (16 bytes)."""
    raw = (m * 3 * 4 + m * 2 + j * 3 * 4 + skin_joints * 12 * 4 + 2 * m * (-(-cameras // 8))
           + int(m * 16 * shifted_share))
    return int(raw * 4 / 3) + 1


def _frustum(cam, depth: float = FRUSTUM_DEPTH) -> dict:
    rt = np.asarray(cam.R, np.float64).T
    centre = cam.position
    corners = []
    for u, v in ((0, 0), (cam.width, 0), (cam.width, cam.height), (0, cam.height)):
        ray = np.array([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0]) * depth
        corners.append((centre + rt @ ray).round(4).tolist())
    return {"name": cam.name, "centre": centre.round(4).tolist(), "corners": corners}


def _generate_config(ds) -> dict:
    try:
        cfg = json.loads(ds.config) if ds.config else {}
    except json.JSONDecodeError:
        cfg = {}
    return cfg if isinstance(cfg, dict) else {}


def _bank_body(seq):
    """The bank's low-res body of a sequence (same skeleton as the full one), or None (SMPL, not in the bank)."""
    from occlu.body.bank import list_bodies, load_body

    name = seq.body.get("name") if isinstance(seq.body, dict) else None
    if name not in list_bodies():
        return None
    return load_body(name, lowres=True)


def _skinning(low, rot: np.ndarray, joints: np.ndarray) -> np.ndarray | None:
    """(T, J, 3, 4) float64 skinning matrices of the bank skeleton from the stored joint rotations / positions, or
    None when the stored values cannot be a pose (NaN, impossible)."""
    from occlu.body.skinning import skinning_matrices
    from occlu.viz.render_dataset import world_transforms

    with np.errstate(invalid="ignore"):
        if not ((np.abs(rot) <= 1.5).all() and (np.abs(joints) <= 1.0e4).all()):
            return None
    if rot.shape[1] != low.skeleton.num_joints:
        return None
    rest = low.skeleton.rest_global()
    return skinning_matrices(world_transforms(rot, joints, rest[:, :3, :3]), rest)[..., :3, :]


def recompute_camera_flags(rig, cfg: dict, name: str, mats: np.ndarray, clean: np.ndarray, seed: int | None = None):
    """Which cameras see each marker, ``(counts (T, M), seen (T, M, C), in_view (T, M, C))``, traced as the
    generator did (occlu/pipeline/sequence.py, read only): against the low-res occluder with the full mesh's feet,
    its low part pushed out along its normals (``--occluder low``, the default) or the full mesh (``full``, and files written before the option), with the
    file's ``--backend``, ``--merge-px`` and ``--sim-params`` (the physical model, whose angle test needs the skin
    normals at the markers: :func:`_marker_normals`, from the sequence's ``seed``). ``mats``: the skinning matrices
    (T, J, 3|4, 4)."""
    from occlu.body.bank import load_body
    from occlu.body.normals import vertex_normals
    from occlu.body.skinning import lbs
    from occlu.pipeline.resources import LOWRES_INFLATE_M
    from occlu.visibility import make_visibility
    from occlu.visibility.base import in_view

    sim = None
    if cfg.get("sim_params"):  # the physical model (--sim-params): its marker model and image settings
        from occlu.visibility.physical import SimParams

        sim = SimParams.from_dict(cfg["sim_params"], "sim_params")
        if sim.min_marker_px is not None:
            for cam in rig.cameras:
                cam.min_marker_px = float(sim.min_marker_px)
    merge_px = cfg.get("merge_px") if cfg.get("merge_px") is not None else getattr(sim, "merge_px", None)
    low = cfg.get("occluder", "full") == "low"
    mesh, inflate = load_body(name), None
    if low:  # the generator's low-res occluder: the low mesh with the full mesh's feet (occlu.body.lod)
        from occlu.body.lod import hybrid_occluder

        mesh, inflate = hybrid_occluder(mesh, load_body(name, lowres=True))
    tracer = make_visibility(cfg.get("backend") or "numba", rig, mesh.rest_vertices, mesh.faces,
                             model=None if sim is None else sim.marker)
    full = placed = None
    if getattr(tracer, "model", None) is not None:  # its angle test needs the skin normals at the markers
        full = load_body(name)
        placed = _replayed_layout(cfg, seed, full, mats, clean) if seed is not None else None
    t_count = clean.shape[0]
    counts = np.zeros(clean.shape[:2], np.uint8)
    seen = np.zeros(clean.shape[:2] + (len(rig.cameras),), bool)
    for lo in range(0, t_count, FLAG_CHUNK):  # a chunk of posed meshes at a time (the full mesh: 41 MB per chunk)
        hi = min(t_count, lo + FLAG_CHUNK)
        verts = lbs(mesh.rest_vertices, mesh.skin_indices, mesh.skin_weights, mats[lo:hi])
        if low and LOWRES_INFLATE_M:
            verts += np.float32(LOWRES_INFLATE_M) * vertex_normals(verts, mesh.faces) * inflate[:, None]
        normals = None if full is None else _marker_normals(full, mats[lo:hi], clean[lo:hi], placed)
        counts[lo:hi], seen[lo:hi] = tracer(clean[lo:hi], verts, per_camera=True, merge_px=merge_px, normals=normals)
    return counts, seen, in_view(rig, clean)


def _replayed_layout(cfg: dict, seed: int, body, mats: np.ndarray, clean: np.ndarray):
    """The marker layout as the generator placed it on this sequence's body, redrawn with the generator's own
    functions from the sequence's seed (body, heading, then placement: occlu/pipeline/sequence.py); None unless the
    redrawn body is this one and the layout, posed, lands on the stored markers of the first frame (to 0.1 mm)."""
    from types import SimpleNamespace

    from occlu.markers.layout import load_layout, place_markers
    from occlu.pipeline.plan import GenerateConfig
    from occlu.pipeline.resources import Resources
    from occlu.pipeline.sequence import draw_subject, place_layout

    try:
        known = GenerateConfig.__dataclass_fields__
        gc = GenerateConfig(**{k: v for k, v in cfg.items() if k in known})
        res = SimpleNamespace(config=gc, layout=load_layout(gc.marker_layout))
        res.body = lambda rng: Resources.body(res, rng)
        rng = np.random.default_rng(int(seed))
        drawn, _yaw = draw_subject(res, rng)
        if drawn.name != body.name:
            return None
        placed = place_layout(res, drawn, rng)
        first = place_markers(placed, _posed(body, mats[:1]), body.faces)[0]
    except (InputError, TypeError, ValueError, KeyError, AttributeError, IndexError):
        return None
    ok = np.isfinite(clean[0]).all(1)
    if first.shape != clean[0].shape or not np.allclose(first[ok], clean[0][ok], atol=1e-4):
        return None
    return placed


def _posed(body, mats: np.ndarray) -> np.ndarray:
    from occlu.body.skinning import lbs

    return lbs(body.rest_vertices, body.skin_indices, body.skin_weights, mats)


def _marker_normals(body, mats: np.ndarray, clean: np.ndarray, placed=None) -> np.ndarray:
    """(T, M, 3) unit skin normals at the markers, as the generator takes them (a marker sits along the normal
    from its base on the skin). The file does not keep the placement: ``placed`` is the one replayed from the
    sequence's seed (:func:`_replayed_layout`, exact); without it, the base is the point of the full mesh nearest
    each marker in its first finite frame, kept as (triangle, barycentric) and posed every frame (a few degrees
    off)."""
    import trimesh

    from occlu.pipeline.sequence import skin_normals

    verts = _posed(body, mats)
    if placed is not None:
        return np.nan_to_num(skin_normals(placed, clean, verts, body.faces))
    verts = verts.astype(np.float64)
    faces = np.asarray(body.faces)
    t_count, m_count = clean.shape[:2]
    normals = np.zeros((t_count, m_count, 3), np.float32)
    vert_faces = [[] for _ in range(len(verts[0]))]
    for f, tri in enumerate(faces):
        for v in tri:
            vert_faces[v].append(f)
    for m in range(m_count):
        ok = np.nonzero(np.isfinite(clean[:, m]).all(1))[0]
        if not len(ok):
            continue
        t0, x = ok[0], clean[ok[0], m].astype(np.float64)
        near = np.argsort(((verts[t0] - x) ** 2).sum(1))[:24]
        cand = np.unique([f for v in near for f in vert_faces[v]])
        tris = verts[t0][faces[cand]]
        pts = trimesh.triangles.closest_point(tris, np.repeat(x[None], len(cand), 0))
        k = int(((pts - x) ** 2).sum(1).argmin())
        bary = trimesh.triangles.points_to_barycentric(tris[k:k + 1], pts[k:k + 1])[0]
        base = np.einsum("k,tkd->td", bary, verts[:, faces[cand[k]]])
        d = clean[:, m].astype(np.float64) - base
        n = np.linalg.norm(d, axis=1, keepdims=True)
        normals[:, m] = np.where(n > 1e-7, d / np.maximum(n, 1e-12), 0.0)
    return np.nan_to_num(normals)


def dataset_scene(path: str | os.PathLike, sequence: str | None = None, *, start: int = 0,
                  max_frames: int | None = None, stride: int | None = None,
                  max_bytes: int = DEFAULT_MAX_BYTES, mesh: bool = True, rays: bool = True) -> ViewScene:
    """A sequence of a generated HDF5 dataset (the first when ``sequence`` is None): markers where the cameras see
    them (``observed``; shifted ones displaced) or, when occluded, at their clean position; joints; the rig; the
    body mesh (``mesh``) and the per-camera flags of the rays (``rays``, recomputed: see the module docstring)."""
    from occlu.formats.hdf5 import open_dataset
    from occlu.viz.render_dataset import sequence_rig

    with open_dataset(path) as ds:
        if not len(ds):
            raise InputError(path, "sequences", "the file has no sequences")
        seq = ds.sequence(ds.sequence_names[0] if sequence is None else sequence)
        m, j = len(ds.marker_names), len(ds.joint_names)
        cfg = _generate_config(ds)
        try:
            rig = sequence_rig(ds, seq)
        except InputError as err:  # the markers are still worth seeing
            rig, rig_err = None, err
        n_cams = len(rig.cameras) if rig is not None and rays else 0
        per_frame = _bytes_per_frame(m, j, j if mesh else 0, n_cams, SHIFTED_SHARE)
        idx, notes = frame_selection(seq.length, start, max_frames, stride, per_frame, max_bytes)
        if mesh and notes:  # strided to fit: the mesh's matrices are half of every frame
            notes[-1] = notes[-1].rstrip(")") + "; --no-mesh fits about twice as many frames)"
        lo, hi = int(idx[0]), int(idx[-1]) + 1
        rows = idx - lo

        def take(name):
            return ds.read_field(name, slice(seq.start + lo, seq.start + hi))[rows]

        clean, observed = take("markers"), take("observed")
        visible, shifted = take("visible").astype(bool), take("shifted").astype(bool)
        count, joints = take("camera_count"), take("joints")
        if rig is not None:
            cameras = [_frustum(c) for c in rig.cameras]
            rig_name = rig.name
        else:
            cameras, rig_name = [], "unknown rig"
            notes.append(f"cameras not drawn: {rig_err}")
        body_mesh, seen, inview, rays_note = None, None, None, ""
        if mesh or rays:
            low = _bank_body(seq)
            mats = None if low is None else _skinning(low, take("joint_rotations"), joints)
            if mats is None:
                notes.append("body mesh and camera rays not drawn: "
                             + (f"body {seq.body.get('name')!r} is not in the bank" if low is None
                                else "the stored joint rotations are not a pose"))
            else:
                if mesh:
                    body_mesh = BodyMesh(low.name, np.asarray(low.rest_vertices, np.float32),
                                         np.asarray(low.faces, np.int64), np.asarray(low.skin_indices, np.uint8),
                                         np.asarray(low.skin_weights, np.float32), mats.astype(np.float32))
                if rays and rig is not None and cfg.get("occlusion", "both") != "random":
                    counts, seen, inview = recompute_camera_flags(rig, cfg, low.name, mats, clean, seq.seed)
                    agree = float((counts == count).mean()) if count.size else 1.0
                    rays_note = (f"per-camera flags recomputed for the embedded frames; the camera count matches "
                                 f"the file's in {100 * agree:.2f} % of marker samples")
                    if agree < 0.99:
                        notes.append(rays_note)
        state = np.where(visible, np.where(shifted, 2, 0), 1).astype(np.uint8)
        pos = np.where(np.isfinite(observed).all(-1, keepdims=True) & visible[..., None], observed, clean)
        lost = 100.0 * float((~visible).mean())
        return ViewScene(
            title=f"{seq.name}", subtitle=f"{Path(path).name} · rig {rig_name} · {seq.fps:g} fps · "
                                          f"{seq.length} frames · {lost:.0f} % of marker samples occluded",
            fps=float(seq.fps), frame_numbers=idx, labels=list(ds.marker_names), positions=pos.astype(np.float32),
            state=state, state_names=[s for s, _ in GENERATED_STATES], state_colors=[c for _, c in GENERATED_STATES],
            joints=joints.astype(np.float32), joint_parents=[int(p) for p in ds.joint_parents],
            joint_names=list(ds.joint_names), cameras=cameras, camera_count=count.astype(np.uint8),
            body=body_mesh, camera_seen=seen, camera_in_view=inview, true_positions=clean.astype(np.float32),
            min_cameras=int(rig.min_cameras) if rig is not None else 0, rays_note=rays_note, notes=notes)


SOLUTION_KEYS = ("markers", "measured", "fill_method", "labels")  # what `mocap-solve --npz` writes (always)


def read_solution(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of a ``mocap-solve --npz`` file, checked for the keys and shapes the viewer needs."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, None, "file not found" if not p.exists() else "not a file")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as err:
        raise InputError(p, None, f"not a readable npz file ({err})") from None
    missing = [k for k in SOLUTION_KEYS if k not in arrays]
    if missing:
        raise InputError(p, missing[0], "missing (is this a `mocap-solve --npz` solution?)")
    mk = arrays["markers"]
    if mk.ndim != 3 or mk.shape[2] != 3:
        raise InputError(p, "markers", f"shape {mk.shape}, expected (T, M, 3)")
    for k in ("measured", "fill_method"):
        if arrays[k].shape != mk.shape[:2]:
            raise InputError(p, k, f"shape {arrays[k].shape}, expected {mk.shape[:2]}")
    if arrays["labels"].shape != mk.shape[1:2]:
        raise InputError(p, "labels", f"{arrays['labels'].shape[0]} labels for {mk.shape[1]} markers")
    if "joints" in arrays:
        jt = arrays["joints"]
        par = arrays.get("joint_parents")
        if jt.ndim != 3 or jt.shape[0] != mk.shape[0] or par is None or par.shape != (jt.shape[1],):
            raise InputError(p, "joints", f"shape {jt.shape} does not fit {mk.shape[0]} frames / joint_parents")
    return arrays


def capture_scene(path: str | os.PathLike, solution: str | os.PathLike | None = None, *, start: int = 0,
                  max_frames: int | None = None, stride: int | None = None, sequence: str | None = None,
                  max_bytes: int = DEFAULT_MAX_BYTES) -> ViewScene:
    """A capture (any format :func:`occlu.formats.load_capture` reads): its measured markers, or with ``solution``
    (a ``mocap-solve --npz`` file of that capture) the solved markers coloured measured / filled by method, and the
    solved skeleton."""
    from occlu.core.units import to_z_up
    from occlu.formats import load_capture

    cap = load_capture(path, sequence=sequence)
    sol = read_solution(solution) if solution is not None else None
    t = cap.n_frames
    if sol is not None and sol["markers"].shape[0] != t:
        raise InputError(solution, "markers", f"{sol['markers'].shape[0]} frames, but {Path(path).name} has {t}: "
                                              "not the solution of this capture")
    m = cap.n_markers if sol is None else sol["markers"].shape[1]
    j = 0 if sol is None or "joints" not in sol else sol["joints"].shape[1]
    idx, notes = frame_selection(t, start, max_frames, stride, _bytes_per_frame(m, j), max_bytes)
    joints, parents, jnames = None, [], []
    if sol is None:
        pos = np.where(cap.visible[idx][..., None], cap.positions[idx], np.nan)
        state = np.zeros(pos.shape[:2], np.uint8)
        names, colors, labels = ["measured"], [MEASURED_COLOR], list(cap.labels)
        sub = f"{Path(path).name} · {cap.fps:g} fps · {t} frames · no solution (--solution out.npz)"
    else:
        up = str(sol["up_axis"]) if "up_axis" in sol else (cap.up_axis or "Z")
        try:
            to_z_up(np.zeros(3), up)
        except ValueError:
            raise InputError(solution, "up_axis", f"unsupported up axis {up!r}") from None
        pos = to_z_up(sol["markers"][idx].astype(np.float64), up)  # the npz is in the input's axes
        measured = sol["measured"][idx].astype(bool)
        method = sol["fill_method"][idx].astype(str)
        method = np.where(measured, "measured", method)
        method = np.where(np.isfinite(pos).all(-1), method, "")
        found = sorted(set(method.ravel()) - {"measured", ""})
        names = ["measured", *found, UNFILLED]
        spare = iter(SPARE_COLORS * 4)
        colors = [MEASURED_COLOR, *[METHOD_COLORS.get(k) or next(spare) for k in found], "#777777"]
        lookup = {k: i for i, k in enumerate(names)}
        lookup[""] = len(names) - 1
        state = np.vectorize(lookup.__getitem__, otypes=[np.uint8])(method) if method.size else \
            np.zeros(method.shape, np.uint8)
        labels = [str(s) for s in sol["labels"]]
        if "joints" in sol:
            joints = to_z_up(sol["joints"][idx].astype(np.float64), up).astype(np.float32)
            parents = [int(p) for p in sol["joint_parents"]]
            jnames = [str(s) for s in sol.get("joint_names", np.array([f"joint{i}" for i in range(len(parents))]))]
        filled = int(((~measured) & (state < len(names) - 1)).sum())
        sub = (f"{Path(path).name} + {Path(solution).name} · {cap.fps:g} fps · {t} frames · "
               f"{filled} samples filled in the embedded frames")
    return ViewScene(title=cap.name or Path(path).stem, subtitle=sub, fps=float(cap.fps), frame_numbers=idx,
                     labels=labels, positions=np.asarray(pos, np.float32), state=state.astype(np.uint8),
                     state_names=names, state_colors=colors, joints=joints, joint_parents=parents,
                     joint_names=jnames, notes=notes)


def _b64(arr: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(arr, dtype=dtype).tobytes()).decode("ascii")


def scene_payload(scene: ViewScene) -> dict:
    """The JSON object embedded in the page (arrays as base64 little-endian float32 / uint8)."""
    pos = np.asarray(scene.positions, np.float32)
    pts = [pos.reshape(-1, 3)]
    if scene.joints is not None:
        pts.append(np.asarray(scene.joints, np.float32).reshape(-1, 3))
    allp = np.concatenate(pts)
    allp = allp[np.isfinite(allp).all(1)]
    if len(allp):
        lo, hi = np.percentile(allp, 1, axis=0), np.percentile(allp, 99, axis=0)
    else:
        lo, hi = np.array([-1.0, -1, 0]), np.array([1.0, 1, 2])
    cams = [c["centre"] for c in scene.cameras]
    reach = np.concatenate([np.stack([lo, hi]), np.asarray(cams).reshape(-1, 3)]) if cams else np.stack([lo, hi])
    out = {
        "title": scene.title, "subtitle": scene.subtitle, "fps": scene.fps,
        "frames": scene.num_frames, "markers": scene.num_markers,
        "frame_numbers": [int(f) for f in scene.frame_numbers], "labels": list(scene.labels),
        "state_names": list(scene.state_names), "state_colors": list(scene.state_colors),
        "positions": _b64(pos, "<f4"), "state": _b64(scene.state, "u1"),
        "joints": None, "joint_count": 0, "joint_parents": list(scene.joint_parents),
        "joint_names": list(scene.joint_names), "cameras": scene.cameras, "camera_count": None,
        "centre": ((lo + hi) / 2).round(4).tolist(),
        "radius": float(max(0.5, np.linalg.norm(hi - lo) / 2)),
        "extent": float(max(1.0, np.abs(reach[:, :2]).max())),
    }
    if scene.joints is not None:
        out["joints"] = _b64(scene.joints, "<f4")
        out["joint_count"] = int(scene.joints.shape[1])
    if scene.camera_count is not None:
        out["camera_count"] = _b64(scene.camera_count, "u1")
    out["min_cameras"] = int(scene.min_cameras)
    out["body"] = None
    if scene.body is not None:
        b = scene.body
        faces = np.asarray(b.faces)
        out["body"] = {"name": b.name, "vertex_count": int(b.rest.shape[0]), "face_count": int(faces.shape[0]),
                       "influences": int(b.skin_indices.shape[1]), "bones": int(b.matrices.shape[1]),
                       "rest": _b64(b.rest, "<f4"), "faces": _b64(faces, "<u2" if faces.max() < 65536 else "<u4"),
                       "face_dtype": "u2" if faces.max() < 65536 else "u4",
                       "skin_index": _b64(b.skin_indices, "u1"), "skin_weight": _b64(b.skin_weights, "<f4"),
                       "matrices": _b64(b.matrices, "<f4")}
    out["camera_seen"] = out["camera_in_view"] = None
    out["camera_bytes"] = 0
    if scene.camera_seen is not None and scene.camera_in_view is not None:
        out["camera_seen"] = _b64(np.packbits(scene.camera_seen, axis=-1, bitorder="little"), "u1")
        out["camera_in_view"] = _b64(np.packbits(scene.camera_in_view, axis=-1, bitorder="little"), "u1")
        out["camera_bytes"] = int(-(-scene.camera_seen.shape[2] // 8))
        out["rays_note"] = scene.rays_note
    # where a marker is drawn elsewhere than it is (shifted: drawn where it was reported), its true position, sparse
    out["true_index"] = out["true_positions"] = None
    if scene.true_positions is not None:
        tp = np.asarray(scene.true_positions, np.float32)
        with np.errstate(invalid="ignore"):
            off = np.isfinite(tp).all(-1) & ~(np.abs(tp - pos) <= 1e-6).all(-1)
        flat = np.nonzero(off.ravel())[0]
        out["true_index"] = _b64(flat, "<u4")
        out["true_positions"] = _b64(tp.reshape(-1, 3)[flat], "<f4")
    return out


def render_html(scene: ViewScene) -> str:
    """The whole page as text."""
    from occlu.viz.webview_page import PAGE_TEMPLATE, VIEWER_JS

    data = json.dumps(scene_payload(scene), separators=(",", ":"), allow_nan=False)
    data = data.replace("<", "\\u003c")  # nothing in the data can close or confuse the <script> element
    return (PAGE_TEMPLATE.replace("@@TITLE@@", html.escape(scene.title))
            .replace("@@DATA@@", data).replace("@@SCRIPT@@", VIEWER_JS))


def write_html(scene: ViewScene, out: str | os.PathLike) -> Path:
    """Write the page atomically (nothing at ``out`` unless complete); returns the path."""
    from occlu.core.atomic import atomic_write

    text = render_html(scene)
    with atomic_write(out) as fh:
        fh.write(text)
    return Path(out)
