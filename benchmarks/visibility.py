"""Visibility benchmark on the real (embedded) body: numba (BVH refit + trace) vs embree (rebuild + trace).

    python benchmarks/visibility.py [--bvh PATH] [--frames N] [--embree-frames N] [--render PNG] [--lost]

Prints frames/s and rays/s (rays = markers x cameras per frame, before the frustum cull) for 4/8/16 cameras
x 56 markers, both backends measured in the same run, skinning (LBS + normals) timed separately. ``--lost``
lists the markers most often not reconstructable with rig8; ``--render`` writes one frame as a PNG.
Needs the CMU BVH from ../shared/data (or any BVH via --bvh).
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from occlu.body.bank import load_body
from occlu.body.posing import pose_body
from occlu.cameras.rig import load_rig
from occlu.formats import load_motion
from occlu.motion.retarget import retarget
from occlu.visibility import make_visibility, numba_bvh
from occlu.markers.layout import bind_layout, load_layout, place_markers

DEFAULT_BVH = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh" / "cmu" / "131_02.bvh"


def best_of(fn, repeats=3):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bvh", default=str(DEFAULT_BVH))
    ap.add_argument("--frames", type=int, default=1200)
    ap.add_argument("--embree-frames", type=int, default=200)
    ap.add_argument("--leaf", type=int, default=4)
    ap.add_argument("--render", default=None)
    ap.add_argument("--lost", action="store_true")
    a = ap.parse_args()

    import numba
    print(f"threads: numba {numba.get_num_threads()}, cpus {os.cpu_count()}")
    body = load_body(0)
    motion, _ = retarget(load_motion(a.bvh), body.skeleton)
    motion = motion.slice(0, min(a.frames, motion.num_frames))
    T = motion.num_frames
    pose_body(body, motion.slice(0, 2))  # compile
    t0 = time.perf_counter()
    verts, _ = pose_body(body, motion)
    t_skin = time.perf_counter() - t0
    t0 = time.perf_counter()
    placed = bind_layout(load_layout("production56"), body)
    markers, labels = place_markers(placed, verts, body.faces), placed.names
    t_mark = time.perf_counter() - t0
    M = markers.shape[1]
    print(f"body {body.name}: {body.num_vertices} vertices, {body.num_faces} triangles; motion {Path(a.bvh).name}, "
          f"{T} frames; {M} production56 markers")
    print(f"skinning (numba LBS): {t_skin / T * 1e3:.3f} ms/frame ({T / t_skin:.0f} frames/s); "
          f"marker placement: {t_mark / T * 1e3:.3f} ms/frame")
    print()
    print("| cameras | backend | ms/frame | frames/s | rays/s | refit ms/frame | mean cameras/marker | lost % |")
    print("|---|---|---|---|---|---|---|---|")
    results = {}
    for name in ("rig4", "rig8", "rig16"):
        rig = load_rig(name)
        C = rig.num_cameras
        vis = make_visibility("numba", rig, body.rest_vertices, body.faces, leaf_size=a.leaf)
        vis.flags(markers[:4], verts[:4])
        flags = None

        def run():
            nonlocal flags
            flags = vis.flags(markers, verts)
        dt = best_of(run)
        b = vis.bvh
        out = np.empty((T, b.num_nodes, 6), np.float32)
        numba_bvh.refit_frames(verts[:4], b.right, b.count, b.vptr, b.vidx, out[:4])
        dr = best_of(lambda: numba_bvh.refit_frames(verts, b.right, b.count, b.vptr, b.vidx, out))
        counts = flags.sum(-1)
        lost = (counts < rig.min_cameras).mean() * 100
        print(f"| {C} | numba | {dt / T * 1e3:.3f} | {T / dt:,.0f} | {T * M * C / dt:,.0f} | {dr / T * 1e3:.3f} | "
              f"{counts.mean():.2f} | {lost:.1f} |")
        ev = make_visibility("embree", rig, body.rest_vertices, body.faces)
        te = min(a.embree_frames, T)
        ef = None

        def erun():
            nonlocal ef
            ef = ev.flags(markers[:te], verts[:te])
        de = best_of(erun, 1)
        agree = (ef == flags[:te]).mean() * 100
        print(f"| {C} | embree | {de / te * 1e3:.3f} | {te / de:,.0f} | {te * M * C / de:,.0f} | (rebuild) | "
              f"{ef.sum(-1).mean():.2f} | agree {agree:.3f} % |")
        results[name] = (rig, flags)
    rig, flags = results["rig8"]
    counts = flags.sum(-1)
    if a.lost:
        lostf = (counts < rig.min_cameras).mean(0)
        print("\nrig8: markers most often not reconstructable (fraction of frames):")
        for i in np.argsort(-lostf)[:12]:
            print(f"  {labels[i]:>18s}  {lostf[i] * 100:5.1f} %   (mean cameras {counts[:, i].mean():.2f})")
    if a.render:
        from occlu.viz.render import render_visibility_frame

        lost_per_frame = (counts < rig.min_cameras).sum(1)
        f = int(np.argmax(lost_per_frame))
        render_visibility_frame(verts[f], body.faces, rig, markers[f], counts[f], a.render,
                                title=f"{Path(a.bvh).stem} frame {f}, rig8: {lost_per_frame[f]} of {M} markers lost")
        print(f"wrote {a.render} (frame {f})")


if __name__ == "__main__":
    main()
