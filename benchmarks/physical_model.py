"""What each effect of the physical visibility model (issue 14) does, one at a time, on one motion sample.

    python benchmarks/physical_model.py [--reference sfu squat ...] [--motions PATH ...] [--max-motions 8]
                                        [--window 240] [--rig rig8] [--params fitted.yaml] [--json OUT]

Rows: the centre ray (the model before issue 14), then each effect alone on top of it -- the marker sphere
(5 rays, 3 must get through), the normal-angle limit (90, 80, 60 degrees), the floor, 2D merging (2 px), flicker
(fitted to the references' short gaps by :func:`occlu.visibility.physical.fit_flicker`) --, the physical defaults
(``--sim-params physical``) and, with ``--params``, a fitted parameter file. Per row: the ray tracing's cost
(ms per frame, one thread, best of 2, the sample's posed frames), the share of marker-frames lost, and
kl-select's KL (per marker, gap durations, occluded ratio) averaged over the references (each compared at its
own frame rate, as ``cmu-occlu calibrate`` does). The sample is posed once (:class:`occlu.analysis.calibrate.Sample`).
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", nargs="+", default=["sfu", "squat", "rolling", "shoulder", "coda_gait",
                                                        "flicker_gait"])
    ap.add_argument("--motions", nargs="+", default=[str(SHARED / "cmu"), str(SHARED / "cmu-iclone")])
    ap.add_argument("--max-motions", type=int, default=8)
    ap.add_argument("--window", type=int, default=240)
    ap.add_argument("--rig", default="rig8")
    ap.add_argument("--params", default=None, help="a fitted parameter YAML (its own rig family)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import numba

    numba.set_num_threads(1)
    from dataclasses import replace

    from occlu.analysis.calibrate import CalibrateConfig, Sample, _load_refs, score_many
    from occlu.visibility.physical import SimParams, fit_flicker, load_sim_params

    refs = _load_refs(args.reference)
    fitted = load_sim_params(args.params) if args.params else None
    rigs = sorted({args.rig} | set(fitted.layouts if fitted else ()))
    cfg = CalibrateConfig(references=args.reference, rigs=rigs, motions=args.motions, max_motions=args.max_motions,
                          window=args.window, seed=args.seed)
    t0 = time.perf_counter()
    sample = Sample(cfg)
    print(f"{len(sample.posed)} sequences, {sample.frames} frames at {cfg.fps:g} Hz posed in "
          f"{time.perf_counter() - t0:.1f} s; load average {os.getloadavg()[0]:.2f}")
    base = SimParams(layouts=(args.rig,))
    flick = fit_flicker(list(refs.values()))
    rows = [("centre ray (before issue 14)", base),
            ("+ sphere: 5 rays, 3 must pass", base.with_marker(rays=5, min_fraction=0.6)),
            ("+ normal angle <= 90", base.with_marker(max_normal_angle_deg=90.0)),
            ("+ normal angle <= 80", base.with_marker(max_normal_angle_deg=80.0)),
            ("+ normal angle <= 60", base.with_marker(max_normal_angle_deg=60.0)),
            ("+ floor", base.with_marker(floor=True)),
            ("+ 2D merge 2 px", replace(base, merge_px=2.0)),
            (f"+ flicker fitted (rate {flick.rate:g}/s, median {1000 * flick.median_s:.1f} ms, "
             f"sigma {flick.sigma:g})", replace(base, flicker=flick)),
            ("physical defaults", replace(SimParams.physical(), layouts=(args.rig,)))]
    if fitted is not None:
        rows.append((f"fitted ({args.params}; rigs {', '.join(fitted.layouts)})", fitted))
    out = []
    for label, p in rows:
        best = None
        for _ in range(2):
            sample._counts.clear()
            t = time.perf_counter()
            for i in range(len(sample.posed)):
                sample.counts(i, sample.rig_of(i, sample.family(p)), p.marker, p.merge_px)
            dt = time.perf_counter() - t
            best = dt if best is None else min(best, dt)
        caps = sample.visible(p)
        lost = 1 - np.mean(np.concatenate([c.visible.ravel() for c in caps]))
        sc = score_many(refs, lambda rate: sample.visible(p, rate), cfg.eps)
        mean = {k: float(np.mean([r[k] for r in sc.values() if r.get(k) is not None]))
                for k in ("kl_marker", "kl_gap", "kl_ratio")}
        row = {"model": label, "ms_per_frame": 1000 * best / sample.frames, "lost_pct": 100 * float(lost), **mean,
               "per_reference": sc}
        out.append(row)
        print(f"{label:<64} {row['ms_per_frame']:6.3f} ms/frame  lost {row['lost_pct']:5.2f} %  "
              f"KL marker {mean['kl_marker']:.3f}  gap {mean['kl_gap']:.3f}  ratio {mean['kl_ratio']:.3f}")
    print("\n| model | trace ms/frame (1 thread) | lost % | KL marker | KL gap | KL ratio | sfu marker / gap |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in out:
        s = r["per_reference"].get("sfu")
        sfu = f"{s['kl_marker']:.3f} / {s['kl_gap']:.3f}" if s else "–"
        print(f"| {r['model']} | {r['ms_per_frame']:.3f} | {r['lost_pct']:.2f} | {r['kl_marker']:.3f} | "
              f"{r['kl_gap']:.3f} | {r['kl_ratio']:.3f} | {sfu} |")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
