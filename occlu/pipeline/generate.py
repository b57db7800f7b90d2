"""`cmu-occlu generate`: motion files → posed bodies → markers → ray-traced visibility → corruption → HDF5.

Work is split into independent *jobs*, one per motion file (or built-in motion). A job yields one or more
*sequences* (windows of the take × layouts); every sequence draws its random choices (body, heading, marker
placement, corruption) from its own seed, derived from the global seed and the sequence id alone — so a job gives the
same result whichever process or machine runs it, and in whatever order. Each finished sequence is saved as a part
file (``<out>.parts-<config hash>/``); the final HDF5 is merged from the parts in the planned order and renamed into
place, so an interrupted run resumes (``--resume``) without redoing or losing anything.

This module is the orchestration (worker pool or Dask cluster, resume, merge, summary). The pieces live beside it:
:mod:`occlu.pipeline.plan` (the config, the motion sources, the jobs and their seeds),
:mod:`occlu.pipeline.resources` (what a worker loads once), :mod:`occlu.pipeline.sequence` (one sequence
through the stages) and :mod:`occlu.pipeline.cluster` (the Dask client side: the same jobs as tasks, their part
files sent back as bytes or written to a shared folder). ``GenerateConfig`` and ``expand_motions`` are
importable from here too.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from occlu import __version__
from occlu.core.errors import InputError
from occlu.pipeline.plan import BUILTIN_PREFIX, GenerateConfig, Job, expand_motions, load_source, plan_jobs
from occlu.pipeline.resources import Resources
from occlu.pipeline.sequence import SequenceStats, Stopwatch, run_sequence

__all__ = ["generate", "run_job", "dataset_summary", "GenerateConfig", "expand_motions"]

#: frames of a per-frame dataset :func:`dataset_summary` reads at a time
SUMMARY_READ_FRAMES = 64 * 1024
KEEP_MOTION_FRAMES = 200_000  # one worker: motions read while planning are kept for the run up to this many frames


def run_job(res: Resources, job: Job, parts_dir: Path, progress=None,
            timings: dict | None = None) -> list[SequenceStats]:
    """Every not-yet-finished sequence of a job, each saved as a part. Returns their statistics.
    ``timings`` (optional dict) collects seconds per stage: read, the stages of :func:`run_sequence`, write."""
    from occlu.pipeline.parts import part_exists, write_part

    todo = [s for s in job.sequences if not part_exists(parts_dir, s[0])]
    if not todo:
        return []
    tick = Stopwatch(timings)
    motion = res.motions.pop(job.source, None) or load_source(job.source, res.config.fps)
    if not motion.source:
        motion.source = job.source
    motion = job.motion(motion)  # at the job's speed (speed augmentation; the take itself at 1)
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
#: environment variables a worker reads (the motion cache's folder and size): a worker forked from the fork server
#: has the server's environment, taken when it started, so the caller's current values are passed along
WORKER_ENV = ("CMU_OCCLU_MOTION_CACHE", "CMU_OCCLU_MOTION_CACHE_MB", "XDG_CACHE_HOME", "HOME")


def _worker_init(config_json: str, rig_paths: dict[str, str], threads: int, env: dict[str, str] | None = None):
    import numba

    for key in WORKER_ENV if env is not None else ():
        if key in env:
            os.environ[key] = env[key]
        else:
            os.environ.pop(key, None)
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    global _WORKER
    _WORKER = Resources(GenerateConfig(**json.loads(config_json)), rig_paths)


def _start_pool(config: GenerateConfig, rig_paths: dict[str, str], workers: int):
    import multiprocessing as mp

    # numba's thread pools do not survive fork: on Linux the workers are forked from a fork server that has
    # imported what a job needs and readied numba's compiler but started no thread (occlu.pipeline.preload), so
    # that is done once, not once per worker; elsewhere they are spawned
    if sys.platform.startswith("linux") and "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["occlu.pipeline.preload"])
    else:
        ctx = mp.get_context("spawn")
    threads = max(1, (os.cpu_count() or 1) // workers)
    env = {k: os.environ[k] for k in WORKER_ENV if k in os.environ}
    return ctx.Pool(workers, initializer=_worker_init, initargs=(config.to_json(), rig_paths, threads, env))


def _count_frames(args: tuple[str, float | None, bool]):
    """``(source, frames or None, InputError or None)``; ``args``: source, fps, and whether to look in the motion
    cache first (False when the caller already found it not there)."""
    src, fps, look_in_cache = args
    n = _cached_count(src, fps) if look_in_cache else None
    if n is not None:
        return src, n, None
    try:
        return src, load_source(src, fps).num_frames, None
    except InputError as err:
        return src, None, err


def _cached_count(src: str, fps: float | None) -> int | None:
    """The frame count of a motion file in the motion cache, read without loading the motion (None: not
    cached, or too short to be counted without the error :func:`load_source` gives)."""
    from occlu.motion.cache import cached_frame_count

    if src.startswith(BUILTIN_PREFIX):
        return None
    n = cached_frame_count(src, fps)
    return n if n is not None and n >= 2 else None


def _worker_run(job: Job, parts_dir: str, timed: bool = False):
    timings = {} if timed else None
    stats = run_job(_WORKER, job, Path(parts_dir), timings=timings)
    return (stats, timings) if timed else stats


# --------------------------------------------------------------------------------------------------- Dask tasks
# They run on a Dask worker, maybe another machine: relative paths are taken from the client's folder ``cwd``;
# what a sequence records (its ``source``) is the path as the user gave it, as with --workers.
# Resources per (config, rigs), reused by whichever worker thread runs the next job (Dask may retire and start
# threads); one is never used by two threads at once (its vertex buffer and tracers are not shared)
_DASK_FREE: dict[tuple, list[Resources]] = {}
_DASK_LOCK = threading.Lock()


def _on_worker(src: str, cwd: str) -> str:
    return src if src.startswith(BUILTIN_PREFIX) or os.path.isabs(src) else os.path.join(cwd, src)


def _dask_count(args: tuple[str, float | None, str]):
    src, fps, cwd = args
    _src, n, err = _count_frames((_on_worker(src, cwd), fps, True))
    return src, n, err


def _dask_resources(key: tuple) -> Resources:
    with _DASK_LOCK:
        for other in [k for k in _DASK_FREE if k != key]:  # another run's: memory stays bounded
            del _DASK_FREE[other]
        free = _DASK_FREE.setdefault(key, [])
        if free:
            return free.pop()
    config_json, rigs = key
    return Resources(GenerateConfig(**json.loads(config_json)), dict(rigs))


def _dask_release(key: tuple, res: Resources) -> None:
    with _DASK_LOCK:
        _DASK_FREE.setdefault(key, []).append(res)


def _dask_job(job: Job, config_json: str, rig_specs: dict[str, str], cwd: str, shared_parts: str | None,
              threads: int, timed: bool):
    """One job on a Dask worker → ``(stats, {sequence id: part file bytes}, timings, InputError or None)``. With
    ``shared_parts`` the parts are written there (a folder the client reads too) and no bytes travel. A job that
    fails part-way returns the parts it finished, as the other runners keep them."""
    import tempfile

    import numba

    from occlu.pipeline.parts import part_path

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    key = (config_json, tuple(sorted(rig_specs.items())))
    res = _dask_resources(key)
    timings = {} if timed else None
    stats: list[SequenceStats] = []
    error = None
    with tempfile.TemporaryDirectory(prefix="occlu-parts-") as tmp:
        parts_dir = Path(shared_parts) if shared_parts else Path(tmp)
        try:
            tick = Stopwatch(timings)
            path = _on_worker(job.source, cwd)
            motion = load_source(path, res.config.fps)
            if path != job.source and isinstance(motion.source, str):
                motion.source = motion.source.replace(path, job.source)
            tick("read")
            res.motions = {job.source: motion}
            stats = run_job(res, job, parts_dir, timings=timings)
        except InputError as err:
            error = err
        finally:
            res.motions = {}
            _dask_release(key, res)
        sent = {} if shared_parts else {sid: part_path(parts_dir, sid).read_bytes() for sid, *_ in job.sequences
                                        if part_path(parts_dir, sid).is_file()}
    return stats, sent, timings, error


def _rig_specs(rig_paths: dict[str, str]) -> dict[str, str]:
    """What a worker elsewhere loads each rig from: a packaged preset by name, a user's file by absolute path."""
    from occlu.cameras.rig import RIG_PRESET_DIR

    return {name: (Path(p).stem if Path(p).resolve().parent == RIG_PRESET_DIR else str(Path(p).resolve()))
            for name, p in rig_paths.items()}


def generate(config: GenerateConfig, out: str | os.PathLike, *, resume: bool = False, force: bool = False,
             workers: int = 1, quiet: bool = False, timings: dict | None = None, dask: str | None = None,
             dask_shared_dir: str | os.PathLike | None = None) -> dict:
    """Run the whole generation; returns a summary dict (also written into the file's ``config`` attribute).

    ``workers``: processes on this machine. ``dask``: run the jobs on a Dask cluster instead
    (:func:`occlu.pipeline.cluster.parse_spec`: ``local:N``, a scheduler address or a scheduler file); the
    workers read the motion files by path (relative ones from this folder), and each finished part comes back to
    this process, or, with ``dask_shared_dir`` (a folder the workers can write and this process can read), is
    written there and the resume folder lives there.

    ``timings``: when a dict is given, seconds per stage are added to it: ``plan`` (reading every motion once
    for its frame count), the per-sequence stages of :func:`run_job` (summed over workers: CPU-seconds, not
    wall time, when ``workers > 1`` or on a cluster) and ``merge`` (parts → final HDF5)."""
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
    cluster_spec = None
    if dask is not None:
        from occlu.pipeline.cluster import parse_spec

        if workers > 1:
            raise InputError(None, "--dask", "give --workers or --dask, not both (local:N starts N workers)")
        cluster_spec = parse_spec(dask)
    if dask_shared_dir is not None:
        if cluster_spec is None:
            raise InputError(dask_shared_dir, "--dask-shared-dir", "only with --dask")
        if not Path(dask_shared_dir).is_dir():
            raise InputError(dask_shared_dir, "--dask-shared-dir", "not an existing folder")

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
    stack = ExitStack()  # the Dask client (and a local cluster), closed when the jobs are done or on any error
    client = None
    try:
        if cluster_spec is not None:
            from occlu.pipeline.cluster import open_cluster

            client = stack.enter_context(open_cluster(cluster_spec))
        # frame counts (after resampling) drive the plan; unreadable files are reported here
        tick = Stopwatch(timings)
        counts, failed = {}, []
        kept: dict[str, object] = {}  # with one worker, motions read here are not read again (up to a frame budget)
        kept_frames = 0
        if client is not None:  # the cluster's workers read the files and send back frame counts only
            from occlu.pipeline.cluster import map_in_order

            reads = map_in_order(client, _dask_count, [(src, config.fps, os.getcwd()) for src in sources])
        elif pool is None:
            def read_all():
                for src in sources:
                    try:
                        yield src, load_source(src, config.fps), None
                    except InputError as err:
                        yield src, None, err
            reads = read_all()
        else:  # the workers read the files in parallel and send back frame counts only; meanwhile this process
            # reads the counts of the motions already in the cache (an array header each) while they start
            def count_all():
                todo = []
                for src in sources:
                    n = _cached_count(src, config.fps)
                    if n is None:
                        todo.append(src)
                    else:
                        yield src, n, None
                yield from pool.imap(_count_frames, [(src, config.fps, False) for src in todo])
            reads = count_all()
        for src, motion, err in tqdm(reads, total=len(sources), desc="reading motions", unit="file",
                                     disable=quiet or len(sources) < 4):
            if err is not None:
                if config.on_error == "stop":
                    raise err
                failed.append((src, str(err)))
                continue
            n = motion if isinstance(motion, int) else motion.num_frames
            counts[src] = n
            if pool is None and client is None and kept_frames + n <= KEEP_MOTION_FRAMES:
                kept[src] = motion
                kept_frames += n
        sources = [s for s in sources if s in counts]
        if not sources:
            raise InputError(None, "--motions", "no readable motion file" + (f" ({failed[0][1]})" if failed else ""))
        jobs = plan_jobs(config, sources, counts, list(rig_paths))
        tick("plan")
        seq_ids = [s[0] for j in jobs for s in j.sequences]
        frames_planned = sum(b - a for j in jobs for _, a, b, _ in j.sequences)

        parts = (Path(dask_shared_dir) if dask_shared_dir is not None else out.parent) / \
            f"{out.name}.parts-{config.digest()}"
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
        stack.close()
        raise

    def handle(job, result_or_exc):
        if isinstance(result_or_exc, InputError):
            if config.on_error == "stop":
                raise result_or_exc
            errors.append((job.source, str(result_or_exc)))
        else:
            stats.extend(result_or_exc)

    # the header first: on one machine the final file is written while the jobs run (a job's parts are merged,
    # in plan order, as soon as it and every job before it have finished), so no core idles through a serial
    # merge at the end; on a cluster the parts are merged once all are in
    from occlu.body.bank import load_body
    if config.smpl_model:  # the joint set of the user's model (SMPL 24 / SMPL-H 52 ...)
        skel = Resources(config, {}).body(np.random.default_rng(0)).skeleton
    else:
        skel = load_body(0).skeleton
    header = DatasetHeader(marker_names=layout.names, joint_names=skel.names, joint_parents=skel.parents,
                           rig_yaml=rig_yaml, generator_version=__version__, config=config.to_json(),
                           extra_attrs={"seed": int(config.seed), "marker_layout": layout.name})
    merger = None

    def merge_job(job):
        if merger is not None:
            merger.add(sid for sid, *_ in job.sequences)

    if client is not None:
        from occlu.pipeline.cluster import run_jobs
        from occlu.pipeline.parts import write_part_bytes

        with stack:
            todo = [Job(j.source, [s for s in j.sequences if not part_exists(parts, s[0])], j.speed) for j in jobs]
            todo = [j for j in todo if j.sequences]
            threads = max(1, (os.cpu_count() or 1) // cluster_spec.workers) if cluster_spec.is_local else 1
            args = (config.to_json(), _rig_specs(rig_paths), os.getcwd(),
                    str(parts.resolve()) if dask_shared_dir is not None else None, threads, timings is not None)
            for job, result in run_jobs(client, _dask_job, todo, args):
                if isinstance(result, InputError):
                    handle(job, result)
                else:
                    job_stats, sent, job_times, error = result
                    for sid, data in sent.items():
                        write_part_bytes(parts, sid, data)
                    for k, v in (job_times or {}).items():
                        timings[k] = timings.get(k, 0.0) + v
                    handle(job, job_stats)
                    if error is not None:
                        handle(job, error)
                bar.update(sum(b - a for _, a, b, _ in job.sequences))
    else:
        from occlu.pipeline.parts import PartMerger

        try:
            merger = PartMerger(parts, out, header)
            if workers == 1:
                res = Resources(config, rig_paths)
                res.motions = kept
                for job in jobs:
                    try:
                        handle(job, run_job(res, job, parts, bar, timings=timings))
                    except InputError as err:
                        handle(job, err)
                    merge_job(job)
            else:
                with pool:
                    # submitted in plan order, so jobs finish about in the order the file is written in
                    pending = [(job, pool.apply_async(_worker_run, (job, str(parts), timings is not None)))
                               for job in jobs]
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
                        merge_job(job)
        except BaseException:
            if merger is not None:
                merger.abort()
            raise
    bar.close()
    elapsed = time.perf_counter() - t0

    tick = Stopwatch(timings)
    if merger is not None:
        if not merger.merged:
            merger.abort()
            raise InputError(None, "--motions",
                             "no sequence could be generated: " + "; ".join(e for _, e in errors[:3]))
        merger.close(remove_parts=True)
        if timings is not None:
            timings["merge"] = timings.get("merge", 0.0) + merger.seconds
    else:
        done = [s for s in seq_ids if part_exists(parts, s)]
        if not done:
            raise InputError(None, "--motions",
                             "no sequence could be generated: " + "; ".join(e for _, e in errors[:3]))
        merge_parts(parts, out, header, done, remove_parts=True, progress=False)
        tick("merge")
    summary = {"frames_generated": int(sum(s.frames for s in stats)),
               "seconds": round(elapsed, 3), "resumed_sequences": done_before,
               "errors": [{"source": s, "error": e} for s, e in errors]}
    summary.update(dataset_summary(out))
    summary["frames_per_second"] = round(summary["frames_generated"] / elapsed, 1) if elapsed > 0 else None
    return summary


def dataset_summary(path: str | os.PathLike) -> dict:
    """Occlusion summary of a finished file (read back from disk, so it describes exactly what was written). Read
    :data:`SUMMARY_READ_FRAMES` frames at a time, then a sequence at a time for the gaps: memory follows the longest
    sequence. The means are integer counts over the frame count, so they equal whole-file means exactly."""
    from occlu.formats.hdf5 import open_dataset

    with open_dataset(path) as ds:
        names = list(ds.marker_names)
        n, m = ds.num_frames, len(names)
        seen = np.zeros(m, np.int64)
        cams_total = shifted_total = 0
        for a in range(0, n, SUMMARY_READ_FRAMES):
            sel = slice(a, min(n, a + SUMMARY_READ_FRAMES))
            seen += ds.read_field("visible", sel).sum(axis=0, dtype=np.int64)
            cams_total += int(ds.read_field("camera_count", sel).sum(dtype=np.int64))
            shifted_total += int(ds.read_field("shifted", sel).sum(dtype=np.int64))
        longest = 0
        for seq in ds:
            longest = max(longest, _longest_gap(seq.read_field("visible")))
        layouts = sorted(set(str(s) for s in ds.sequence_table()["layout"]))
        n_seq = len(ds)
    with np.errstate(invalid="ignore", divide="ignore"):  # an empty file: NaN, as the whole-file means give
        size = np.float64(n * m)
        per_marker = 1 - seen.astype(np.float64) / np.float64(n)
        occluded = 1 - np.float64(seen.sum()) / size
        cams_mean, shifted_mean = np.float64(cams_total) / size, np.float64(shifted_total) / size
    worst = np.argsort(-per_marker)[:5]
    return {"sequences": n_seq, "frames": int(n), "markers": len(names),
            "occluded_pct": round(100 * float(occluded), 3),
            "mean_cameras_per_marker": round(float(cams_mean), 3), "shifted_pct": round(100 * float(shifted_mean), 3),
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
