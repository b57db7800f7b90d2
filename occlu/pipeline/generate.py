"""`cmu-occlu generate`: motion files → posed bodies → markers → ray-traced visibility → corruption → HDF5.

Work is split into independent *jobs*, one per motion file (or built-in motion). A job yields one or more
*sequences* (windows of the take × layouts); every sequence draws its random choices (body, heading, marker
placement, corruption) from its own seed, derived from the global seed and the sequence id alone — so a job gives the
same result whichever process or machine runs it, and in whatever order. Each finished sequence is saved as a part
file (``<out>.parts-<config hash>/``); the final HDF5 is merged from the parts in the planned order and renamed into
place, so an interrupted run resumes (``--resume``) without redoing or losing anything.
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
import shutil
import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from occlu import __version__
from occlu.core.errors import InputError

ON_ERROR = ("skip", "stop")
OCCLUSION = ("raytrace", "random", "both")
LAYOUT_MODES = ("random", "all")
BUILTIN_PREFIX = "builtin:"
CHUNK = 512  # frames posed and traced at a time (bounds memory: 512 x 13k vertices x 12 B = 80 MB)
KEEP_MOTION_FRAMES = 200_000  # one worker: motions read while planning are kept for the run up to this many frames


@dataclass
class GenerateConfig:
    layouts: list[str]  # rig YAML paths or preset names
    motions: list[str] = field(default_factory=list)  # files / globs; empty = the built-in library
    marker_layout: str = "production56"
    bodies: list[str] = field(default_factory=list)  # bank names/indices to draw from; empty = whole bank
    body_categories: list[str] = field(default_factory=list)
    placement_jitter: float | None = None  # metres; None = the layout's per-marker default; 0 = none
    fps: float | None = None
    window: int | None = None  # frames per sequence (after resampling); None = whole takes
    stride: int | None = None
    seed: int = 0
    backend: str = "numba"
    occlusion: str = "both"
    layout_mode: str = "random"
    random_heading: bool = True  # rotate each sequence about the up axis by a random angle
    centre: bool = True  # move each sequence's mean root position to the volume centre
    min_cameras: int | None = None  # override the rigs' visibility.min_cameras
    merge_px: float | None = None
    corruption: dict = field(default_factory=dict)  # occlu.corruption.CorruptionConfig fields
    retarget_map: str | None = None
    on_error: str = "skip"
    smpl_model: str | None = None  # a user's SMPL/SMPL-H model file or folder: bodies from it instead of the bank
    smpl_betas_sigma: float = 1.0  # each sequence draws betas ~ N(0, sigma^2) (10 coefficients)
    smpl_gender: str = "neutral"

    def validate(self) -> None:
        if not self.layouts:
            raise InputError(None, "--layout", "at least one camera layout is needed")
        for name, value, allowed in (("--backend", self.backend, ("numba", "embree")),
                                     ("--occlusion", self.occlusion, OCCLUSION),
                                     ("--layout-mode", self.layout_mode, LAYOUT_MODES),
                                     ("--on-error", self.on_error, ON_ERROR)):
            if value not in allowed:
                raise InputError(None, name, f"must be one of {', '.join(allowed)}, got {value!r}")
        if self.fps is not None and not self.fps > 0:
            raise InputError(None, "--fps", f"must be positive, got {self.fps}")
        if self.window is not None and self.window < 2:
            raise InputError(None, "--window", f"must be at least 2 frames, got {self.window}")
        if self.stride is not None and self.stride < 1:
            raise InputError(None, "--stride", f"must be at least 1, got {self.stride}")
        if self.placement_jitter is not None and self.placement_jitter < 0:
            raise InputError(None, "--placement-jitter", "must not be negative")
        if self.min_cameras is not None and self.min_cameras < 1:
            raise InputError(None, "--min-cameras", "must be at least 1")
        if self.smpl_model is not None and (self.bodies or self.body_categories):
            raise InputError(None, "--smpl-model", "cannot be combined with --body / --body-category (bank bodies)")
        if self.smpl_betas_sigma < 0:
            raise InputError(None, "--smpl-betas-sigma", "must not be negative")

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    def digest(self) -> str:
        return hashlib.sha1(self.to_json().encode()).hexdigest()[:10]


@dataclass
class Job:
    source: str  # a file path or "builtin:<name>"
    sequences: list[tuple[str, int, int, str]]  # (sequence id, start, stop, layout name)


@dataclass
class SequenceStats:
    name: str
    frames: int
    occluded: float  # fraction of marker-frames not visible
    raytrace_occluded: float  # fraction not reconstructable by the cameras alone
    mean_cameras: float
    shifted: float


# --------------------------------------------------------------------------------------------------- planning
def expand_motions(patterns: list[str]) -> list[str]:
    """Files named or matched by globs (sorted, de-duplicated, in argument order); directories are searched for
    motion files. An entry that matches nothing is an error."""
    from occlu.formats.motion_io import MOTION_SUFFIXES

    out: list[str] = []
    for pat in patterns:
        if pat.startswith(BUILTIN_PREFIX):
            out.append(pat)
            continue
        p = Path(pat)
        if p.is_dir():
            hits = sorted(str(f) for f in p.rglob("*") if f.is_file() and _is_motion(f, MOTION_SUFFIXES))
        elif any(ch in pat for ch in "*?["):
            hits = sorted(f for f in glob.glob(pat, recursive=True) if _is_motion(Path(f), MOTION_SUFFIXES))
        else:
            hits = [pat] if p.exists() else []
        if not hits:
            raise InputError(pat, "--motions", "no motion file found")
        out.extend(h for h in hits if h not in out)
    return out


def _is_motion(p: Path, suffixes) -> bool:
    name = p.name.lower()
    return any(name.endswith(s) for s in suffixes)


def sequence_seed(global_seed: int, sequence_id: str) -> int:
    """A 63-bit seed from the global seed and the sequence id only (stable across runs and machines)."""
    ss = np.random.SeedSequence([int(global_seed) & 0xFFFFFFFF, zlib.crc32(sequence_id.encode("utf-8"))])
    return int(ss.generate_state(2, np.uint64)[0] >> np.uint64(1))


def _stem(source: str) -> str:
    if source.startswith(BUILTIN_PREFIX):
        return source[len(BUILTIN_PREFIX):]
    name = Path(source).name
    for suf in (".gz", ".bvh", ".amc", ".npz"):
        if name.lower().endswith(suf):
            name = name[: -len(suf)]
    return name


def plan_jobs(config: GenerateConfig, sources: list[str], frame_counts: dict[str, int],
              layout_names: list[str]) -> list[Job]:
    """Sequence ids are ``<stem>[#k][@layout]``; with ``layout_mode='random'`` a sequence's layout is drawn from a
    generator seeded by the sequence id, so the plan itself is deterministic."""
    from occlu.motion.ops import windows

    jobs, used = [], set()
    for src in sources:
        stem = _stem(src)
        base = stem
        k = 2
        while base in used:  # two files with the same stem in different folders
            base = f"{stem}~{k}"
            k += 1
        used.add(base)
        wins = windows(frame_counts[src], config.window, config.stride)
        seqs = []
        for w, (a, b) in enumerate(wins):
            sid = base if len(wins) == 1 else f"{base}#{w}"
            if config.layout_mode == "all":
                seqs += [(f"{sid}@{lay}", a, b, lay) for lay in layout_names]
            else:
                rng = np.random.default_rng(sequence_seed(config.seed, "layout:" + sid))
                seqs.append((sid, a, b, layout_names[int(rng.integers(len(layout_names)))]))
        jobs.append(Job(src, seqs))
    return jobs


# --------------------------------------------------------------------------------------------------- one job
class _Resources:
    """What a worker loads once: rigs, marker layout, bodies (+ their BVHs, marker bindings)."""

    def __init__(self, config: GenerateConfig, rig_paths: dict[str, str]):
        from occlu.cameras.rig import load_rig
        from occlu.corruption import CorruptionConfig
        from occlu.markers.layout import load_layout

        self.config = config
        self.rigs = {name: load_rig(path) for name, path in rig_paths.items()}
        if config.min_cameras is not None:
            for rig in self.rigs.values():
                rig.min_cameras = config.min_cameras
        self.layout = load_layout(config.marker_layout)
        self.corruption = CorruptionConfig.from_dict(config.corruption, "--corruption")
        self._vis = {}
        self._buffer = np.empty((0, 0, 3), np.float32)
        self.motions: dict[str, object] = {}  # source -> Motion already read while planning (one process only)

    def vertex_buffer(self, frames: int, vertices: int) -> np.ndarray:
        """A reused (frames, vertices, 3) float32 array for the skinned chunk: allocating ~80 MB afresh for every
        chunk costs more in page faults than the skinning itself."""
        if self._buffer.shape[0] < frames or self._buffer.shape[1] != vertices:
            self._buffer = np.empty((max(frames, CHUNK), vertices, 3), np.float32)
        return self._buffer[:frames]

    def body(self, rng: np.random.Generator):
        from occlu.body.bank import list_bodies, load_body, sample_body

        c = self.config
        if c.smpl_model:
            from occlu.body.smpl import load_smpl_body
            betas = np.round(rng.normal(0.0, c.smpl_betas_sigma, 10), 6)
            body = load_smpl_body(c.smpl_model, betas=betas, gender=c.smpl_gender)
            body.name = "smpl-" + hashlib.sha1(betas.tobytes()).hexdigest()[:8]
            return body
        if c.bodies:
            choice = c.bodies[int(rng.integers(len(c.bodies)))]
            return load_body(int(choice) if str(choice).isdigit() else choice)
        if c.body_categories:
            return sample_body(rng, categories=list(c.body_categories))
        return load_body(int(rng.integers(len(list_bodies()))))

    def visibility(self, body, layout_name: str):
        """The visibility tracer of a rig for a body's mesh topology. The numba BVH is refitted to the posed
        vertices every frame and an any-hit answer does not depend on the tree's shape, so one tree (built on the
        first body's rest pose) serves every body with the same faces — bank bodies share one topology — and the
        ~0.2 s build is paid once per (topology, layout) instead of once per sequence."""
        from occlu.visibility import Visibility

        faces = np.ascontiguousarray(body.faces)
        key = (body.num_vertices, faces.shape, hashlib.sha1(faces.tobytes()).hexdigest(), layout_name)
        if key not in self._vis:
            if len(self._vis) >= 16:  # keep memory bounded (a tree is ~1 MB)
                self._vis.pop(next(iter(self._vis)))
            self._vis[key] = Visibility(self.rigs[layout_name], body.rest_vertices, body.faces,
                                        backend=self.config.backend)
        return self._vis[key]


def load_source(source: str, fps: float | None):
    from occlu.motion.ops import resample

    if source.startswith(BUILTIN_PREFIX):
        from occlu.motion.builtin import builtin_motion
        motion = builtin_motion(source[len(BUILTIN_PREFIX):])
    else:
        from occlu.formats.motion_io import load_motion
        motion = load_motion(source)
    if fps is not None:
        motion = resample(motion, fps)
    if motion.num_frames < 2:
        raise InputError(source, "frames", f"only {motion.num_frames} frame(s); need at least 2")
    return motion


def run_sequence(res: _Resources, motion, seq_id: str, start: int, stop: int, layout_name: str,
                 progress=None, timings: dict | None = None):
    """Generate one sequence → occlu.formats.hdf5.SequenceRecord.

    ``timings``: when a dict is given, the seconds spent in each stage (retarget, skin, markers, visibility,
    corruption) are added to it (keys created as needed).
    """
    from occlu.body.skinning import pose_body, skin
    from occlu.corruption import corrupt
    from occlu.formats.hdf5 import SequenceRecord
    from occlu.markers.layout import bind_layout, jitter_layout, place_markers
    from occlu.motion.ops import rotate_about_up
    from occlu.motion.retarget import retarget

    tick = _Stopwatch(timings)
    c = res.config
    seed = sequence_seed(c.seed, seq_id)
    rng = np.random.default_rng(seed)
    body = res.body(rng)
    yaw = float(rng.uniform(0, 2 * np.pi)) if c.random_heading else 0.0
    part = motion.slice(start, stop)
    target, _info = retarget(part, body.skeleton, source_map=c.retarget_map, path=motion.source or seq_id)
    if yaw:
        target = rotate_about_up(target, yaw)
    if c.centre:
        target.root_translation[:, :2] -= target.root_translation[:, :2].mean(axis=0)
    globals_ = target.global_transforms()
    tick("retarget")
    placed = bind_layout(res.layout, body)
    if c.placement_jitter != 0:
        placed = jitter_layout(placed, body, rng, sigma=c.placement_jitter)
    tick("markers")
    rig = res.rigs[layout_name]
    vis = res.visibility(body, layout_name) if c.occlusion != "random" else None
    tick("visibility")

    rest_rot = body.skeleton.rest_global()[:, :3, :3]
    t, m = target.num_frames, placed.num_markers
    markers = np.empty((t, m, 3), np.float32)
    counts = np.zeros((t, m), np.uint8)
    for lo in range(0, t, CHUNK):
        hi = min(t, lo + CHUNK)
        if body.posedirs is None:
            verts = skin(body, globals_[lo:hi], out=res.vertex_buffer(hi - lo, body.num_vertices))
        else:  # an SMPL body: pose blend shapes too
            verts = pose_body(body, target.slice(lo, hi))[0]
        tick("skin")
        markers[lo:hi] = place_markers(placed, verts, body.faces)  # normals at the markers' triangles only
        tick("markers")
        if vis is not None:
            counts[lo:hi] = vis(markers[lo:hi], verts, merge_px=c.merge_px)
            tick("visibility")
        if progress is not None:
            progress.update(hi - lo)
    if vis is not None:
        seen = counts >= rig.min_cameras
    else:
        seen = np.ones((t, m), bool)
    if c.occlusion == "raytrace":
        observed = np.where(seen[..., None], markers, np.nan).astype(np.float32)
        visible, shifted = seen, np.zeros_like(seen)
    else:
        r = corrupt(markers, rng, res.corruption, visible=seen, fps=target.fps, marker_names=placed.names)
        observed, visible, shifted = r.observed.astype(np.float32), r.visible, r.shifted
    # joint rotations relative to the rest pose: identity when the body stands in its rest pose
    joint_rot = globals_[..., :3, :3] @ np.swapaxes(rest_rot, -1, -2)[None]
    body_rec = {"name": body.name, **{k: (v if np.isscalar(v) else np.asarray(v).tolist())
                                      for k, v in body.shape.items()},
                "placement": placed.layout, "heading_deg": round(float(np.degrees(yaw)), 6)}
    rec = SequenceRecord(name=seq_id, markers=markers, observed=observed, visible=visible, camera_count=counts,
                         shifted=shifted, joints=globals_[..., :3, 3].astype(np.float32),
                         joint_rotations=joint_rot.astype(np.float32), fps=float(target.fps),
                         source=motion.source or seq_id, layout=layout_name, body=body_rec, seed=seed)
    stats = SequenceStats(seq_id, t, float(1 - visible.mean()), float(1 - seen.mean()),
                          float(counts.mean()), float(shifted.mean()))
    tick("corruption")
    return rec, stats


class _Stopwatch:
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


def run_job(res: _Resources, job: Job, parts_dir: Path, progress=None,
            timings: dict | None = None) -> list[SequenceStats]:
    """Every not-yet-finished sequence of a job, each saved as a part. Returns their statistics.
    ``timings`` (optional dict) collects seconds per stage: read, the stages of :func:`run_sequence`, write."""
    from occlu.pipeline.parts import part_exists, write_part

    todo = [s for s in job.sequences if not part_exists(parts_dir, s[0])]
    if not todo:
        return []
    tick = _Stopwatch(timings)
    motion = res.motions.pop(job.source, None) or load_source(job.source, res.config.fps)
    if not motion.source:
        motion.source = job.source
    tick("read")
    out = []
    for seq_id, a, b, lay in todo:
        rec, st = run_sequence(res, motion, seq_id, a, min(b, motion.num_frames), lay, progress, timings)
        tick.t = time.perf_counter()
        write_part(parts_dir, seq_id, rec)
        tick("write")
        out.append(st)
    return out


# --------------------------------------------------------------------------------------------------- a whole run
def _worker_init(config_json: str, rig_paths: dict[str, str], threads: int):
    import numba

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    global _WORKER
    _WORKER = _Resources(GenerateConfig(**json.loads(config_json)), rig_paths)


def _start_pool(config: GenerateConfig, rig_paths: dict[str, str], workers: int):
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # numba's thread pools do not survive fork
    threads = max(1, (os.cpu_count() or 1) // workers)
    return ctx.Pool(workers, initializer=_worker_init, initargs=(config.to_json(), rig_paths, threads))


def _count_frames(args: tuple[str, float | None]):
    src, fps = args
    try:
        return src, load_source(src, fps).num_frames, None
    except InputError as err:
        return src, None, err


def _worker_run(job: Job, parts_dir: str, timed: bool = False):
    timings = {} if timed else None
    stats = run_job(_WORKER, job, Path(parts_dir), timings=timings)
    return (stats, timings) if timed else stats


def generate(config: GenerateConfig, out: str | os.PathLike, *, resume: bool = False, force: bool = False,
             workers: int = 1, quiet: bool = False, timings: dict | None = None) -> dict:
    """Run the whole generation; returns a summary dict (also written into the file's ``config`` attribute).

    ``timings``: when a dict is given, seconds per stage are added to it: ``plan`` (reading every motion once
    for its frame count), the per-sequence stages of :func:`run_job` (summed over workers: CPU-seconds, not
    wall time, when ``workers > 1``) and ``merge`` (parts → final HDF5)."""
    from tqdm import tqdm

    from occlu.cameras.rig import load_rig, resolve_layout
    from occlu.formats.hdf5 import DatasetHeader
    from occlu.markers.layout import load_layout
    from occlu.pipeline.parts import merge_parts, part_exists

    config.validate()
    out = Path(out)
    if out.exists() and not force:
        raise InputError(out, "--out", "exists; pass --force to replace it")
    if not out.parent.is_dir():
        raise InputError(out, "--out", f"folder {out.parent} does not exist")
    if workers < 1:
        raise InputError(None, "--workers", "must be at least 1")

    # everything that can be wrong with the inputs is checked before any work starts
    rig_paths: dict[str, str] = {}
    rig_yaml: dict[str, str] = {}
    for spec in config.layouts:
        path = resolve_layout(spec)
        rig = load_rig(path)  # validates
        name = Path(path).stem
        if name in rig_paths and rig_paths[name] != str(path):
            raise InputError(spec, "--layout", f"two layouts named {name!r}")
        rig_paths[name] = str(path)
        rig_yaml[name] = Path(path).read_text()
        del rig
    layout = load_layout(config.marker_layout)
    if config.smpl_model:
        from occlu.body.smpl import load_smpl_model
        load_smpl_model(config.smpl_model, config.smpl_gender)  # a bad model file stops the run here
    if config.motions:
        sources = expand_motions(config.motions)
    else:
        from occlu.motion.builtin import list_builtin
        sources = [BUILTIN_PREFIX + n for n in list_builtin()]

    # with several workers, start them now: their imports and start-up overlap the planning below
    pool = _start_pool(config, rig_paths, workers) if workers > 1 else None
    try:
        # frame counts (after resampling) drive the plan; unreadable files are reported here
        tick = _Stopwatch(timings)
        counts, failed = {}, []
        kept: dict[str, object] = {}  # with one worker, motions read here are not read again (up to a frame budget)
        kept_frames = 0
        if pool is None:
            def read_all():
                for src in sources:
                    try:
                        yield src, load_source(src, config.fps), None
                    except InputError as err:
                        yield src, None, err
            reads = read_all()
        else:  # the workers read the files in parallel and send back frame counts only
            reads = pool.imap(_count_frames, [(src, config.fps) for src in sources])
        for src, motion, err in tqdm(reads, total=len(sources), desc="reading motions", unit="file",
                                     disable=quiet or len(sources) < 4):
            if err is not None:
                if config.on_error == "stop":
                    raise err
                failed.append((src, str(err)))
                continue
            n = motion if isinstance(motion, int) else motion.num_frames
            counts[src] = n
            if pool is None and kept_frames + n <= KEEP_MOTION_FRAMES:
                kept[src] = motion
                kept_frames += n
        sources = [s for s in sources if s in counts]
        if not sources:
            raise InputError(None, "--motions", "no readable motion file" + (f" ({failed[0][1]})" if failed else ""))
        jobs = plan_jobs(config, sources, counts, list(rig_paths))
        tick("plan")
        seq_ids = [s[0] for j in jobs for s in j.sequences]
        frames_planned = sum(b - a for j in jobs for _, a, b, _ in j.sequences)

        parts = out.with_name(f"{out.name}.parts-{config.digest()}")
        if parts.exists() and not resume:
            shutil.rmtree(parts)
        parts.mkdir(exist_ok=True)
        done_before = sum(part_exists(parts, s) for s in seq_ids)

        t0 = time.perf_counter()
        stats: list[SequenceStats] = []
        errors: list[tuple[str, str]] = list(failed)
        bar = tqdm(total=frames_planned, desc="generate", unit="frame", disable=quiet, smoothing=0.1)
        bar.update(sum(b - a for j in jobs for sid, a, b, _ in j.sequences if part_exists(parts, sid)))
    except BaseException:
        if pool is not None:
            pool.terminate()
        raise

    def handle(job, result_or_exc):
        if isinstance(result_or_exc, InputError):
            if config.on_error == "stop":
                raise result_or_exc
            errors.append((job.source, str(result_or_exc)))
        else:
            stats.extend(result_or_exc)

    if workers == 1:
        res = _Resources(config, rig_paths)
        res.motions = kept
        for job in jobs:
            try:
                handle(job, run_job(res, job, parts, bar, timings=timings))
            except InputError as err:
                handle(job, err)
    else:
        with pool:
            # longest jobs first (better balance); the file's order is the plan's, whatever order they finish in
            order = sorted(jobs, key=lambda j: -sum(b - a for _, a, b, _ in j.sequences))
            pending = [(job, pool.apply_async(_worker_run, (job, str(parts), timings is not None)))
                       for job in order]
            for job, fut in pending:
                try:
                    result = fut.get()
                    if timings is not None:
                        result, job_times = result
                        for k, v in job_times.items():
                            timings[k] = timings.get(k, 0.0) + v
                    handle(job, result)
                except InputError as err:
                    handle(job, err)
                bar.update(sum(b - a for _, a, b, _ in job.sequences))
    bar.close()
    elapsed = time.perf_counter() - t0

    done = [s for s in seq_ids if part_exists(parts, s)]
    if not done:
        raise InputError(None, "--motions", "no sequence could be generated: " + "; ".join(e for _, e in errors[:3]))
    from occlu.body.bank import load_body
    if config.smpl_model:  # the joint set of the user's model (SMPL 24 / SMPL-H 52 ...)
        skel = _Resources(config, {}).body(np.random.default_rng(0)).skeleton
    else:
        skel = load_body(0).skeleton
    summary = {"frames_generated": int(sum(s.frames for s in stats)),
               "seconds": round(elapsed, 3), "resumed_sequences": done_before,
               "errors": [{"source": s, "error": e} for s, e in errors]}
    header = DatasetHeader(marker_names=layout.names, joint_names=skel.names, joint_parents=skel.parents,
                           rig_yaml=rig_yaml, generator_version=__version__, config=config.to_json(),
                           extra_attrs={"seed": int(config.seed), "marker_layout": layout.name})
    tick.t = time.perf_counter()
    merge_parts(parts, out, header, done, remove_parts=True, progress=False)
    tick("merge")
    summary.update(dataset_summary(out))
    summary["frames_per_second"] = round(summary["frames_generated"] / elapsed, 1) if elapsed > 0 else None
    return summary


def dataset_summary(path: str | os.PathLike) -> dict:
    """Occlusion summary of a finished file (read back from disk, so it describes exactly what was written)."""
    from occlu.formats.hdf5 import open_dataset

    ds = open_dataset(path)
    f = ds.file
    vis = f["visible"][:]
    cams = f["camera_count"][:]
    shifted = f["shifted"][:]
    names = list(ds.marker_names)
    per_marker = 1 - vis.mean(axis=0)
    worst = np.argsort(-per_marker)[:5]
    longest = 0
    seqs = ds.file["sequences"]
    for start, length in zip(seqs["start"][:], seqs["length"][:]):
        v = vis[start:start + length]
        longest = max(longest, _longest_gap(v))
    layouts = sorted(set(s.decode() if isinstance(s, bytes) else str(s) for s in seqs["layout"][:]))
    return {"sequences": len(ds), "frames": int(vis.shape[0]), "markers": len(names), "occluded_pct": round(100 * float(1 - vis.mean()), 3),
            "mean_cameras_per_marker": round(float(cams.mean()), 3), "shifted_pct": round(100 * float(shifted.mean()), 3),
            "longest_gap_frames": int(longest), "layouts": layouts,
            "most_occluded": [(names[i], round(100 * float(per_marker[i]), 2)) for i in worst]}


def _longest_gap(visible: np.ndarray) -> int:
    """Longest run of consecutive invisible frames of any marker in a (T, M) mask."""
    best = 0
    for m in range(visible.shape[1]):
        miss = ~visible[:, m]
        if not miss.any():
            continue
        edges = np.diff(np.concatenate([[0], miss.astype(np.int8), [0]]))
        starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
        best = max(best, int((stops - starts).max()))
    return best
