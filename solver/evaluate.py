"""Evaluation on an HDF5 file: JPE (cm), JOE (degrees), occluded- and shifted-marker errors, overall and by
occlusion severity (paper Fig. 7: the sequences where more than half of the frames have more than 5/10/15/20 % of
their markers occluded in the input).

Errors are means over frames of per-frame means (JPE: over joints; JOE: geodesic angle over joints; marker errors:
over that frame's occluded / shifted / clean visible markers, frames without any such marker not counted).

The file is read and solved a sequence at a time; what is kept of a sequence is its summary and its sums
(:class:`_Sums`), so memory follows the longest sequence, not the file. File-wide means add the sequences' sums
exactly (``math.fsum``) and divide by the frame count.
"""
from __future__ import annotations

import math

import numpy as np
from tqdm import tqdm

from occlu.core.errors import InputError
from occlu.core.units import DEFAULT_FPS
from occlu.formats.hdf5 import open_file

from .data import read_frames, read_info
from .infer import pick_device, resolve_precision, solve
from .model import OpenMoCapSolver
from .rotations import geodesic_angle

SEVERITY_THRESHOLDS = (5, 10, 15, 20)  # percent of markers occluded in a frame
METRICS = ("jpe_cm", "joe_deg", "occluded_marker_error_cm", "shifted_marker_error_cm", "visible_marker_error_cm")


def _frame_metrics(pred_j, pred_r, pred_m, fr) -> dict[str, np.ndarray]:
    """Per-frame values (NaN where a frame has no marker of that kind)."""
    jpe = 100.0 * np.linalg.norm(pred_j - fr["joints"], axis=-1).mean(-1)
    joe_j = np.degrees(geodesic_angle(pred_r, fr["joint_rotations"]))  # (T, J)
    joe = joe_j.mean(-1)
    em = 100.0 * np.linalg.norm(pred_m - fr["markers"], axis=-1)
    vis, sh = fr["visible"], fr["shifted"] & fr["visible"]

    def masked(mask):
        n = mask.sum(-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, (em * mask).sum(-1) / n, np.nan)

    return {"jpe_cm": jpe, "joe_deg": joe, "occluded_marker_error_cm": masked(~vis),
            "shifted_marker_error_cm": masked(sh), "visible_marker_error_cm": masked(vis & ~sh),
            "occluded_fraction": (~vis).mean(-1), "joe_per_joint": joe_j}


def _summary(per_frame: dict[str, np.ndarray]) -> dict:
    out = {"frames": int(len(per_frame["jpe_cm"]))}
    for k in METRICS:
        v = per_frame[k]
        v = v[np.isfinite(v)]
        out[k] = float(v.mean()) if len(v) else None
    return out


class _Sums:
    """Sums of per-frame values over sequences, for file-wide means without keeping any frame: per metric the
    sum and count of its finite values, the occluded fractions, JOE per joint (frames added one after another,
    as ``mean(0)`` adds them) and JOE over the chosen joints."""

    def __init__(self, joints: list[int]):
        self.joints = joints
        self.frames = 0
        self.sums: dict[str, list[float]] = {k: [] for k in METRICS + ("occluded_fraction", "joe_chosen")}
        self.counts: dict[str, int] = {k: 0 for k in METRICS}
        self.per_joint: np.ndarray | None = None

    def add(self, m: dict[str, np.ndarray], per_joint: bool = False) -> None:
        self.frames += len(m["jpe_cm"])
        for k in METRICS:
            v = m[k][np.isfinite(m[k])]
            self.sums[k].append(float(v.sum(dtype=np.float64)))
            self.counts[k] += len(v)
        self.sums["occluded_fraction"].append(float(m["occluded_fraction"].sum(dtype=np.float64)))
        if per_joint:
            jj = m["joe_per_joint"]
            start = np.zeros((1, jj.shape[1])) if self.per_joint is None else self.per_joint[None]
            self.per_joint = np.add.reduce(np.concatenate([start, jj]), axis=0)
            if self.joints:
                self.sums["joe_chosen"].append(float(jj[:, self.joints].sum(dtype=np.float64)))

    def mean(self, key: str, count: int | None = None) -> float | None:
        n = self.counts[key] if count is None else count
        return math.fsum(self.sums[key]) / n if n else None

    def summary(self) -> dict:
        return {"frames": self.frames, **{k: self.mean(k) for k in METRICS}}


def constrained_joints(joint_names, marker_names) -> list[str]:
    """The joints whose rotation the marker layout determines: every joint that a marker of ``marker_names`` rides
    on (the layouts' landmark rules), and every joint between two such joints. Fingers, thumbs and end effectors
    without markers are left out: no marker says how they turn."""
    from solver.capture.take import marker_bones

    bones = set(marker_bones(list(marker_names)).values())
    return [n for n in joint_names if n in bones]


def _capture_solver(model, checkpoint: dict, fps: float, device, batch_size: int, marker_names, precision=None,
                    shape_prior: bool | str = "auto"):
    """Per-sequence solve through the capture-level pipeline (network, calibration, kinematic fit, auto fills):
    what `mocap-solve INPUT` does to a real take."""
    from occlu.core.capture import Capture
    from solver.capture.matching import match_markers
    from solver.capture.take import solve_take

    def run(observed, visible):
        pos = np.where(visible[..., None], observed, np.nan).astype(np.float64)
        cap = Capture(marker_names=list(marker_names), positions=pos, visible=visible, fps=fps, source="")
        match = match_markers(cap, checkpoint["marker_names"])
        sol = solve_take(cap, model=model, checkpoint=checkpoint, match=match, device=device, batch_size=batch_size,
                         precision=precision, shape_prior=shape_prior)
        order = np.asarray(match.column)
        markers = np.full(observed.shape, np.nan)
        have = order >= 0
        markers[:, have] = sol.positions[:, order[have]]
        return sol.joints, sol.rotations, markers

    return run


def evaluate(model: OpenMoCapSolver, path, batch_size: int = 2048, device=None, progress: bool = True,
             sequences: list[int] | None = None, mode: str = "frame", checkpoint: dict | None = None,
             precision: str = "fp32", shape_prior: bool | str = "auto") -> dict:
    """Run ``model`` over the sequences of ``path`` (all by default) and return the metrics dict (JSON-ready):
    ``frames``, ``sequences``, the METRICS, ``by_severity`` {"over_5pct": {... "sequences": n}, ...} and
    ``per_sequence``. mode: ``frame`` = the network alone, frame by frame; ``capture`` = each sequence through the
    capture-level solve (needs ``checkpoint``), measured samples kept, gaps filled as `mocap-solve` fills them.
    ``precision``: the network's number format (:data:`solver.infer.PRECISIONS`); the result records the one used.
    ``shape_prior`` (capture mode): the calibration's body-bank shape prior, off / on / auto
    (:func:`solver.capture.take.solve_take`); the result records the mode."""
    if mode not in ("frame", "capture"):
        raise ValueError("mode must be 'frame' or 'capture'")
    info = read_info(path)
    ids = list(range(info.n_sequences)) if sequences is None else list(sequences)
    per_seq: list[dict] = []
    cj = constrained_joints(info.joint_names, info.marker_names)
    idx = [info.joint_names.index(n) for n in cj]
    total = _Sums(idx)
    by_sums = {f"over_{t}pct": _Sums(idx) for t in SEVERITY_THRESHOLDS}
    by_count = {k: 0 for k in by_sums}
    dev = next(model.parameters()).device if device is None else pick_device(device)
    precision = resolve_precision(precision, dev)
    with open_file(str(path)) as f:
        for i in tqdm(ids, disable=not progress, desc="eval", unit="seq"):
            a, b = info.ranges([i])[0]
            if b <= a:
                continue
            fr = read_frames(f, a, b)
            fps = float(info.sequences["fps"][i]) if "fps" in info.sequences else DEFAULT_FPS
            if mode == "capture":
                run = _capture_solver(model, checkpoint, fps, device, batch_size, info.marker_names, precision,
                                      shape_prior)
                pj, pr, pm = run(fr["observed"], fr["visible"])
            else:
                pj, pr, pm = solve(model, fr["observed"], fr["visible"], batch_size=batch_size, device=device,
                                   precision=precision, fps=fps)
            del fr["observed"]
            m = _frame_metrics(pj, pr, pm, fr)
            del pj, pr, pm, fr
            total.add(m, per_joint=True)
            s = _summary(m)
            s["name"] = str(info.sequences["name"][i])
            s["occluded_fraction"] = float(m["occluded_fraction"].mean())
            s["severity"] = {f"over_{t}pct": bool((m["occluded_fraction"] > t / 100.0).mean() > 0.5)
                             for t in SEVERITY_THRESHOLDS}
            for key, chosen in s["severity"].items():
                if chosen:
                    by_sums[key].add(m)
                    by_count[key] += 1
            per_seq.append(s)
    if not per_seq:
        return {"frames": 0, "sequences": 0, **{k: None for k in METRICS}, "by_severity": {}, "per_sequence": []}
    result = {"file": str(path), "sequences": len(per_seq), **total.summary(),
              "occluded_fraction": total.mean("occluded_fraction", total.frames)}
    # which joints the error comes from: finger and thumb joints carry no marker, so their rotation is a guess
    result["joe_deg_per_joint"] = {n: float(v) for n, v in zip(info.joint_names, total.per_joint / total.frames)}
    result["constrained_joints"] = cj
    result["joe_constrained_deg"] = total.mean("joe_chosen", total.frames * len(idx)) if idx else None
    result["mode"] = mode
    result["precision"] = precision
    if mode == "capture":
        from solver.capture.take import shape_prior_mode

        result["shape_prior"] = shape_prior_mode(shape_prior)
    by = {}
    for key, sums in by_sums.items():
        if by_count[key]:
            by[key] = {"sequences": by_count[key], **sums.summary()}
        else:
            by[key] = {"sequences": 0, "frames": 0, **{k: None for k in METRICS}}
    result["by_severity"] = by
    result["per_sequence"] = per_seq
    return result


def format_table(result: dict) -> str:
    """A plain-text table: one row overall and one per severity bin."""
    cols = [("frames", "frames", "{:d}"), ("seqs", "sequences", "{:d}"), ("JPE cm", "jpe_cm", "{:.3f}"),
            ("JOE deg", "joe_deg", "{:.2f}"), ("occl. cm", "occluded_marker_error_cm", "{:.3f}"),
            ("shift cm", "shifted_marker_error_cm", "{:.3f}"), ("vis. cm", "visible_marker_error_cm", "{:.3f}")]
    rows = [("all", result)] + [(f">{k.split('_')[1][:-3]}% occl.", v) for k, v in result.get("by_severity", {}).items()]
    head = ["subset"] + [c[0] for c in cols]
    lines = []
    body = []
    for name, r in rows:
        cells = [name]
        for _, key, fmt in cols:
            v = r.get(key)
            cells.append("-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v))
        body.append(cells)
    widths = [max(len(x[i]) for x in [head] + body) for i in range(len(head))]
    lines.append("  ".join(h.rjust(w) for h, w in zip(head, widths)))
    lines.append("  ".join("-" * w for w in widths))
    for cells in body:
        lines.append("  ".join(c.rjust(w) for c, w in zip(cells, widths)))
    if result.get("joe_constrained_deg") is not None:
        lines.append(f"JOE over the {len(result['constrained_joints'])} marker-constrained joints: "
                     f"{result['joe_constrained_deg']:.2f} deg (mode: {result.get('mode', 'frame')})")
    return "\n".join(lines)


def check_compatible(model_ck: dict, path) -> None:
    """Raise InputError when the file's marker/joint names differ from the checkpoint's."""
    info = read_info(path)
    if list(model_ck["marker_names"]) != info.marker_names:
        raise InputError(path, "marker_names", "differ from the model's marker set")
    if list(model_ck["joint_names"]) != info.joint_names:
        raise InputError(path, "joint_names", "differ from the model's skeleton")


__all__ = ["evaluate", "format_table", "check_compatible", "SEVERITY_THRESHOLDS"]
