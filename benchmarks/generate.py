"""End-to-end generation benchmark: read → retarget → skin → markers → visibility → corruption → HDF5.

    python benchmarks/generate.py [--motions PATH ...] [--layout rig8] [--workers 1,2] [--max-files N]
                                  [--fps F] [--profile N] [--keep DIR] [--json OUT]

Default motions: the CMU BVH in ../shared/data/bvh (cmu/ and cmu-iclone/). For every worker count it runs
``occlu.pipeline.generate.generate`` into a temporary folder (never the repository) and prints wall-clock frames/s of the
whole call (planning and the final HDF5 merge included) and the share of each stage; with several workers the
stage seconds are summed over the workers (CPU-seconds). ``--profile N`` runs the one-worker case under cProfile
and prints the N most expensive functions (cumulative). The machine's load average is printed too: other
processes on the same cores slow everything down.
"""
from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import shutil
import sys
import tempfile
import time
from pathlib import Path

from occlu.pipeline.generate import GenerateConfig, expand_motions, generate

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"
STAGES = ("plan", "read", "retarget", "skin", "markers", "visibility", "corruption", "write", "merge")


def run_once(config: GenerateConfig, workers: int, out_dir: Path, profile: int = 0):
    out = out_dir / f"bench-w{workers}.h5"
    if out.exists():
        out.unlink()
    timings: dict[str, float] = {}
    prof = cProfile.Profile() if profile else None
    cpu0 = _cpu()
    t0 = time.perf_counter()
    if prof:
        prof.enable()
    try:
        summary = generate(config, out, workers=workers, quiet=True, force=True, timings=timings)
    except TypeError:  # an older occlu without per-stage timings (for before/after comparisons)
        summary = generate(config, out, workers=workers, quiet=True, force=True)
    if prof:
        prof.disable()
    wall = time.perf_counter() - t0
    timings["cpu_s"] = _cpu() - cpu0
    if prof:
        print(f"\n--- cProfile, {workers} worker(s), top {profile} by cumulative time ---")
        pstats.Stats(prof, stream=sys.stdout).sort_stats("cumulative").print_stats(profile)
    return summary, timings, wall, out


def _cpu() -> float:
    """CPU seconds of this process and its finished children (workers are joined when generate returns)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motions", nargs="*", default=[str(SHARED / "cmu"), str(SHARED / "cmu-iclone")])
    ap.add_argument("--layout", default="rig8")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--max-files", type=int, default=None, help="only the first N motion files")
    ap.add_argument("--fps", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--occlusion", default="both")
    ap.add_argument("--profile", type=int, default=0, help="cProfile the 1-worker run, print top N")
    ap.add_argument("--keep", default=None, help="keep the output files in this folder (not the repository!)")
    ap.add_argument("--json", default=None, help="write the results as JSON")
    args = ap.parse_args(argv)

    files = expand_motions(args.motions)
    if args.max_files:
        files = files[: args.max_files]
    config = GenerateConfig(layouts=[args.layout], motions=files, fps=args.fps, seed=args.seed,
                            occlusion=args.occlusion)
    out_dir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench-generate-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    print(f"{len(files)} motion files, layout {args.layout}, occlusion {args.occlusion}, cpu_count {os.cpu_count()}, "
          f"load average before {os.getloadavg()[0]:.2f}")
    rows = []
    try:
        generate(GenerateConfig(**{**config.__dict__, "motions": files[:1]}), out_dir / "warm.h5", quiet=True,
                 force=True)  # numba compile / cache load, bank load
        for w in [int(x) for x in args.workers.split(",")]:
            summary, timings, wall, out = run_once(config, w, out_dir, args.profile if w == 1 else 0)
            frames = summary["frames"]
            cpu = timings.pop("cpu_s")
            total = sum(timings.values())
            rows.append({"workers": w, "frames": frames, "wall_s": round(wall, 2),
                         "frames_per_s": round(frames / wall, 1), "cpu_s": round(cpu, 1),
                         "frames_per_cpu_s": round(frames / cpu, 1), "load_avg": round(os.getloadavg()[0], 2),
                         "stage_s": {k: round(timings.get(k, 0.0), 3) for k in STAGES},
                         "stage_pct": {k: round(100 * timings.get(k, 0.0) / max(total, 1e-9), 1) for k in STAGES},
                         "summary": summary, "bytes": out.stat().st_size})
    finally:
        if not args.keep:
            shutil.rmtree(out_dir, ignore_errors=True)

    print(f"\n{'workers':>7} {'frames':>8} {'wall s':>7} {'frames/s':>9} {'cpu s':>6} {'fr/cpu-s':>8} {'load':>5}  "
          + " ".join(f"{k:>10}" for k in STAGES))
    for r in rows:
        print(f"{r['workers']:>7} {r['frames']:>8} {r['wall_s']:>7.1f} {r['frames_per_s']:>9.0f} {r['cpu_s']:>6.1f} "
              f"{r['frames_per_cpu_s']:>8.0f} {r['load_avg']:>5.2f}  "
              + " ".join(f"{r['stage_pct'][k]:>9.1f}%" for k in STAGES))
    best = max(rows, key=lambda r: r["frames_per_s"])
    print(f"\n8 M frames at {best['frames_per_s']:.0f} frames/s ({best['workers']} workers): "
          f"{8e6 / best['frames_per_s'] / 3600:.1f} h")
    s = rows[0]["summary"]
    print(f"occluded {s['occluded_pct']} %, longest gap {s['longest_gap_frames']} frames, most occluded "
          f"{s['most_occluded']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
