"""The body-shape prior of the subject calibration, side by side with the calibration without it, in one run.

    .venv/bin/python benchmarks/shape_prior.py [--synthetic test.h5] [--leave-body-out] [FILES ...]

Real captures (default: every shared capture the solver gets a skeleton for: production-set labels for the network,
or labels the packaged layouts name): the whole `mocap-solve` solve (``--fill auto``) without and with the prior,
and the skeleton's residual on the measured samples (mm: mean / median / 95th percentile) -- how well the
calibrated skeleton carries the markers it was fitted to. With ``--synthetic`` (a file of ``cmu-occlu generate``):
the capture-level solve of every sequence without and with the prior, JPE (cm), JOE over the marker-constrained
joints (degrees), and what is left of each after removing one constant per joint and take (the gauge part,
benchmarks/capture_gauge.py). ``--leave-body-out`` builds each synthetic sequence's prior without the bank body that
sequence was generated on (the body is then one the prior has never seen, as a real subject is).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from capture_gauge import decompose  # noqa: E402
from gapfill import default_files, network, network_match  # noqa: E402
from occlu.core.capture import Capture  # noqa: E402
from occlu.formats import load_capture  # noqa: E402
from solver.capture import shape_prior  # noqa: E402
from solver.capture.kinematic import KinematicConfig  # noqa: E402
from solver.capture.matching import match_markers  # noqa: E402
from solver.capture.take import solve_take, summarise_take  # noqa: E402

DATA = REPO.parent / "shared" / "data"


def residual(sol) -> tuple[float, float, float]:
    """The skeleton's residual on the measured samples (mm: mean, median, p95), as the take summary gives it."""
    s = summarise_take(sol)
    return s["residual_mm_mean"], s["residual_mm_median"], s["residual_mm_p95"]


def real_rows(files, model, ck) -> list[str]:
    rows = []
    for path in files:
        try:
            cap = load_capture(path)
        except Exception as err:  # unreadable shared files are listed, not fatal
            print(f"{path.name}: skipped ({err})", file=sys.stderr)
            continue
        match = network_match(cap)
        out = {}
        for on in (False, True):
            t0 = time.perf_counter()
            sol = solve_take(cap, model=model if match else None, checkpoint=ck if match else None, match=match,
                             shape_prior=on)
            if sol.skeleton_source != "kinematic":
                break
            out[on] = (residual(sol), time.perf_counter() - t0,
                       (sol.info.get("calibration") or {}).get("shape_prior"))
        if len(out) < 2:
            print(f"{path.name}: no skeleton (classical fills only)", file=sys.stderr)
            continue
        (r0, s0, _), (r1, s1, sp) = out[False], out[True]
        rel = path.relative_to(DATA) if path.is_relative_to(DATA) else path
        rows.append(f"| {rel} | {'network' if match else 'layouts'} | {sp['layout'] if sp else '-'} "
                    f"({sp['landmarks'] if sp else 0}) | {r0[0]:.1f} / {r0[1]:.1f} / {r0[2]:.1f} | "
                    f"{r1[0]:.1f} / {r1[1]:.1f} / {r1[2]:.1f} | {s0:.1f} / {s1:.1f} |")
        print(rows[-1], file=sys.stderr, flush=True)
    return rows


def synthetic_rows(path: Path, model, ck, leave_body_out: bool) -> list[str]:
    from occlu.formats.hdf5 import open_file
    from solver.data import read_frames, read_info
    from solver.evaluate import constrained_joints

    info = read_info(path)
    names = list(info.marker_names)
    idx = [info.joint_names.index(n) for n in constrained_joints(info.joint_names, names)]
    sums = {False: [], True: []}
    original = shape_prior.gaussian
    with open_file(str(path)) as f:
        for i in range(info.n_sequences):
            a, b = info.ranges([i])[0]
            fr = read_frames(f, a, b)
            body = json.loads(info.sequences["body"][i]).get("bank_name") if "body" in info.sequences else None
            pos = np.where(fr["visible"][..., None], fr["observed"], np.nan).astype(np.float64)
            fps = float(info.sequences["fps"][i]) if "fps" in info.sequences else 120.0
            cap = Capture(marker_names=names, positions=pos, visible=fr["visible"], fps=fps, source=str(path))
            truth = fr["joints"].astype(np.float64), fr["joint_rotations"].astype(np.float64)
            for on in (False, True):
                if on and leave_body_out and body:
                    shape_prior.gaussian = lambda *a, **k: original(*a, **k, exclude_bodies=(body,))
                try:
                    sol = solve_take(cap, model=model, checkpoint=ck, match=match_markers(cap, ck["marker_names"]),
                                     shape_prior=on)
                finally:
                    shape_prior.gaussian = original
                sums[on].append(decompose(sol.joints, sol.rotations, *truth))
            d0, d1 = sums[False][-1], sums[True][-1]
            print(f"{info.sequences['name'][i]}: JPE {d0['jpe'].mean():.2f} -> {d1['jpe'].mean():.2f} cm, "
                  f"constrained JOE {d0['joe'][idx].mean():.1f} -> {d1['joe'][idx].mean():.1f}", file=sys.stderr,
                  flush=True)
    rows = []
    for on in (False, True):
        m = {k: np.mean([r[k] for r in sums[on]], axis=0) for k in sums[on][0]}
        rows.append(f"| {'with' if on else 'without'} | {m['jpe'].mean():.2f} | {m['jpe_const'].mean():.2f} | "
                    f"{m['joe'][idx].mean():.1f} | {m['joe_const'][idx].mean():.1f} | {m['joe'].mean():.1f} |")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path, help="real captures (default: every shared capture)")
    ap.add_argument("--synthetic", type=Path, default=None, help="a generated HDF5 file")
    ap.add_argument("--leave-body-out", action="store_true",
                    help="--synthetic: each sequence's prior without the bank body it was generated on")
    ap.add_argument("--no-real", action="store_true", help="only the synthetic part")
    a = ap.parse_args(argv)
    model, ck = network()  # the packaged model on the CPU, loaded once (network_match uses the same)
    cfg = KinematicConfig()
    print("# The body-shape prior, without and with, one run\n")
    print(f"command: {' '.join(['benchmarks/shape_prior.py', *(argv if argv is not None else sys.argv[1:])])}; "
          f"floor {cfg.shape_floor * 1000:g} mm (landmarks), {cfg.shape_bone_floor * 1000:g} mm (bones), "
          f"Student-t nu {cfg.shape_nu:g}\n")
    if not a.no_real:
        rows = real_rows(a.files or default_files(), model, ck)
        print("## Real captures: the skeleton's residual on the measured samples (mm, mean / median / p95)\n")
        print("| capture | skeleton from | prior's layout (landmarks) | without | with | solve s without / with |")
        print("|---|---|---|---:|---:|---:|")
        print("\n".join(rows) + "\n")
    if a.synthetic:
        rows = synthetic_rows(a.synthetic, model, ck, a.leave_body_out)
        print(f"## Synthetic: {a.synthetic.name}" + (", each sequence's own body left out of the prior"
                                                      if a.leave_body_out else "") + "\n")
        print("| shape prior | JPE cm | JPE cm, constant per joint removed | constrained JOE ° | the same, constant "
              "removed | JOE ° (all joints) |")
        print("|---|---:|---:|---:|---:|---:|")
        print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
