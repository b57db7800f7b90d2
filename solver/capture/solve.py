"""Solving one capture: the network over every frame of a matched take (:func:`solve_capture`) into a
:class:`Solved`, and its summary (:func:`summarise`, :func:`format_summary`).

The steps of ``mocap-solve INPUT OUTPUT.bvh``: match the labels (:mod:`solver.capture.matching`), solve, optionally
smooth (:mod:`solver.capture.smoothing`), summarise, write the outputs (:mod:`solver.capture.outputs`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from occlu.core.capture import Capture
from occlu.core.errors import InputError
from solver.capture.matching import MarkerMatch, model_layout
from solver.capture.segments import find_cuts
from solver.capture.smoothing import SMOOTH_SIGMA_S, smooth_positions, smooth_rotations

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "default_model.pt"


def default_model_path() -> Path:
    """The packaged default model; InputError when it is not installed."""
    if not DEFAULT_MODEL.exists():
        raise InputError(DEFAULT_MODEL, None, "no packaged default model is installed; pass --model PATH "
                                              "(train one with `mocap-solve train`)")
    return DEFAULT_MODEL


@dataclass
class Solved:
    """A solved take, in the model's layout, metres, world Z-up."""

    joints: np.ndarray  # (T, J, 3)
    joint_rotations: np.ndarray  # (T, J, 3, 3) global, relative to the model's rest pose
    markers: np.ndarray  # (T, M, 3) predicted, every model marker
    observed: np.ndarray  # (T, M, 3) input, NaN where missing
    visible: np.ndarray  # (T, M)
    fps: float
    joint_names: list[str]
    joint_parents: np.ndarray
    marker_names: list[str]
    rest_positions: np.ndarray  # (J, 3) rest joint positions of the model's body
    capture: Capture
    match: MarkerMatch
    smoothed: bool = False
    info: dict = field(default_factory=dict)


def solve_capture(model, checkpoint: dict, capture: Capture, match: MarkerMatch, *, device=None,
                  batch_size: int = 256, progress: bool = False, smooth: bool = False,
                  smooth_sigma_s: float = SMOOTH_SIGMA_S, precision: str | None = None) -> Solved:
    """Run the solver over every frame of ``capture`` (a progress bar over frames when ``progress``);
    ``precision``: the network's number format (:func:`solver.infer.solve`)."""
    from tqdm import tqdm

    from solver.capture.animation import rest_joint_positions
    from solver.infer import solve

    obs, vis = model_layout(capture, match)
    if not vis.any():
        raise InputError(capture.source, "markers", "no matched marker is visible in any frame: nothing to solve")
    t = len(obs)
    j = model.n_joints
    joints = np.empty((t, j, 3), np.float32)
    rots = np.empty((t, j, 3, 3), np.float32)
    markers = np.empty(obs.shape, np.float32)
    if model.config.context:  # the whole take in one call: each frame reads its neighbours
        joints[:], rots[:], markers[:] = solve(model, obs, vis, batch_size=batch_size, device=device,
                                               precision=precision, fps=float(capture.fps), progress=progress)
    else:
        with tqdm(total=t, disable=not progress, desc="solve", unit="frame") as bar:
            for s in range(0, t, batch_size):
                e = min(t, s + batch_size)
                joints[s:e], rots[s:e], markers[s:e] = solve(model, obs[s:e], vis[s:e], batch_size=batch_size,
                                                             device=device, precision=precision)
                bar.update(e - s)
    joints_d, rots_d = joints.astype(np.float64), rots.astype(np.float64)
    if smooth:
        sigma = smooth_sigma_s * float(capture.fps)
        cuts = find_cuts(obs, vis, float(capture.fps))   # not across a jump
        rots_d = smooth_rotations(rots_d, sigma, cuts)
        joints_d = smooth_positions(joints_d, sigma, cuts)
    parents = np.asarray(checkpoint["joint_parents"], dtype=np.int64)
    rest = rest_joint_positions(np.asarray(checkpoint["rest_offsets"], dtype=np.float64), parents)
    empty = int((vis.sum(1) == 0).sum())
    return Solved(joints_d, rots_d, markers.astype(np.float64), obs.astype(np.float64), vis, float(capture.fps),
                  list(checkpoint["joint_names"]), parents, list(match.model_names), rest, capture, match,
                  smoothed=smooth, info={"frames_without_markers": empty})


def summarise(solved: Solved) -> dict:
    """Frames, gaps (missing samples of the model's markers, incl. markers the file lacks) and how many of them
    got a prediction, and the residual |measured - predicted| on visible samples (mm)."""
    vis = solved.visible
    t, m = vis.shape
    have = solved.match.column >= 0
    gaps = ~vis
    finite = np.isfinite(solved.markers).all(-1)
    n_gap = int(gaps.sum())
    n_gap_matched = int(gaps[:, have].sum())
    res = np.linalg.norm(solved.markers - solved.observed, axis=-1)[vis] * 1000.0
    return {
        "frames": t,
        "fps": solved.fps,
        "model_markers": m,
        "matched_markers": int(have.sum()),
        "absent_markers": solved.match.missing,
        "gap_samples": n_gap,
        "gap_samples_matched": n_gap_matched,
        "gap_fraction_matched": n_gap_matched / max(1, t * int(have.sum())),
        "filled_fraction": float((gaps & finite).sum()) / max(1, n_gap),
        "residual_mm_mean": float(res.mean()) if res.size else float("nan"),
        "residual_mm_median": float(np.median(res)) if res.size else float("nan"),
        "residual_mm_p95": float(np.percentile(res, 95)) if res.size else float("nan"),
        "frames_without_markers": solved.info.get("frames_without_markers", 0),
        "smoothed": solved.smoothed,
    }


def format_summary(s: dict) -> str:
    absent = f" ({len(s['absent_markers'])} absent from the file: {', '.join(s['absent_markers'])})" \
        if s["absent_markers"] else ""
    lines = [
        f"frames: {s['frames']} at {s['fps']:g} Hz; markers matched: {s['matched_markers']} of {s['model_markers']}"
        f"{absent}",
        f"gaps filled: {100 * s['filled_fraction']:.1f} % of {s['gap_samples']} missing samples "
        f"({100 * s['gap_fraction_matched']:.2f} % of the matched markers' samples were gaps)",
        f"residual measured vs predicted (visible samples): mean {s['residual_mm_mean']:.1f} mm, "
        f"median {s['residual_mm_median']:.1f} mm, 95 % {s['residual_mm_p95']:.1f} mm",
    ]
    if s["frames_without_markers"]:
        lines.append(f"warning: {s['frames_without_markers']} frame(s) had no matched marker; their pose is a guess")
    return "\n".join(lines)
