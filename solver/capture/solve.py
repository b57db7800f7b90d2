"""`mocap-solve INPUT OUTPUT.bvh`: a real capture in, skeleton animation and gap-filled markers out.

Steps (each a function a test can reach):

1. :func:`match_markers` — the capture's (normalised) labels onto the model's marker names, optionally through a
   user map (:func:`load_marker_map`); model markers the file lacks become occluded, unknown labels are ignored.
2. :func:`solve_capture` — the solver over every frame (progress bar over frames), optional temporal smoothing
   (:func:`smooth_rotations`, :func:`smooth_positions`).
3. :func:`summarise` — frames, gaps filled, measured-vs-predicted residual on visible samples.
4. Outputs, all written to temporary names and renamed only when every one of them is complete
   (:func:`write_outputs`): the BVH (:mod:`solver.capture.animation`), ``--npz`` arrays in the input's world axes
   (:func:`npz_arrays`), ``--filled`` gap-filled C3D (:func:`write_filled_c3d`).
"""
from __future__ import annotations

import math
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from occlu.core.errors import InputError
from occlu.formats.capture import Capture, unit_scale
from occlu.core.marker_names import normalise_label, strip_prefix

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "default_model.pt"
MIN_MATCHED_FRACTION = 0.5
MIN_MATCHED_COUNT = 10
#: default temporal smoothing: Gaussian sigma in seconds
SMOOTH_SIGMA_S = 1.0 / 60.0


# ------------------------------------------------------------------------------------------------ model

def default_model_path() -> Path:
    """The packaged default model; InputError when it is not installed."""
    if not DEFAULT_MODEL.exists():
        raise InputError(DEFAULT_MODEL, None, "no packaged default model is installed; pass --model PATH "
                                              "(train one with `mocap-solve train`)")
    return DEFAULT_MODEL


# ------------------------------------------------------------------------------------------------ matching

@dataclass
class MarkerMatch:
    """How the capture's columns feed the model's markers."""

    model_names: list[str]
    column: np.ndarray  # (M_model,) capture column per model marker, -1 where the file lacks it
    matched: list[tuple[str, str]]  # (file label, model name)
    unknown: list[str]  # file labels the model does not know (ignored)
    duplicates: list[str]  # file labels that map onto a model marker already taken (ignored)

    @property
    def missing(self) -> list[str]:
        return [n for n, c in zip(self.model_names, self.column) if c < 0]

    @property
    def n_matched(self) -> int:
        return int((self.column >= 0).sum())


def load_marker_map(path: str | os.PathLike) -> dict[str, str]:
    """A YAML map ``file label -> model marker name``: either a plain mapping or ``{markers: {...}}``.

    Keys are compared without subject prefixes and case-insensitively.
    """
    import yaml

    p = Path(path)
    if not p.exists():
        raise InputError(p, None, "file not found")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        raise InputError(p, where, "not valid YAML") from None
    if isinstance(data, dict) and "markers" in data:
        data = data["markers"]
    if not isinstance(data, dict) or not data:
        raise InputError(p, "markers", "expected a mapping 'file label: model marker name'")
    out = {}
    for k, v in data.items():
        if not isinstance(v, str) or not str(k).strip():
            raise InputError(p, str(k), "each entry must map a label to a marker name (a string)")
        out[strip_prefix(str(k)).upper()] = v.strip()
    return out


def match_markers(capture: Capture, model_names, marker_map: dict[str, str] | None = None, *,
                  min_fraction: float = MIN_MATCHED_FRACTION, min_count: int = MIN_MATCHED_COUNT,
                  map_path: str | None = None) -> MarkerMatch:
    """Match the capture's labels to ``model_names`` (aliases through :mod:`occlu.core.marker_names`).

    Raises InputError listing what matched when fewer than ``max(min_count, min_fraction * M)`` model markers
    (capped at M) are found, or when a map entry names a marker the model does not have.
    """
    model_names = list(model_names)
    index = {n.upper(): i for i, n in enumerate(model_names)}
    if marker_map:
        bad = sorted({v for v in marker_map.values() if v.upper() not in index})
        if bad:
            raise InputError(map_path, "markers", f"not markers of the model: {', '.join(bad)}")
    column = np.full(len(model_names), -1, dtype=np.int64)
    matched, unknown, dup = [], [], []
    for k, (label, name) in enumerate(zip(capture.labels, capture.marker_names)):
        target = None
        if marker_map:
            target = marker_map.get(strip_prefix(label).upper()) or marker_map.get(name.upper())
        if target is None:
            target = normalise_label(label)
        i = index.get(target.upper())
        if i is None:
            unknown.append(label)
        elif column[i] >= 0:
            dup.append(label)
        else:
            column[i] = k
            matched.append((label, model_names[i]))
    need = min(len(model_names), max(min_count, math.ceil(min_fraction * len(model_names))))
    match = MarkerMatch(model_names, column, matched, unknown, dup)
    if match.n_matched < need:
        got = ", ".join(m for _, m in matched) or "none"
        raise InputError(capture.source, "marker labels",
                         f"only {match.n_matched} of the model's {len(model_names)} markers found (need {need}); "
                         f"matched: {got}; use --marker-map for other label conventions")
    return match


def model_layout(capture: Capture, match: MarkerMatch) -> tuple[np.ndarray, np.ndarray]:
    """(observed (T, M, 3) float32 NaN where missing, visible (T, M)) in the model's marker order."""
    t, m = capture.n_frames, len(match.model_names)
    obs = np.full((t, m, 3), np.nan, dtype=np.float32)
    vis = np.zeros((t, m), dtype=bool)
    have = match.column >= 0
    obs[:, have] = capture.positions[:, match.column[have]]
    vis[:, have] = capture.visible[:, match.column[have]]
    obs[~vis] = np.nan
    return obs, vis


# ------------------------------------------------------------------------------------------------ smoothing

def smooth_rotations(rotations: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing over time (axis 0) of (T, J, 3, 3) rotations: quaternions made sign-continuous
    (hemisphere alignment frame to frame), filtered, renormalised."""
    r = np.asarray(rotations, dtype=np.float64)
    if sigma_frames <= 0 or len(r) < 2:
        return r.copy()
    t, j = r.shape[:2]
    q = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat().reshape(t, j, 4)
    flip = np.sign(np.einsum("tjk,tjk->tj", q[1:], q[:-1]))
    flip[flip == 0] = 1.0
    sign = np.concatenate([np.ones((1, j)), np.cumprod(flip, axis=0)])
    q = q * sign[..., None]
    q = gaussian_filter1d(q, sigma_frames, axis=0, mode="nearest")
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(t, j, 3, 3)


def smooth_positions(positions: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing over time (axis 0) of finite (T, ...) positions."""
    p = np.asarray(positions, dtype=np.float64)
    if sigma_frames <= 0 or len(p) < 2:
        return p.copy()
    return gaussian_filter1d(p, sigma_frames, axis=0, mode="nearest")


# ------------------------------------------------------------------------------------------------ solving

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
                  batch_size: int = 1024, progress: bool = False, smooth: bool = False,
                  smooth_sigma_s: float = SMOOTH_SIGMA_S) -> Solved:
    """Run the solver over every frame of ``capture`` (a progress bar over frames when ``progress``)."""
    from tqdm import tqdm

    from solver.capture.animation import rest_joint_positions
    from solver.infer import solve

    obs, vis = model_layout(capture, match)
    t = len(obs)
    j = model.n_joints
    joints = np.empty((t, j, 3), np.float32)
    rots = np.empty((t, j, 3, 3), np.float32)
    markers = np.empty(obs.shape, np.float32)
    with tqdm(total=t, disable=not progress, desc="solve", unit="frame") as bar:
        for s in range(0, t, batch_size):
            e = min(t, s + batch_size)
            joints[s:e], rots[s:e], markers[s:e] = solve(model, obs[s:e], vis[s:e], batch_size=batch_size,
                                                         device=device)
            bar.update(e - s)
    joints_d, rots_d = joints.astype(np.float64), rots.astype(np.float64)
    if smooth:
        sigma = smooth_sigma_s * float(capture.fps)
        rots_d = smooth_rotations(rots_d, sigma)
        joints_d = smooth_positions(joints_d, sigma)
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


# ------------------------------------------------------------------------------------------------ axes

def _z_up_to_file(up_axis: str) -> np.ndarray:
    """3x3 A with file_vector = A @ z_up_vector (inverse of occlu.formats.capture.to_z_up)."""
    up = (up_axis or "Z").upper().lstrip("+")
    if up == "Z":
        return np.eye(3)
    if up == "Y":  # to_z_up: (x, y, z) -> (x, -z, y); inverse (X, Y, Z) -> (X, Z, -Y)
        return np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    if up == "-Y":  # to_z_up: (x, y, z) -> (x, z, -y); inverse (X, Y, Z) -> (X, -Z, Y)
        return np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    raise ValueError(f"unsupported up axis {up_axis!r}")


def npz_arrays(solved: Solved) -> dict[str, np.ndarray]:
    """The ``--npz`` arrays in the input's world axes (metres)."""
    a = _z_up_to_file(solved.capture.up_axis)
    return {
        "joints": (solved.joints @ a.T).astype(np.float32),
        "joint_rotations": (a @ solved.joint_rotations @ a.T).astype(np.float32),
        "markers": (solved.markers @ a.T).astype(np.float32),
        "observed": (solved.observed @ a.T).astype(np.float32),
        "visible": solved.visible.copy(),
        "joint_names": np.array(solved.joint_names),
        "joint_parents": np.asarray(solved.joint_parents, dtype=np.int64),
        "marker_names": np.array(solved.marker_names),
        "fps": np.float64(solved.fps),
        "up_axis": np.array(solved.capture.up_axis),
    }


# ------------------------------------------------------------------------------------------------ filled C3D

def _prefix(labels) -> str:
    """The subject prefix the labels share ('Subject:' in 'Subject:ARIEL'), or ''."""
    pre = {str(lab).rsplit(":", 1)[0] + ":" if ":" in str(lab) else "" for lab in labels}
    return pre.pop() if len(pre) == 1 else ""


def filled_points(solved: Solved) -> tuple[np.ndarray, list[str]]:
    """(T, N, 3) metres Z-up with gaps of the model's markers filled, columns = the capture's columns then the
    model markers the file lacks; their labels (the input's labels, new ones with the input's subject prefix)."""
    cap, match = solved.capture, solved.match
    pts = cap.positions.copy()
    for i, col in enumerate(match.column):
        if col >= 0:
            gap = ~cap.visible[:, col]
            pts[gap, col] = solved.markers[gap, i]
    absent = [i for i, c in enumerate(match.column) if c < 0]
    if absent:
        pts = np.concatenate([pts, solved.markers[:, absent]], axis=1)
    pre = _prefix(cap.labels)
    labels = list(cap.labels) + [pre + solved.marker_names[i] for i in absent]
    return pts, labels


def write_filled_c3d(path: str | os.PathLike, solved: Solved) -> None:
    """The gap-filled markers as C3D (written to ``path`` directly; use :func:`write_outputs` for atomicity).

    A C3D input is copied (every parameter, analog data, unrelated points) and only the gaps of matched markers
    are replaced, in the file's own units and axes; markers the file lacked are appended. Other inputs give a new
    C3D with the input's labels, rate, units and up axis.
    """
    import ezc3d

    cap, match = solved.capture, solved.match
    a = _z_up_to_file(cap.up_axis)
    scale = unit_scale(cap.units, cap.source, "units")
    src = Path(cap.source)
    absent = [i for i, c in enumerate(match.column) if c < 0]
    pre = _prefix(cap.labels)
    if src.suffix.lower() == ".c3d" and src.exists():
        from occlu.formats.c3d import _labels

        c = ezc3d.c3d(str(src))
        raw = np.array(c["data"]["points"], dtype=np.float64)  # (4, N, F)
        raw_labels = _labels(c["parameters"]["POINT"])
        where = {}
        for r, lab in enumerate(raw_labels[: raw.shape[1]]):
            where.setdefault(lab, r)
        res = c["data"].get("meta_points", {}).get("residuals")
        res = np.array(res, dtype=np.float64) if res is not None and np.size(res) else \
            np.zeros((1, raw.shape[1], raw.shape[2]))
        for i, col in enumerate(match.column):
            if col < 0:
                continue
            r = where[cap.labels[col]]
            gap = ~cap.visible[:, col]
            raw[:3, r, gap] = ((solved.markers[gap, i] @ a.T) / scale).T
            raw[3, r, gap] = 1.0
            res[0, r, gap] = 0.0
        if absent:
            new = np.ones((4, len(absent), raw.shape[2]))
            new[:3] = np.transpose((solved.markers[:, absent] @ a.T) / scale, (2, 1, 0))
            raw = np.concatenate([raw, new], axis=1)
            res = np.concatenate([res, np.zeros((1, len(absent), raw.shape[2]))], axis=1)
            point = c["parameters"]["POINT"]
            labels = list(raw_labels[: raw.shape[1] - len(absent)]) + [pre + solved.marker_names[i] for i in absent]
            descr = list(point.get("DESCRIPTIONS", {}).get("value", []))
            descr = (descr + [""] * len(labels))[: len(labels) - len(absent)] + ["filled by mocap-solve"] * len(absent)
            for k in [k for k in point if k.startswith("LABELS") and k != "LABELS"]:
                del point[k]
            point["LABELS"]["value"] = labels
            point["DESCRIPTIONS"]["value"] = descr
        c["data"]["points"] = raw
        meta = {"residuals": res}
        old = c["data"].get("meta_points", {})
        if "camera_masks" in old and np.size(old["camera_masks"]):
            cm = np.array(old["camera_masks"], dtype=bool)
            if absent:
                cm = np.concatenate([cm, np.zeros((cm.shape[0], len(absent), cm.shape[2]), bool)], axis=1)
            meta["camera_masks"] = cm
        c["data"]["meta_points"] = meta
        c.write(str(path))
        return
    pts, labels = filled_points(solved)
    t, n, _ = pts.shape
    data = np.ones((4, n, t))
    data[:3] = np.transpose((pts @ a.T) / scale, (2, 1, 0))
    missing = ~np.isfinite(pts).all(-1)
    data[:3, missing.T] = np.nan
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(cap.fps)]
    c["parameters"]["POINT"]["LABELS"]["value"] = labels
    c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = [""] * n
    units = {"mm": "mm", "cm": "cm", "m": "m"}.get(_unit_name(cap.units), "mm")
    if units != _unit_name(cap.units):
        data[:3] *= scale / {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[units]
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    up = (cap.up_axis or "Z").upper().lstrip("+")
    c.add_parameter("POINT", "X_SCREEN", "+X")
    c.add_parameter("POINT", "Y_SCREEN", "-Y" if up == "-Y" else "+" + up[-1])
    c["data"]["points"] = data
    c["data"]["meta_points"] = {"residuals": np.where(missing.T, -1.0, 0.0)[None]}
    c.write(str(path))


def _unit_name(units: str) -> str:
    u = (units or "mm").strip().lower()
    return {"millimeters": "mm", "millimetres": "mm", "meters": "m", "metres": "m", "centimeters": "cm",
            "centimetres": "cm"}.get(u, u)


# ------------------------------------------------------------------------------------------------ outputs

def check_output_path(path: str | os.PathLike, field: str) -> Path:
    """InputError unless ``path``'s folder exists and ``path`` is not a folder."""
    p = Path(path)
    if p.is_dir():
        raise InputError(p, field, "is a folder, not a file")
    if not p.parent.resolve().is_dir():
        raise InputError(p, field, f"folder {p.parent} does not exist")
    return p


def write_outputs(solved: Solved, bvh: str | os.PathLike, *, npz: str | None = None, filled: str | None = None,
                  bvh_units: str = "cm") -> dict[str, Path]:
    """Write every requested output to a temporary name beside its target; rename them all only when every one
    is complete (no partial outputs on failure)."""
    from solver.capture.animation import solved_motion, write_solved_bvh

    jobs = []
    # the rest pose is measured from the take (its proportions); solved.rest_positions is the model's
    motion = solved_motion(solved.joints, solved.joint_rotations, solved.joint_names, solved.joint_parents,
                           None, solved.fps, name=solved.capture.name, source=solved.capture.source)
    jobs.append(("bvh", Path(bvh), lambda p: write_solved_bvh(p, motion, units=bvh_units)))
    if npz:
        arrays = npz_arrays(solved)

        def _npz(p):
            with open(p, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        jobs.append(("npz", Path(npz), _npz))
    if filled:
        jobs.append(("filled", Path(filled), lambda p: write_filled_c3d(p, solved)))
    temps: list[tuple[Path, Path]] = []
    try:
        for _, target, fn in jobs:
            fd, tmp = tempfile.mkstemp(prefix="." + target.name + ".", suffix=".tmp" + target.suffix,
                                       dir=target.parent)
            os.close(fd)
            temps.append((Path(tmp), target))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fn(tmp)
        for tmp, target in temps:
            os.replace(tmp, target)
    finally:
        for tmp, _ in temps:
            if tmp.exists():
                tmp.unlink()
    return {k: t for k, t, _ in jobs}
