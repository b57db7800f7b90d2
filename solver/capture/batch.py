"""Solving one take from file to files (:func:`solve_file`), and many takes at once as a studio works
(:func:`solve_many`: one output set per take in a folder, worker processes, a bad take reported and skipped, takes
already solved skipped unless forced, a summary table per take written as CSV and JSON)."""
from __future__ import annotations

import csv
import glob
import io
import os
from dataclasses import dataclass, field
from pathlib import Path

from occlu.core.atomic import atomic_write, write_json
from occlu.core.errors import InputError
from occlu.formats import CAPTURE_SUFFIXES

#: what a take's outputs are called in ``--out-dir``: the BVH, and on request the filled C3D and the npz
OUTPUT_SUFFIXES = {"bvh": ".bvh", "filled": "_filled.c3d", "npz": ".npz"}


@dataclass
class SolveOptions:
    """Everything `mocap-solve solve` passes down for one take (plain values: picklable for worker processes)."""

    model_path: str | None = None
    marker_map: str | None = None
    fill: str = "auto"
    static: str | None = None
    up: str | None = None
    fps: float | None = None
    sequence: str | int | None = None
    smooth: bool = False
    smooth_sigma_s: float | None = None
    bvh_units: str = "cm"
    batch_size: int = 256  # frames per network batch: on 2 CPU cores 256 ran 1.3x faster than 1024 (cache)
    device: str | None = None
    precision: str = "fp32"  # the network's number format (solver.infer.PRECISIONS)
    shape_prior: str = "auto"  # the calibration's body-bank shape prior: off, on, auto (solve_take)
    seed: int = 0
    kinematic: bool = True
    progress: bool = False


_MODEL_CACHE: dict = {}


def _model(options: SolveOptions):
    from solver.capture.solve import default_model_path
    from solver.checkpoint import load_checkpoint
    from solver.infer import pick_device

    key = (options.model_path, options.device)
    if key not in _MODEL_CACHE:
        dev = pick_device(options.device)
        if dev.type == "cuda":
            import torch
            if not torch.cuda.is_available():
                raise InputError(None, "--device", f"{options.device}: CUDA is not available here (use --device cpu)")
        _MODEL_CACHE[key] = (*load_checkpoint(options.model_path or default_model_path(), dev), dev)
    return _MODEL_CACHE[key]


def load_take(path, options: SolveOptions):
    from occlu.formats import load_capture

    seq = options.sequence
    if isinstance(seq, str) and seq.isdigit():
        seq = int(seq)
    try:
        return load_capture(path, fps=options.fps, up_axis=options.up.upper() if options.up else None, sequence=seq)
    except InputError as err:
        if err.field == "sequences" and seq is None:
            raise InputError(path, "sequences", f"{err.message}: pick one with --sequence NAME|INDEX") from None
        raise


def solve_file(path, options: SolveOptions, *, warn=None, need_skeleton: bool = True):
    """Read, match, solve one take; returns (TakeSolution, summary dict). ``warn``: a callable for warnings.
    need_skeleton: a take whose labels neither match the network's markers nor name enough layout landmarks for a
    skeleton (:mod:`solver.capture.initpose`) is an error (no BVH can be made);
    without it, such a take gets classical fills only."""
    from solver.capture.initpose import labels_give_a_skeleton
    from solver.capture.matching import load_marker_map, match_markers
    from solver.capture.smoothing import SMOOTH_SIGMA_S, smooth_positions, smooth_rotations
    from solver.capture.take import solve_take, summarise_take

    warn = warn or (lambda msg: None)
    cap = load_take(path, options)
    mmap = load_marker_map(options.marker_map) if options.marker_map else None
    model, ck, dev = _model(options)
    try:
        match = match_markers(cap, ck["marker_names"], mmap, map_path=options.marker_map)
    except InputError as err:
        if err.field != "marker labels" or mmap:
            raise
        if need_skeleton and not (options.kinematic and options.fill in ("auto", "kinematic")
                                  and labels_give_a_skeleton(list(cap.marker_names))):
            raise InputError(err.path, err.field, err.message + "; nor do enough of them name landmarks of the "
                             "packaged marker layouts (Plug-in Gait, CMU 41, production 53/56) for a skeleton")
        match = None
        warn(f"{Path(path).name}: {err.message}")
    if match is not None:
        if match.unknown:
            warn(f"{len(match.unknown)} label(s) the network does not know (classical fills only): "
                 f"{', '.join(match.unknown)}")
        if match.duplicates:
            warn(f"ignored duplicate label(s): {', '.join(match.duplicates)}")
    static = None
    if options.static:
        static = load_take(options.static, SolveOptions(up=options.up, fps=options.fps))
    sol = solve_take(cap, model=model, checkpoint=ck, match=match, fill_method=options.fill, seed=options.seed,
                     device=dev, batch_size=options.batch_size, progress=options.progress,
                     kinematic=options.kinematic, static=static, precision=options.precision,
                     shape_prior=options.shape_prior)
    if options.smooth and sol.joints is not None:
        sigma = (options.smooth_sigma_s if options.smooth_sigma_s is not None else SMOOTH_SIGMA_S) * cap.fps
        cuts = sol.info.get("cuts")
        sol.rotations = smooth_rotations(sol.rotations, sigma, cuts)
        sol.joints = smooth_positions(sol.joints, sigma, cuts)
    return sol, summarise_take(sol)


# ------------------------------------------------------------------------------------------------ many takes

def expand_inputs(patterns) -> list[Path]:
    """Files, folders (their capture files, sorted) and globs -> capture files, in order, without repeats."""
    out: list[Path] = []
    for pat in patterns:
        p = Path(pat)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in CAPTURE_SUFFIXES
                           and q.suffix.lower() not in (".h5", ".hdf5", ".npz"))
        elif any(ch in str(pat) for ch in "*?["):
            found = sorted(Path(q) for q in glob.glob(str(pat)))
        else:
            found = [p]
        for q in found:
            if q not in out:
                out.append(q)
    if not out:
        raise InputError(None, "INPUT", f"no capture files in {', '.join(map(str, patterns))}")
    return out


def outputs_for(path: Path, out_dir: Path, also: tuple[str, ...]) -> dict[str, Path]:
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    kinds = ["bvh", *[a for a in also if a != "bvh"]]
    return {k: out_dir / (stem + OUTPUT_SUFFIXES[k]) for k in kinds}


@dataclass
class TakeResult:
    input: str
    status: str  # "solved", "skipped (exists)", "error"
    outputs: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    error: str = ""
    warnings: list = field(default_factory=list)


def _solve_one(args) -> TakeResult:
    path, targets, options = args
    from solver.capture.outputs import write_take_outputs

    warns: list[str] = []
    try:
        sol, summary = solve_file(path, options, warn=warns.append, need_skeleton="bvh" in targets)
        written = write_take_outputs(sol, targets.get("bvh"), npz=targets.get("npz"), filled=targets.get("filled"),
                                     bvh_units=options.bvh_units)
        return TakeResult(str(path), "solved", {k: str(v) for k, v in written.items()}, summary,
                          warnings=warns + summary.get("warnings", []))
    except InputError as err:
        return TakeResult(str(path), "error", error=str(err), warnings=warns)


def _init_worker(threads: int):
    import torch

    torch.set_num_threads(max(1, threads))


def solve_many(inputs, out_dir, options: SolveOptions, *, also: tuple[str, ...] = (), workers: int = 1,
               on_error: str = "skip", force: bool = False, progress: bool = False) -> list[TakeResult]:
    """Solve every take in ``inputs`` into ``out_dir`` (see the module docstring). With ``on_error="stop"`` the
    first bad take raises its InputError (takes already written stay)."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(out_dir, "--out-dir", "is a file, not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = expand_inputs(inputs)
    stems = {}
    for p in paths:
        key = outputs_for(p, out_dir, ())["bvh"]
        if key in stems:
            raise InputError(p, "INPUT", f"gives the same output name as {stems[key]}; solve them into "
                                         "different --out-dir folders")
        stems[key] = p
    results: list[TakeResult | None] = [None] * len(paths)
    todo = []
    for i, p in enumerate(paths):
        targets = outputs_for(p, out_dir, also)
        if not force and all(t.exists() for t in targets.values()):
            results[i] = TakeResult(str(p), "skipped (exists)", {k: str(v) for k, v in targets.items()})
        else:
            todo.append((i, (p, targets, options)))
    bar = tqdm(total=len(paths), disable=not progress, desc="takes", unit="take", initial=len(paths) - len(todo))
    try:
        if workers <= 1 or len(todo) <= 1:
            for i, args in todo:
                results[i] = _solve_one(args)
                bar.update(1)
                if results[i].status == "error" and on_error == "stop":
                    raise InputError(None, None, results[i].error)
        else:
            from concurrent.futures import ProcessPoolExecutor, as_completed

            threads = max(1, (os.cpu_count() or 1) // workers)
            with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(threads,)) as pool:
                futures = {pool.submit(_solve_one, args): i for i, args in todo}
                for fut in as_completed(futures):
                    i = futures[fut]
                    results[i] = fut.result()
                    bar.update(1)
                    if results[i].status == "error" and on_error == "stop":
                        for f in futures:
                            f.cancel()
                        raise InputError(None, None, results[i].error)
    finally:
        bar.close()
    done = [r for r in results if r is not None]
    write_summary(out_dir, done)
    return done


SUMMARY_COLUMNS = ("input", "status", "frames", "fps", "markers", "gap_samples", "filled_samples", "filled_by",
                   "skeleton", "network_prior", "residual_mm_mean", "seconds", "error")


def summary_rows(results: list[TakeResult]) -> list[dict]:
    rows = []
    for r in results:
        s = r.summary
        rows.append({"input": r.input, "status": r.status, "frames": s.get("frames", ""), "fps": s.get("fps", ""),
                     "markers": s.get("markers", ""), "gap_samples": s.get("gap_samples", ""),
                     "filled_samples": s.get("filled_samples", ""),
                     "filled_by": " ".join(f"{k}={v}" for k, v in sorted(s.get("filled_by", {}).items())),
                     "skeleton": s.get("skeleton", ""), "network_prior": s.get("network_prior", ""),
                     "residual_mm_mean": round(s["residual_mm_mean"], 2) if "residual_mm_mean" in s else "",
                     "seconds": round(s["seconds"], 2) if s.get("seconds") is not None else "", "error": r.error})
    return rows


def write_summary(out_dir: Path, results: list[TakeResult]) -> None:
    """``summary.csv`` (one row per take) and ``summary.json`` (rows, per-marker gap tables, warnings)."""
    rows = summary_rows(results)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS)
    w.writeheader()
    w.writerows(rows)
    with atomic_write(Path(out_dir) / "summary.csv") as fh:
        fh.write(buf.getvalue())
    write_json(Path(out_dir) / "summary.json",
               [{**row, "outputs": r.outputs, "warnings": r.warnings, "gaps": r.summary.get("gaps", [])}
                for row, r in zip(rows, results)])


def format_table(results: list[TakeResult]) -> str:
    head = f"{'take':<32} {'status':<17} {'frames':>7} {'gaps':>7} {'filled':>7} {'resid mm':>8}  filled by"
    lines = [head]
    for row in summary_rows(results):
        name = Path(row["input"]).name
        lines.append(f"{name[:32]:<32} {row['status']:<17} {row['frames']!s:>7} {row['gap_samples']!s:>7} "
                     f"{row['filled_samples']!s:>7} {row['residual_mm_mean']!s:>8}  "
                     f"{row['filled_by'] or row['error']}")
    return "\n".join(lines)
