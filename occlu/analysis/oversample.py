"""Oversampling of rare, heavily occluded frames or sequences of an HDF5 dataset (docs/kl_select.md, "Oversampling").

The quantity balanced is the *occluded ratio* (missing markers / markers; ``1 - visible.mean``) of each frame
(``by='occluded-ratio'``) or the mean of it over each sequence (``by='sequence-occluded-ratio'``), in bins. The
``target`` says how much total weight each non-empty bin should get: ``uniform`` (every bin the same: flattest),
``sqrt`` (proportional to the square root of its count: a milder boost), ``none`` (unchanged, weights 1).
Per-element weight = target mass of its bin / count of its bin, normalised to mean 1 and clipped at ``max_weight``.

Two ways to apply it (both write ``out`` atomically: temporary name, then rename):

* ``mode='weights'`` (by index, no frame copied twice): ``out`` is the input file plus two datasets --
  ``sample_weights`` (F,) f4, the per-frame weight (mean 1), and ``frame_index`` (N,) i8, N frame indices drawn
  with replacement with probability proportional to the weights from a seeded generator and sorted -- and an
  ``oversample`` attribute (JSON: settings and before/after histograms). Readers that do not know them are unaffected.
* ``mode='copies'``: every sequence is written once as it is, and ``round(factor) - 1`` extra times
  (``factor`` = its weight / the smallest weight, at most ``max_weight``) as *re-corrupted copies*
  ``<name>~os<k>``: the ray-traced visibility (``camera_count >= min_cameras``) is kept and the physical model's
  flicker (when the file was generated with ``--sim-params``) and the random corruption of the file's generate
  config are drawn afresh from a seed derived from the copy's name. Copies keep the
  original's ``source``, so sequence-level train/validation splits keep them together.

Memory: the input is read a chunk of frames (the occluded ratios) or a sequence (the copies) at a time and the
output written a sequence at a time; what is held for the whole file is per-frame scalars only (the ratio, and in
weights mode the weights and the drawn index, which are the output), about 30 bytes a frame.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError

BY = ("occluded-ratio", "sequence-occluded-ratio")
TARGETS = ("uniform", "sqrt", "none")
MODES = ("weights", "copies")


def default_edges() -> list[float]:
    return np.linspace(0.0, 1.0, 21).tolist()


@dataclass
class OversampleConfig:
    by: str = "occluded-ratio"
    bins: list[float] = field(default_factory=default_edges)  # bin edges over the occluded ratio [0, 1]
    target: str = "uniform"
    mode: str = "weights"
    size: int | None = None  # length of frame_index (default: the number of frames)
    max_weight: float = 20.0
    seed: int = 0

    def validate(self) -> None:
        for name, value, allowed in (("--by", self.by, BY), ("--target", self.target, TARGETS),
                                     ("--mode", self.mode, MODES)):
            if value not in allowed:
                raise InputError(None, name, f"must be one of {', '.join(allowed)}, got {value!r}")
        e = np.asarray(self.bins, dtype=np.float64)
        if e.ndim != 1 or len(e) < 2 or np.any(np.diff(e) <= 0) or e[0] > 0 or e[-1] < 1:
            raise InputError(None, "--bins", "need >= 2 increasing edges covering [0, 1]")
        if not self.max_weight >= 1:
            raise InputError(None, "--max-weight", "must be >= 1")
        if self.size is not None and self.size < 1:
            raise InputError(None, "--size", "must be at least 1")


def parse_bins(text: str | None) -> list[float]:
    """``'10'`` -> 10 equal bins over [0, 1]; ``'0,0.05,0.1,0.2,1'`` -> those edges; None -> the default."""
    if text is None or str(text).strip() == "":
        return default_edges()
    text = str(text).strip()
    try:
        if "," not in text:
            n = int(text)
            if n < 1:
                raise ValueError
            return np.linspace(0.0, 1.0, n + 1).tolist()
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(None, "--bins", f"a bin count or comma-separated edges, got {text!r}") from None


def bin_index(values: np.ndarray, edges) -> np.ndarray:
    """Bin of each value (the last bin includes its right edge)."""
    e = np.asarray(edges, dtype=np.float64)
    return np.clip(np.searchsorted(e, values, side="right") - 1, 0, len(e) - 2)


def histogram(values: np.ndarray, edges, weights: np.ndarray | None = None) -> np.ndarray:
    b = bin_index(np.asarray(values, np.float64), edges)
    return np.bincount(b, weights=weights, minlength=len(edges) - 1).astype(np.float64)


def balance_weights(values: np.ndarray, edges, target: str = "uniform", max_weight: float = 20.0) -> np.ndarray:
    """Per-element weights (mean 1) that give each non-empty bin the ``target`` share of the total weight."""
    if target not in TARGETS:
        raise InputError(None, "--target", f"must be one of {', '.join(TARGETS)}, got {target!r}")
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return np.zeros(0)
    b = bin_index(values, edges)
    counts = np.bincount(b, minlength=len(edges) - 1).astype(np.float64)
    if target == "none":
        return np.ones(values.size)
    mass = np.where(counts > 0, 1.0, 0.0) if target == "uniform" else np.sqrt(counts)
    per_bin = np.divide(mass, counts, out=np.zeros_like(mass), where=counts > 0)
    u = per_bin[b]
    n = values.size
    if max_weight * n <= n:  # max_weight == 1: all equal
        return np.ones(n)
    # water-filling: weights c*u, those above max_weight set to it, c chosen so that the mean is 1
    capped = np.zeros(n, bool)
    for _ in range(len(counts) + 1):
        free = u[~capped].sum()
        c = (n - max_weight * capped.sum()) / free
        new = capped | (c * u > max_weight)
        if (new == capped).all():
            break
        capped = new
    w = np.where(capped, max_weight, c * u)
    return w


def flatness(counts: np.ndarray, support: np.ndarray | None = None) -> float:
    """Normalised Shannon entropy of a histogram over ``support`` bins (default: its non-empty bins); 1 = flat."""
    c = np.asarray(counts, np.float64)
    sup = c > 0 if support is None else np.asarray(support, bool)
    k = int(sup.sum())
    if k <= 1 or c[sup].sum() <= 0:
        return 1.0
    p = c[sup] / c[sup].sum()
    p = p[p > 0]
    return float(-(p * np.log(p)).sum() / np.log(k))


#: frames of ``visible`` read at a time (a whole number of the file's chunks)
READ_FRAMES = 64 * 1024


def occluded_ratio(ds) -> np.ndarray:
    """Per-frame occluded ratio ``1 - visible.mean(axis=1)`` of an open :class:`~occlu.formats.hdf5.Dataset`,
    read :data:`READ_FRAMES` frames at a time: the one per-frame array kept (8 bytes a frame)."""
    n = ds.num_frames
    ratio = np.zeros(n)
    m = len(ds.marker_names)
    if m == 0:
        return ratio
    for a in range(0, n, READ_FRAMES):
        b = min(n, a + READ_FRAMES)
        ratio[a:b] = 1.0 - ds.read_field("visible", slice(a, b)).mean(axis=1)
    return ratio


def _read(path: Path):
    from occlu.formats.hdf5 import open_dataset

    ds = open_dataset(path)
    try:
        ratio = occluded_ratio(ds)
        table = ds.sequence_table()
        starts, lengths = table["start"], table["length"]
    except BaseException:
        ds.close()
        raise
    return ds, ratio, starts, lengths


def _element_values(config: OversampleConfig, ratio: np.ndarray, starts, lengths) -> tuple[np.ndarray, np.ndarray]:
    """(values being balanced, per-frame index into them)."""
    if config.by == "occluded-ratio":
        return ratio, np.arange(len(ratio))
    seq_of = np.zeros(len(ratio), np.int64)
    vals = np.zeros(len(starts))
    for i, (s, n) in enumerate(zip(starts, lengths)):
        seq_of[s:s + n] = i
        vals[i] = ratio[s:s + n].mean() if n else 0.0
    return vals, seq_of


def oversample(in_path: str | os.PathLike, out_path: str | os.PathLike, config: OversampleConfig | None = None,
               *, force: bool = False, progress: bool = False) -> dict:
    """Balance ``in_path`` into ``out_path`` (see the module docstring). Returns the report dict (also stored in the
    ``oversample`` attribute of the output)."""
    config = config or OversampleConfig()
    config.validate()
    src, out = Path(in_path), Path(out_path)
    if out.exists() and not force:
        raise InputError(out, "OUT", "exists; pass --force to replace it")
    if out.resolve() == src.resolve():
        raise InputError(out, "OUT", "must differ from the input")
    if not out.parent.is_dir():
        raise InputError(out, "OUT", f"folder {out.parent} does not exist")
    ds, ratio, starts, lengths = _read(src)
    edges = np.asarray(config.bins, np.float64)
    try:
        values, elem_of_frame = _element_values(config, ratio, starts, lengths)
        w_elem = balance_weights(values, edges, config.target, config.max_weight)
        before = histogram(ratio, edges)
        report = {"by": config.by, "target": config.target, "mode": config.mode, "seed": config.seed,
                  "max_weight": config.max_weight, "bin_edges": edges.tolist(), "input": str(src),
                  "frames_before": int(len(ratio)), "sequences_before": int(len(starts)),
                  "before": before.astype(np.int64).tolist()}
        if config.mode == "weights":
            frame_w = w_elem[elem_of_frame] if len(ratio) else np.zeros(0)
            if config.by == "sequence-occluded-ratio" and len(ratio):
                frame_w = frame_w * len(ratio) / frame_w.sum()
            rng = np.random.default_rng(config.seed)
            n = config.size or len(ratio)
            idx = np.sort(rng.choice(len(ratio), size=n, replace=True, p=frame_w / frame_w.sum())) \
                if len(ratio) else np.zeros(0, np.int64)
            after = histogram(ratio[idx], edges)
            report.update({"frames_after": int(n), "after": after.astype(np.int64).tolist(),
                           "after_weighted": histogram(ratio, edges, frame_w).round(3).tolist(),
                           "weight_min": float(frame_w.min()) if len(frame_w) else 0.0,
                           "weight_max": float(frame_w.max()) if len(frame_w) else 0.0})
            ds.close()
            _finish(report, before)
            _write_weights(src, out, frame_w.astype(np.float32), idx.astype(np.int64), report)
        else:
            tmp = out.with_name(out.name + ".copies.h5")
            try:
                report.update(_write_copies(ds, tmp, w_elem, elem_of_frame, config, ratio, edges, progress, src))
                ds.close()
                _finish(report, before)
                _set_report(tmp, report)
                os.replace(tmp, out)
            finally:
                if tmp.exists():
                    tmp.unlink()
    finally:
        try:
            ds.close()
        except Exception:
            pass
    return report


def _finish(report: dict, before: np.ndarray) -> None:
    support = before > 0
    report["flatness_before"] = flatness(before, support)
    report["flatness_after"] = flatness(np.asarray(report["after"], np.float64), support)


def _tmp_name(out: Path) -> Path:
    return out.with_name(out.name + ".tmp")


def _write_weights(src: Path, out: Path, weights: np.ndarray, index: np.ndarray, report: dict) -> None:
    import h5py

    from occlu.formats.hdf5 import ATTR_OVERSAMPLE, COMPRESSION, FRAME_INDEX, SAMPLE_WEIGHTS

    tmp = _tmp_name(out)
    try:
        shutil.copyfile(src, tmp)
        with h5py.File(tmp, "r+") as f:
            for name in (SAMPLE_WEIGHTS, FRAME_INDEX):
                if name in f:
                    del f[name]
            f.create_dataset(SAMPLE_WEIGHTS, data=weights, chunks=(min(len(weights), 65536) or 1,),
                             **COMPRESSION, track_times=False)
            f.create_dataset(FRAME_INDEX, data=index, chunks=(min(len(index), 65536) or 1,),
                             **COMPRESSION, track_times=False)
            f.attrs[ATTR_OVERSAMPLE] = json.dumps(report, sort_keys=True)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()


def _set_report(out: Path, report: dict) -> None:
    """Store the final report (with the flatness figures) in the output's ``oversample`` attribute."""
    import h5py

    from occlu.formats.hdf5 import ATTR_OVERSAMPLE

    with h5py.File(out, "r+") as f:
        f.attrs[ATTR_OVERSAMPLE] = json.dumps(report, sort_keys=True)


def _flicker_of(gen_config: dict, src: Path | None = None):
    """The flicker process of the file's physical model (``config.sim_params.flicker``), or None when the file
    was made without one (the centre-ray model). Parameters that cannot be read are an :class:`InputError` naming
    the file and the field: the copies would otherwise be drawn without the flicker the originals have."""
    sp = gen_config.get("sim_params")
    if not sp:
        return None
    from occlu.visibility.physical import SimParams

    try:
        fl = SimParams.from_dict(sp, src).flicker
    except InputError as err:
        raise InputError(src, "config.sim_params" + (f".{err.field}" if err.field else ""), err.message) from None
    return fl if fl.enabled else None


def _copy_processes(gen_config: dict, src: Path | None):
    """(occlusion, flicker or None, corruption config or None) of the file's generate config, read once per file;
    settings that cannot be read are an :class:`InputError` naming the file and the field."""
    from occlu.corruption import CorruptionConfig

    occlusion = gen_config.get("occlusion", "both")
    fl = _flicker_of(gen_config, src) if occlusion != "random" else None
    cc = None
    if occlusion != "raytrace":
        try:
            cc = CorruptionConfig.from_dict(gen_config.get("corruption") or {}, "config.corruption")
        except InputError as err:
            raise InputError(src, "config." + (err.field or "corruption"), err.message) from None
    return occlusion, fl, cc


def _recorrupt(rec, rng: np.random.Generator, processes, min_cameras: int):
    """A copy's (observed, visible, shifted): the ray-traced visibility kept, the physical model's flicker (when the
    file has one) and the random corruption drawn afresh from ``rng`` -- in the order ``generate`` draws them
    (occlu.pipeline.sequence.observe), so a copy is another draw of the same processes (``processes``:
    :func:`_copy_processes`)."""
    from occlu.corruption import corrupt, flicker_mask

    occlusion, fl, cc = processes
    cams = np.asarray(rec.camera_count)
    seen = cams >= min_cameras if occlusion != "random" else np.ones(cams.shape, bool)
    if fl is not None:
        seen = seen & ~flicker_mask(seen, rng, fps=rec.fps, rate=fl.rate, median_s=fl.median_s, sigma=fl.sigma,
                                    max_s=fl.max_s, counts=cams, min_cameras=min_cameras,
                                    marginal_boost=fl.marginal_boost)
    if occlusion == "raytrace":
        return np.where(seen[..., None], rec.markers, np.nan).astype(np.float32), seen, np.zeros_like(seen)
    r = corrupt(np.asarray(rec.markers), rng, cc, visible=seen, fps=rec.fps)
    return r.observed.astype(np.float32), r.visible, r.shifted


def _write_copies(ds, out: Path, w_elem, elem_of_frame, config, ratio, edges, progress, src: Path | None = None) -> dict:
    from tqdm import tqdm

    from occlu.cameras.rig import rig_from_dict
    from occlu.formats.hdf5 import ATTR_OVERSAMPLE, DatasetWriter
    from occlu.pipeline.plan import sequence_seed

    import yaml

    # the copies are redrawn with the generator's own settings, so settings that cannot be read stop the run
    try:
        gen_config = json.loads(ds.config) if ds.config else {}
    except json.JSONDecodeError as err:
        raise InputError(src, "config", f"not valid JSON ({err.msg} at character {err.pos})") from None
    if not isinstance(gen_config, dict):
        raise InputError(src, "config", f"expected a JSON object, got {type(gen_config).__name__}")
    processes = _copy_processes(gen_config, src)
    table = ds.sequence_table()
    starts, lengths = table["start"], table["length"]
    seq_w = np.array([w_elem[elem_of_frame[s:s + n]].mean() if n else 0.0 for s, n in zip(starts, lengths)])
    positive = seq_w[seq_w > 0]
    factor = np.minimum(seq_w / positive.min(), config.max_weight) if len(positive) else np.ones(len(seq_w))
    copies = np.maximum(0, np.rint(factor).astype(np.int64) - 1)
    min_cams: dict[str, int] = {}
    for name, text in ds.rig_yaml.items():
        try:
            min_cams[name] = int(rig_from_dict(yaml.safe_load(text), name).min_cameras)
        except InputError as err:
            raise InputError(src, f"rigs/{name}" + (f": {err.field}" if err.field else ""), err.message) from None
        except yaml.YAMLError as err:
            raise InputError(src, f"rigs/{name}", f"not valid YAML ({' '.join(str(err).split())})") from None
    override = gen_config.get("min_cameras")
    after = np.zeros(len(edges) - 1)
    frames = 0
    header = ds.header()
    header.extra_attrs.pop(ATTR_OVERSAMPLE, None)
    with DatasetWriter(out, header) as w:
        for i, seq in enumerate(tqdm(list(ds), desc="oversample", unit="seq", disable=not progress,
                                     file=sys.stderr)):
            rec = seq.read()
            w.append(rec)
            after += histogram(ratio[seq.start:seq.stop], edges)
            frames += rec.num_frames
            mc = int(override) if override else min_cams.get(seq.layout, 2)
            for k in range(1, int(copies[i]) + 1):
                name = f"{seq.name}~os{k}"
                seed = sequence_seed(config.seed, "oversample:" + name)
                obs, vis, shifted = _recorrupt(rec, np.random.default_rng(seed), processes, mc)
                copy = type(rec)(name=name, markers=rec.markers, observed=obs, visible=vis,
                                 camera_count=rec.camera_count, shifted=shifted, joints=rec.joints,
                                 joint_rotations=rec.joint_rotations, fps=rec.fps, source=rec.source,
                                 layout=rec.layout, body=rec.body, seed=seed)
                w.append(copy)
                after += histogram(1.0 - vis.mean(axis=1), edges)
                frames += rec.num_frames
    return {"frames_after": int(frames), "after": after.astype(np.int64).tolist(),
            "sequences_after": int(len(starts) + copies.sum()), "copies": int(copies.sum()),
            "copies_per_sequence": {n: int(c) for n, c in zip(ds.sequence_names, copies) if c}}


def report_table(report: dict) -> str:
    """Before/after histogram as text."""
    e = report["bin_edges"]
    b, a = report["before"], report["after"]
    tb, ta = max(sum(b), 1), max(sum(a), 1)
    lines = [f"{'occluded ratio':>16} {'before':>9} {'%':>6} {'after':>9} {'%':>6}"]
    for i in range(len(b)):
        if b[i] or a[i]:
            lines.append(f"{e[i]:7.2f}-{e[i + 1]:<8.2f} {b[i]:9d} {100 * b[i] / tb:6.2f} {a[i]:9d} "
                         f"{100 * a[i] / ta:6.2f}")
    lines.append(f"flatness (normalised entropy over the occupied bins): {report['flatness_before']:.3f} -> "
                 f"{report['flatness_after']:.3f}")
    return "\n".join(lines)
