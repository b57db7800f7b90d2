"""One sequence through the pipeline: body → motion → markers → visibility → corruption → record.

:func:`run_sequence` is the whole of it, as named stages (each a function here, in the order they run):

1. :func:`draw_subject` – the body and the heading, the first draws from the sequence's own generator;
2. :func:`prepare_target` – the window of the take retargeted onto the body, turned to the heading, centred;
3. :func:`place_layout` – the marker layout bound to the body and jittered per subject (the next draws);
4. :func:`simulate` – chunk by chunk: pose the body (:func:`occlu.body.posing.pose_vertices`), place the
   markers, trace which cameras see them. With an occluder mesh (``--occluder low``) only what is needed is
   skinned: the full-resolution vertices around the markers' triangles (:func:`marker_patch`: the markers come
   out exactly as on the whole mesh) and the low-res occluder, both from one set of skinning matrices;
5. :func:`observe` – what the capture would record: ray-traced visibility (with the physical model's
   flicker drop-outs when configured), Holden-style corruption or both (the last draws);
6. :func:`make_record` – the :class:`~occlu.formats.hdf5.SequenceRecord` and its :class:`SequenceStats`.

Every random choice comes from a generator seeded by :func:`occlu.pipeline.plan.sequence_seed` (global seed and
sequence id only), drawn in that order, so a sequence comes out the same in any process and any run order.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from occlu.pipeline.plan import sequence_seed
from occlu.pipeline.resources import CHUNK, Resources


@dataclass
class SequenceStats:
    name: str
    frames: int
    occluded: float  # fraction of marker-frames not visible
    raytrace_occluded: float  # fraction not reconstructable by the cameras alone
    mean_cameras: float
    shifted: float


class Stopwatch:
    """``tick(stage)`` adds the seconds since the previous tick to ``timings[stage]`` (no-op without a dict)."""

    def __init__(self, timings: dict | None):
        self.timings = timings
        self.t = time.perf_counter()

    def __call__(self, stage: str) -> None:
        if self.timings is None:
            return
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + (now - self.t)
        self.t = now


# --------------------------------------------------------------------------------------------------- stages
def draw_subject(res: Resources, rng: np.random.Generator):
    """``(body, yaw)``: the sequence's body and its heading about the up axis in radians (0 without
    ``random_heading``)."""
    body = res.body(rng)
    yaw = float(rng.uniform(0, 2 * np.pi)) if res.config.random_heading else 0.0
    return body, yaw


def prepare_target(res: Resources, motion, start: int, stop: int, body, yaw: float, seq_id: str):
    """Frames ``start:stop`` of ``motion`` retargeted onto ``body.skeleton``, rotated by ``yaw`` and (with
    ``centre``) moved so the mean root position is over the volume centre."""
    from occlu.motion.ops import rotate_about_up
    from occlu.motion.retarget import retarget

    c = res.config
    part = motion.slice(start, stop)
    target, _info = retarget(part, body.skeleton, source_map=c.retarget_map, path=motion.source or seq_id)
    if yaw:
        target = rotate_about_up(target, yaw)
    if c.centre:
        target.root_translation[:, :2] -= target.root_translation[:, :2].mean(axis=0)
    return target


def place_layout(res: Resources, body, rng: np.random.Generator):
    """The marker layout bound to ``body`` (:class:`~occlu.markers.layout.PlacedMarkers`), jittered per subject
    unless ``placement_jitter`` is 0."""
    from occlu.markers.layout import bind_layout, jitter_layout

    placed = bind_layout(res.layout, body)
    if res.config.placement_jitter != 0:
        placed = jitter_layout(placed, body, rng, sigma=res.config.placement_jitter)
    return placed


def marker_patch(placed, body):
    """``(vertex ids (P,), patch faces (Fp, 3), placed markers on the patch)``: the part of ``body``'s mesh that
    placing ``placed`` reads — the markers' triangles and every face touching one of their corners (the vertex
    normals there) — with its vertices renumbered. Faces keep their order, so markers placed on the skinned patch
    are the ones placed on the whole skinned mesh, bit for bit."""
    from dataclasses import replace

    faces = np.asarray(body.faces, np.int64)
    corner = faces[placed.triangles]
    used = np.zeros(body.num_vertices, bool)
    used[corner.ravel()] = True
    touching = np.nonzero(used[faces].any(axis=1))[0]
    ids = np.unique(faces[touching])
    remap = np.full(body.num_vertices, -1, np.int64)
    remap[ids] = np.arange(len(ids))
    face_pos = np.full(len(faces), -1, np.int64)
    face_pos[touching] = np.arange(len(touching))
    patch_faces = np.ascontiguousarray(remap[faces[touching]], np.int32)
    return ids, patch_faces, replace(placed, triangles=face_pos[placed.triangles])


def simulate(res: Resources, body, target, global_transforms: np.ndarray, placed, vis=None, progress=None,
             tick: Stopwatch | None = None, occluder=None, inflate=None) -> tuple[np.ndarray, np.ndarray]:
    """``(markers (T, M, 3) float32, camera counts (T, M) uint8)``: the body posed by ``target``, the markers
    placed on it and (with a tracer ``vis``; counts stay 0 without one) the cameras that see each, ``CHUNK``
    frames at a time. ``occluder``: a body on the same skeleton whose mesh ``vis`` traces against instead of
    ``body``'s, its vertices pushed out by :data:`occlu.pipeline.resources.LOWRES_INFLATE_M` times ``inflate``
    (V,) (default 1 for all; :func:`occlu.body.lod.hybrid_occluder`). ``tick`` times the skin / markers /
    visibility parts."""
    from occlu.body.posing import pose_vertices
    from occlu.markers.layout import place_markers

    tick = tick or Stopwatch(None)
    t, m = target.num_frames, placed.num_markers
    markers = np.empty((t, m, 3), np.float32)
    counts = np.zeros((t, m), np.uint8)
    if occluder is not None and vis is not None:
        _simulate_lod(res, body, occluder, inflate, global_transforms, placed, vis, markers, counts, progress, tick)
        return markers, counts
    for lo in range(0, t, CHUNK):
        hi = min(t, lo + CHUNK)
        verts = pose_vertices(body, global_transforms[lo:hi], target.rotations[lo:hi],
                              out=res.vertex_buffer(hi - lo, body.num_vertices))
        tick("skin")
        markers[lo:hi] = place_markers(placed, verts, body.faces)  # normals at the markers' triangles only
        tick("markers")
        if vis is not None:
            normals = skin_normals(placed, markers[lo:hi], verts, body.faces) if vis.model is not None else None
            counts[lo:hi] = vis(markers[lo:hi], verts, merge_px=res.merge_px, normals=normals)
            tick("visibility")
        if progress is not None:
            progress.update(hi - lo)
    return markers, counts


def skin_normals(placed, markers: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(T, M, 3) float32 unit skin normals at the markers: a marker sits ``offset`` along the interpolated normal
    from its base on the skin, so the normal is (centre - base) / |centre - base| (the physical model's angle
    test). A marker without offset gets a zero normal (it passes the angle test only with no limit)."""
    base = placed.surface_points(vertices, faces).astype(np.float32)
    d = np.asarray(markers, np.float32) - base
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(n > 1e-7, d / np.maximum(n, 1e-12), 0.0).astype(np.float32)


def _simulate_lod(res: Resources, body, occluder, inflate, global_transforms, placed, vis, markers, counts, progress,
                  tick):
    from occlu.body.normals import vertex_normals
    from occlu.body.skinning import lbs, skinning_matrices
    from occlu.markers.layout import place_markers
    from occlu.pipeline.resources import LOWRES_INFLATE_M

    ids, patch_faces, on_patch = marker_patch(placed, body)
    rest_p, idx_p, w_p = body.rest_vertices[ids], body.skin_indices[ids], body.skin_weights[ids]
    rest_global = body.skeleton.rest_global()
    for lo in range(0, len(markers), CHUNK):
        hi = min(len(markers), lo + CHUNK)
        mats = skinning_matrices(global_transforms[lo:hi], rest_global)
        patch = lbs(rest_p, idx_p, w_p, mats)
        occ = lbs(occluder.rest_vertices, occluder.skin_indices, occluder.skin_weights, mats,
                  out=res.vertex_buffer(hi - lo, occluder.num_vertices))
        if LOWRES_INFLATE_M:
            push = vertex_normals(occ, occluder.faces) * np.float32(LOWRES_INFLATE_M)
            occ += push if inflate is None else push * inflate[:, None]
        tick("skin")
        markers[lo:hi] = place_markers(on_patch, patch, patch_faces)
        tick("markers")
        normals = skin_normals(on_patch, markers[lo:hi], patch, patch_faces) if vis.model is not None else None
        counts[lo:hi] = vis(markers[lo:hi], occ, merge_px=res.merge_px, normals=normals)
        tick("visibility")
        if progress is not None:
            progress.update(hi - lo)


def observe(res: Resources, markers: np.ndarray, counts: np.ndarray | None, min_cameras: int,
            rng: np.random.Generator, fps: float, marker_names):
    """``(seen, observed, visible, shifted)``: ``seen`` (T, M) reconstructable by the cameras (all True when
    ``counts`` is None: no ray tracing), then what is recorded: with ``occlusion='raytrace'`` the seen markers,
    otherwise :func:`occlu.corruption.corrupt` on top of ``seen``."""
    from occlu.corruption import corrupt

    seen = counts >= min_cameras if counts is not None else np.ones(markers.shape[:2], bool)
    tracked = seen
    fl = res.sim.flicker
    if fl.enabled and counts is not None:  # short drop-outs of the physical model, on the ray-traced visibility
        from occlu.corruption import flicker_mask

        tracked = seen & ~flicker_mask(seen, rng, fps=fps, rate=fl.rate, median_s=fl.median_s, sigma=fl.sigma,
                                       max_s=fl.max_s, counts=counts, min_cameras=min_cameras,
                                       marginal_boost=fl.marginal_boost)
    if res.config.occlusion == "raytrace":
        observed = np.where(tracked[..., None], markers, np.nan).astype(np.float32)
        return seen, observed, tracked, np.zeros_like(seen)
    r = corrupt(markers, rng, res.corruption, visible=tracked, fps=fps, marker_names=marker_names)
    return seen, r.observed.astype(np.float32), r.visible, r.shifted


def make_record(seq_id: str, seed: int, motion, layout_name: str, body, yaw: float, target,
                global_transforms: np.ndarray, placed, markers: np.ndarray, counts: np.ndarray, seen: np.ndarray,
                observed: np.ndarray, visible: np.ndarray, shifted: np.ndarray):
    """``(SequenceRecord, SequenceStats)`` of a finished sequence."""
    from occlu.formats.hdf5 import SequenceRecord

    rest_rot = body.skeleton.rest_global()[:, :3, :3]
    # joint rotations relative to the rest pose: identity when the body stands in its rest pose
    joint_rot = global_transforms[..., :3, :3] @ np.swapaxes(rest_rot, -1, -2)[None]
    body_rec = {"name": body.name, **{k: (v if np.isscalar(v) else np.asarray(v).tolist())
                                      for k, v in body.shape.items()},
                "placement": placed.layout, "heading_deg": round(float(np.degrees(yaw)), 6)}
    rec = SequenceRecord(name=seq_id, markers=markers, observed=observed, visible=visible, camera_count=counts,
                         shifted=shifted, joints=global_transforms[..., :3, 3].astype(np.float32),
                         joint_rotations=joint_rot.astype(np.float32), fps=float(target.fps),
                         source=motion.source or seq_id, layout=layout_name, body=body_rec, seed=seed)
    stats = SequenceStats(seq_id, target.num_frames, float(1 - visible.mean()), float(1 - seen.mean()),
                          float(counts.mean()), float(shifted.mean()))
    return rec, stats


# --------------------------------------------------------------------------------------------------- all of it
def run_sequence(res: Resources, motion, seq_id: str, start: int, stop: int, layout_name: str,
                 progress=None, timings: dict | None = None):
    """Generate one sequence → ``(occlu.formats.hdf5.SequenceRecord, SequenceStats)``.

    ``timings``: when a dict is given, the seconds spent in each stage (retarget, skin, markers, visibility,
    corruption) are added to it (keys created as needed).
    """
    tick = Stopwatch(timings)
    c = res.config
    seed = sequence_seed(c.seed, seq_id)
    rng = np.random.default_rng(seed)
    body, yaw = draw_subject(res, rng)
    target = prepare_target(res, motion, start, stop, body, yaw, seq_id)
    globals_ = target.global_transforms()
    tick("retarget")
    placed = place_layout(res, body, rng)
    tick("markers")
    rig = res.rigs[layout_name]
    occluder, inflate = res.occluder(body) if c.occlusion != "random" else (None, None)
    vis = res.visibility(occluder or body, layout_name) if c.occlusion != "random" else None
    tick("visibility")
    markers, counts = simulate(res, body, target, globals_, placed, vis, progress, tick, occluder, inflate)
    seen, observed, visible, shifted = observe(res, markers, counts if vis is not None else None,
                                               rig.min_cameras, rng, target.fps, placed.names)
    rec, stats = make_record(seq_id, seed, motion, layout_name, body, yaw, target, globals_, placed, markers,
                             counts, seen, observed, visible, shifted)
    tick("corruption")
    return rec, stats
