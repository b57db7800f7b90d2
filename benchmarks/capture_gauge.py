"""How much of the capture-level solve's joint error on synthetic takes is one constant per joint and take.

    .venv/bin/python benchmarks/capture_gauge.py test.h5 [--sequences 1 2 4] [--network-too] [--shape-prior]

For each sequence of a generated HDF5 file (``cmu-occlu generate``), the observed markers go through the capture-level
solve (:func:`solver.capture.take.solve_take`, what `mocap-solve` and `mocap-solve eval --mode capture` do), and
its joints and rotations are compared with the file's ground truth three ways:

- as solved: JPE (cm, mean over frames and joints) and JOE (degrees, geodesic; over the marker-constrained joints
  of :func:`solver.evaluate.constrained_joints`, and per joint);
- after the best constant rotation per joint and take (the oracle ``Q_j`` minimising sum_t |R_j(t) Q_j - R*_j(t)|^2,
  from the ground truth): what is left is the error that changes from frame to frame;
- JPE after the best constant offset per joint and take in that joint's solved frame (the mean of
  ``R_j(t)^T (p*_j(t) - p_j(t))``): what is left once each joint centre is moved by one fixed vector on its bone.

Per joint, the constant rotation is also split into its twist about the bone (the rest direction from the joint to
its first child) and the swing left: which of the two a calibration would have to get right.

A constant per joint and take is what a subject calibration decides and the markers alone do not: where a bone's
frame sits among its markers (a rotation of the frame is absorbed by the calibrated marker offsets) and where the
joint centre sits along a chain whose segments have few markers. The oracle columns are not a result anyone can
get without the ground truth; they say which part of the error a better calibration (a static trial, a body-model
prior) could remove and which part a better per-frame fit would have to.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occlu.core.capture import Capture  # noqa: E402
from occlu.formats.hdf5 import open_file  # noqa: E402
from solver.capture.matching import match_markers  # noqa: E402
from solver.capture.solve import default_model_path  # noqa: E402
from solver.capture.take import solve_take  # noqa: E402
from solver.checkpoint import load_checkpoint  # noqa: E402
from solver.data import read_frames, read_info  # noqa: E402
from solver.evaluate import constrained_joints  # noqa: E402
from solver.infer import solve  # noqa: E402


def angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (degrees) between rotation stacks a and b (..., 3, 3)."""
    m = np.einsum("...ji,...jk->...ik", a, b)
    return np.degrees(np.arccos(np.clip((np.trace(m, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)))


def constant_rotation(r: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(J, 3, 3) per joint the rotation Q minimising sum_t |r_t Q - truth_t|^2 (r, truth: (T, J, 3, 3))."""
    m = np.einsum("tjia,tjib->jab", r, truth)
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., -1] *= d[..., None]
    return u @ vt


def twist_swing(q: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J,) degrees: each rotation ``q`` (J, 3, 3) split into its twist about the unit ``axes`` (J, 3) (the bone's
    direction to its first child, at rest) and the swing that is left (|rotation vector| off the axis)."""
    from scipy.spatial.transform import Rotation

    rv = Rotation.from_matrix(q).as_rotvec()
    tw = np.einsum("ji,ji->j", rv, axes)
    return np.degrees(tw), np.degrees(np.linalg.norm(rv - tw[:, None] * axes, axis=-1))


def bone_axes(offsets: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(J, 3) unit direction from each joint to its first child in the rest pose (z for a joint without one)."""
    out = np.tile([0.0, 0.0, 1.0], (len(parents), 1))
    for c in range(len(parents) - 1, 0, -1):
        p = parents[c]
        if p >= 0 and np.linalg.norm(offsets[c]) > 1e-9:
            out[p] = offsets[c] / np.linalg.norm(offsets[c])
    return out


def decompose(joints, rots, true_joints, true_rots, axes=None) -> dict:
    """The three comparisons of the module docstring for one sequence: per-joint arrays (J,); with ``axes`` (J, 3)
    also the constant rotation's twist about each bone and the swing left (``twist`` / ``swing``, degrees)."""
    q = constant_rotation(rots, true_rots)
    local = np.einsum("tjba,tjb->tja", rots, true_joints - joints)      # truth - solved, in the solved frame
    extra = {}
    if axes is not None:
        tw, sw = twist_swing(q, axes)
        extra = {"twist": np.abs(tw), "swing": sw}
    return {**extra, "joe": angles(rots, true_rots).mean(0),
            "joe_const": angles(np.einsum("tjab,jbc->tjac", rots, q), true_rots).mean(0),
            "jpe": 100.0 * np.linalg.norm(true_joints - joints, axis=-1).mean(0),
            "jpe_const": 100.0 * np.linalg.norm(local - local.mean(0), axis=-1).mean(0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", type=Path, help="a generated HDF5 file")
    ap.add_argument("--sequences", nargs="*", type=int, default=None, help="sequence indices (default: all)")
    ap.add_argument("--network-too", action="store_true", help="also decompose the network alone, frame by frame")
    ap.add_argument("--shape-prior", nargs="?", const="on", default="auto", choices=("off", "on", "auto"),
                    help="the calibration's body-shape prior (as mocap-solve eval --shape-prior; default auto)")
    a = ap.parse_args(argv)
    info = read_info(a.file)
    model, ck = load_checkpoint(default_model_path(), "cpu")
    names = list(info.marker_names)
    cj = constrained_joints(info.joint_names, names)
    idx = [info.joint_names.index(n) for n in cj]
    seqs = list(range(info.n_sequences)) if a.sequences is None else a.sequences
    sums: dict[str, list[dict]] = {"capture solve": [], "network alone": []}
    t0 = time.perf_counter()
    with open_file(str(a.file)) as f:
        for i in seqs:
            s, e = info.ranges([i])[0]
            fr = read_frames(f, s, e)
            fps = float(info.sequences["fps"][i]) if "fps" in info.sequences else 120.0
            pos = np.where(fr["visible"][..., None], fr["observed"], np.nan).astype(np.float64)
            cap = Capture(marker_names=names, positions=pos, visible=fr["visible"], fps=fps, source=str(a.file))
            sol = solve_take(cap, model=model, checkpoint=ck, match=match_markers(cap, ck["marker_names"]),
                             shape_prior=a.shape_prior)
            tj, tr = fr["joints"].astype(np.float64), fr["joint_rotations"].astype(np.float64)
            axes = bone_axes(sol.bone_offsets, np.asarray(sol.joint_parents)) if sol.bone_offsets is not None \
                else None
            sums["capture solve"].append(decompose(sol.joints, sol.rotations, tj, tr, axes))
            if a.network_too:
                nj, nr, _ = solve(model, fr["observed"], fr["visible"], batch_size=512, fps=fps)
                sums["network alone"].append(decompose(nj.astype(np.float64), nr.astype(np.float64), tj, tr))
            d = sums["capture solve"][-1]
            print(f"[{time.perf_counter() - t0:5.0f} s] {info.sequences['name'][i]}: JPE {d['jpe'].mean():.2f} -> "
                  f"{d['jpe_const'].mean():.2f} cm, constrained JOE {d['joe'][idx].mean():.1f} -> "
                  f"{d['joe_const'][idx].mean():.1f} deg", file=sys.stderr, flush=True)
    print(f"# Joint error of the capture-level solve: per frame vs one constant per joint and take\n")
    print(f"file {a.file}, {len(seqs)} sequences, shape prior {a.shape_prior}; JOE over the {len(idx)} "
          f"marker-constrained joints; means over sequences of per-sequence means\n")
    print("| solve | JPE cm | JPE cm, constant offset per joint removed | JOE ° | JOE °, constant rotation per joint "
          "removed |")
    print("|---|---:|---:|---:|---:|")
    for what, rows in sums.items():
        if not rows:
            continue
        m = {k: np.mean([r[k] for r in rows], axis=0) for k in rows[0]}
        print(f"| {what} | {m['jpe'].mean():.2f} | {m['jpe_const'].mean():.2f} | {m['joe'][idx].mean():.1f} | "
              f"{m['joe_const'][idx].mean():.1f} |")
    m = {k: np.mean([r[k] for r in sums["capture solve"]], axis=0) for k in sums["capture solve"][0]}
    print("\nPer joint, capture solve (JPE cm / after; JOE ° / after; the constant rotation's twist about the bone "
          "(mean |twist| over sequences) and the swing left, °):\n")
    print("| joint | JPE | JPE, constant removed | JOE | JOE, constant removed | constant: twist | constant: swing |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for j in idx:
        tw = f"{m['twist'][j]:.1f} | {m['swing'][j]:.1f}" if "twist" in m else "- | -"
        print(f"| {info.joint_names[j]} | {m['jpe'][j]:.2f} | {m['jpe_const'][j]:.2f} | {m['joe'][j]:.1f} | "
              f"{m['joe_const'][j]:.1f} | {tw} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
