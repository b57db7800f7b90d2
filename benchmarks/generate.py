"""End-to-end generation benchmark: read → retarget → skin → markers → visibility → corruption → HDF5.

    python benchmarks/generate.py [--motions PATH ...] [--layout rig8] [--workers 1,2] [--dask local:2 ...]
                                  [--rows before,after,warm] [--baseline REF] [--max-files N] [--fps F]
                                  [--profile N] [--keep DIR] [--json OUT]

Default motions: the CMU BVH in ../shared/data/bvh (cmu/ and cmu-iclone/). Rows, each for every worker count:
``before`` (``--occluder full``, no motion cache: the generator before issue 13), ``after`` (``--occluder low``,
the motion cache empty at the start), ``warm`` (the same again: a second run over the same files finds them in
the cache), ``physical`` (``after`` with the physical visibility model of issue 14: ``--sim-params physical``, or
the file given with ``--sim-params``; a kind may be repeated, e.g. ``--rows after,physical,after,physical``, to
interleave them on a shared machine); each ``--dask`` cluster gets an ``after`` and a ``warm`` row. Every row runs
``occlu.pipeline.generate.generate`` in a fresh subprocess, into a temporary folder (never the repository; the
cache too), so its CPU seconds (the process and its workers) and peak resident memory (the main process; the
largest worker process) are its own. Printed per row: wall-clock frames/s of the whole call (planning and the final
HDF5 merge included), CPU-seconds per 1,000 frames, peak RSS and the share of each stage (with several workers the
stage seconds are summed over the workers: CPU-seconds). The visibility flags of every row are compared with the
first ``before`` row (the full-resolution body) frame by frame: the share of identical
``camera_count >= min_cameras`` flags (what the ray tracing decides), overall and for the worst sequence. ``--profile N`` runs one extra
one-worker row under cProfile and prints the N most expensive functions (cumulative); for a sampling profile use
py-spy on a row: ``py-spy record --subprocesses -o prof.svg -- python benchmarks/generate.py --workers 1``.
The machine's load average is printed too (at the start and the end of every row): other processes on the same
cores slow everything down.

``--baseline REF`` (a git commit or branch) runs every row twice, side by side: first on the package as it was at
REF (``git archive REF occlu benchmarks camera_layouts`` unpacked into the temporary folder, imported from there), then on the
working tree's; the ``code`` column says which, and ``same arrays`` whether the row's file holds exactly the
arrays (every per-frame dataset and the sequences table) of the baseline row before it.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from occlu.pipeline.generate import GenerateConfig, expand_motions, generate

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"
STAGES = ("plan", "read", "retarget", "skin", "markers", "visibility", "corruption", "write", "merge")


def run_row(config: dict, out: str, workers: int, dask: str | None, profile: int = 0) -> dict:
    """One generate call in this process (the subprocess of a row): wall, CPU, peak RSS, stage seconds."""
    import resource

    cfg = GenerateConfig(**config)
    generate(GenerateConfig(**{**config, "motions": config["motions"][:1]}), out + ".warm.h5", quiet=True,
             force=True)  # numba compile / cache load, bank load
    Path(out + ".warm.h5").unlink()
    timings: dict[str, float] = {}
    prof = None
    if profile:
        import cProfile
        prof = cProfile.Profile()
        prof.enable()
    cpu0 = _cpu()
    t0 = time.perf_counter()
    kw = {"dask": dask} if dask else {}
    summary = generate(cfg, out, workers=workers, quiet=True, force=True, timings=timings, **kw)
    wall = time.perf_counter() - t0
    _stop_fork_server()
    cpu = _cpu() - cpu0
    if prof:
        import pstats
        prof.disable()
        print(f"\n--- cProfile, {workers} worker(s), top {profile} by cumulative time ---", file=sys.stderr)
        pstats.Stats(prof, stream=sys.stderr).sort_stats("cumulative").print_stats(profile)
    kib = 1 if sys.platform != "darwin" else 1024
    return {"frames": summary["frames"], "wall_s": wall, "cpu_s": cpu, "stage_s": timings, "summary": summary,
            "rss_main_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 / kib,
            "rss_worker_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024 / kib,
            "bytes": Path(out).stat().st_size}


def _stop_fork_server() -> None:
    """Stop the fork server ``--workers N`` forks its workers from (occlu.pipeline.generate._start_pool): they are
    its children, so their CPU seconds and peak memory reach this process's children counters only once the server
    has exited and been waited for. (Private multiprocessing API, guarded: without it the counters miss them.)"""
    import multiprocessing.forkserver as fs

    server = getattr(fs, "_forkserver", None)
    if server is not None and getattr(server, "_forkserver_pid", None) and hasattr(server, "_stop"):
        server._stop()


def _cpu() -> float:
    """CPU seconds of this process and its finished children (workers are joined when generate returns)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def flag_agreement(path: str, ref: str) -> dict:
    """Share of identical ray-traced visibility flags (camera_count >= the rig's min_cameras) against ``ref``,
    whole file and worst sequence, plus the camera counts' agreement."""
    import h5py
    import numpy as np

    from occlu.cameras.rig import load_rig

    with h5py.File(path) as a, h5py.File(ref) as b:
        if a["camera_count"].shape != b["camera_count"].shape:
            return {}
        starts, lengths = b["sequences/start"][:], b["sequences/length"][:]
        layouts = [x.decode() if isinstance(x, bytes) else str(x) for x in b["sequences/layout"][:]]
        same = total = same_count = 0
        worst = 1.0
        for s, n, lay in zip(starts, lengths, layouts):
            k = load_rig(lay).min_cameras
            ca, cb = a["camera_count"][s:s + n], b["camera_count"][s:s + n]
            eq = int(((ca >= k) == (cb >= k)).sum())
            same, total, same_count = same + eq, total + ca.size, same_count + int((ca == cb).sum())
            worst = min(worst, eq / max(ca.size, 1))
    return {"flags_identical_pct": 100 * same / total, "worst_sequence_pct": 100 * worst,
            "counts_identical_pct": 100 * same_count / total}


def same_arrays(path: str, ref: str) -> bool:
    """Whether two dataset files hold exactly the same arrays: every per-frame dataset (compared a sequence at
    a time, bytes and NaNs included) and every column of the sequences table."""
    import h5py
    import numpy as np

    from occlu.formats.hdf5 import FRAME_FIELDS

    with h5py.File(path) as a, h5py.File(ref) as b:
        if sorted(a["sequences"]) != sorted(b["sequences"]):
            return False
        for col in b["sequences"]:
            x, y = a["sequences"][col][:], b["sequences"][col][:]
            if x.shape != y.shape or (list(x) != list(y) if x.dtype == object else x.tobytes() != y.tobytes()):
                return False
        starts, lengths = b["sequences/start"][:], b["sequences/length"][:]
        for name in FRAME_FIELDS:
            if a[name].shape != b[name].shape or a[name].dtype != b[name].dtype:
                return False
            for s, n in zip(starts, lengths):
                if np.asarray(a[name][s:s + n]).tobytes() != np.asarray(b[name][s:s + n]).tobytes():
                    return False
    return True


def _git(*args: str) -> str:
    repo = Path(__file__).resolve().parents[1]
    return subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, check=True).stdout.strip()


def _unpack(ref: str, folder: Path) -> Path:
    """The package and benchmarks of commit ``ref``, unpacked into ``folder`` (not a git checkout: nothing of the
    repository changes)."""
    repo = Path(__file__).resolve().parents[1]
    folder.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "archive", ref, "occlu", "benchmarks", "camera_layouts"], cwd=repo, capture_output=True,
                             check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motions", nargs="*", default=[str(SHARED / "cmu"), str(SHARED / "cmu-iclone")])
    ap.add_argument("--layout", default="rig8")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--dask", action="append", default=[], help="also a row on this cluster (e.g. local:2)")
    ap.add_argument("--rows", default="before,after,warm", help="which of before, after, warm (see above)")
    ap.add_argument("--max-files", type=int, default=None, help="only the first N motion files")
    ap.add_argument("--fps", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--occlusion", default="both")
    ap.add_argument("--sim-params", default="physical", help="the physical rows' model (a YAML or 'physical')")
    ap.add_argument("--profile", type=int, default=0, help="an extra cProfile 1-worker row, print top N")
    ap.add_argument("--baseline", default=None, help="also run every row on the code of this git commit, side by side")
    ap.add_argument("--keep", default=None, help="keep the output files in this folder (not the repository!)")
    ap.add_argument("--json", default=None, help="write the results as JSON")
    ap.add_argument("--row", default=None, help=argparse.SUPPRESS)  # internal: run one row, print JSON
    args = ap.parse_args(argv)

    if args.row:
        spec = json.loads(args.row)
        res = run_row(spec["config"], spec["out"], spec["workers"], spec["dask"], spec.get("profile", 0))
        print("ROW " + json.dumps(res))
        return

    files = expand_motions(args.motions)
    if args.max_files:
        files = files[: args.max_files]
    base = dict(layouts=[args.layout], motions=files, fps=args.fps, seed=args.seed, occlusion=args.occlusion)
    kinds = args.rows.split(",")
    out_dir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench-generate-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    print(f"{len(files)} motion files, layout {args.layout}, occlusion {args.occlusion}, cpu_count {os.cpu_count()}, "
          f"load average before {os.getloadavg()[0]:.2f}")
    from occlu.visibility.physical import load_sim_params

    sim = load_sim_params(args.sim_params).to_dict()
    plan = [(k, w, None) for w in [int(x) for x in args.workers.split(",")] for k in kinds]
    plan += [(k, 1, d) for d in args.dask for k in kinds if k != "before"]
    if args.profile:
        plan.append((kinds[0], 1, "profile"))
    head = _git("rev-parse", "--short", "HEAD") + ("+changes" if _git("status", "--porcelain", "--", "occlu") else "")
    codes = [(head, None)]
    if args.baseline:
        ref = _git("rev-parse", "--short", args.baseline)
        codes = [(ref, _unpack(ref, out_dir / f"baseline-{ref}")), (head, None)]
        print(f"baseline: {ref} ({_git('log', '-1', '--format=%s', ref)[:80]}); this tree: {head}")
    plan = [(kind, w, dask, code) for kind, w, dask in plan for code in codes]
    rows = []
    try:
        for i, (kind, w, dask, (code, code_dir)) in enumerate(plan):
            config = {**base, "occluder": "full" if kind == "before" else "low"}
            if kind == "physical":
                config["sim_params"] = sim
            name = f"{kind}{i}-w{w}" + (f"-{dask.replace(':', '')}" if dask else "") + f"-{code}"
            out = str(out_dir / f"{name}.h5")
            cache = out_dir / f"cache-w{w}-{(dask or '').replace(':', '')}-{code}"
            if kind in ("after", "physical"):
                shutil.rmtree(cache, ignore_errors=True)
            env = {**os.environ, "CMU_OCCLU_MOTION_CACHE": "off" if kind == "before" else str(cache)}
            script = __file__
            if code_dir is not None:  # the baseline's package and its own benchmark script
                env["PYTHONPATH"] = os.pathsep.join([str(code_dir)] + [p for p in [env.get("PYTHONPATH")] if p])
                script = str(code_dir / "benchmarks" / "generate.py")
            spec = {"config": config, "out": out, "workers": w, "dask": None if dask == "profile" else dask,
                    "profile": args.profile if dask == "profile" else 0}
            load0 = os.getloadavg()[0]
            # the baseline row runs in its own folder: the workers' fork server is a `python -c` process, whose
            # sys.path starts with the current folder (and Python 3.11 does not pass it the parent's sys.path), so
            # from the repository it imported this tree's package instead of the baseline's
            r = subprocess.run([sys.executable, script, "--row", json.dumps(spec)], capture_output=True, text=True,
                               env=env, cwd=str(code_dir) if code_dir is not None else None)
            if r.returncode != 0:
                sys.exit(f"row {name} failed:\n{r.stderr[-3000:]}")
            if dask == "profile":
                print(r.stderr[-20000:])
                continue
            res = json.loads(next(line[4:] for line in r.stdout.splitlines() if line.startswith("ROW ")))
            t = res["stage_s"]
            total = sum(t.get(k, 0.0) for k in STAGES)
            rows.append({"row": kind, "code": code, "baseline": code_dir is not None, "load_start": round(load0, 2),
                         "occluder": config["occluder"], "workers": dask or w, "frames": res["frames"],
                         "wall_s": round(res["wall_s"], 2), "frames_per_s": round(res["frames"] / res["wall_s"], 1),
                         "cpu_s": round(res["cpu_s"], 1),
                         "cpu_s_per_1000": round(1000 * res["cpu_s"] / res["frames"], 3),
                         "rss_main_mib": round(res["rss_main_mib"]), "rss_worker_mib": round(res["rss_worker_mib"]),
                         "load_avg": round(os.getloadavg()[0], 2),
                         "stage_pct": {k: round(100 * t.get(k, 0.0) / max(total, 1e-9), 1) for k in STAGES},
                         "summary": res["summary"], "bytes": res["bytes"], "out": out})
        ref = next((r for r in rows if r["occluder"] == "full"), None)
        for i, r in enumerate(rows):
            r["agreement"] = flag_agreement(r["out"], ref["out"]) if ref else {}
            if args.baseline and not r["baseline"] and i and rows[i - 1]["baseline"]:
                r["same_arrays"] = same_arrays(r["out"], rows[i - 1]["out"])
    finally:
        if not args.keep:
            shutil.rmtree(out_dir, ignore_errors=True)

    print(f"\n{'row':>6} {'code':>16} {'occluder':>8} {'workers':>8} {'frames':>7} {'wall s':>7} {'frames/s':>9} "
          f"{'cpu s':>6} {'cpu-s/1k fr':>11} {'RSS main':>8} {'RSS wkr':>7} {'load':>11} {'flags=':>8} {'same':>5}  "
          + " ".join(f"{k:>10}" for k in STAGES))
    for r in rows:
        ag = r.get("agreement", {}).get("flags_identical_pct")
        same = {True: "yes", False: "NO"}.get(r.get("same_arrays"), "-")
        print(f"{r['row']:>6} {r['code']:>16} {r['occluder']:>8} {str(r['workers']):>8} {r['frames']:>7} "
              f"{r['wall_s']:>7.1f} {r['frames_per_s']:>9.0f} {r['cpu_s']:>6.1f} {r['cpu_s_per_1000']:>11.3f} "
              f"{r['rss_main_mib']:>6}MB {r['rss_worker_mib']:>5}MB {r['load_start']:>5.2f}-{r['load_avg']:<5.2f} "
              f"{(f'{ag:.3f}%' if ag is not None else '-'):>8} {same:>5}  "
              + " ".join(f"{r['stage_pct'][k]:>9.1f}%" for k in STAGES))
    if ref:
        for r in rows:
            a = r["agreement"]
            if a:
                print(f"{r['row']} {r['workers']} vs {ref['row']} {ref['workers']}: "
                      f"{a['flags_identical_pct']:.3f} % identical visibility flags (worst sequence "
                      f"{a['worst_sequence_pct']:.3f} %), {a['counts_identical_pct']:.3f} % identical camera counts")
    best = max(rows, key=lambda r: r["frames_per_s"])
    per_core = 1000 / min(r["cpu_s_per_1000"] for r in rows)
    print(f"\n8 M frames at {best['frames_per_s']:.0f} frames/s ({best['row']}, {best['workers']} workers): "
          f"{8e6 / best['frames_per_s'] / 3600:.2f} h on this machine; at {per_core:.0f} frames per CPU-second "
          f"(the best row), 2 cores: {8e6 / (2 * per_core) / 3600:.2f} h, 64 cores: {8e6 / (64 * per_core) / 3600:.2f} h "
          f"(if every core is busy and nothing else limits)")
    s = rows[0]["summary"]
    print(f"occluded {s['occluded_pct']} %, longest gap {s['longest_gap_frames']} frames, most occluded "
          f"{s['most_occluded']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
