"""Peak memory of the commands that read a whole HDF5 dataset (issue 15): stats, oversample, export, eval, info.

    python benchmarks/memory.py [--input BIG.h5] [--sequences 80] [--sequence-frames 20000] [--keep DIR]
                                [--model PATH] [--code DIR] [--only stats,eval] [--json OUT]

Without ``--input`` it writes a large file into a temporary folder (never the repository): a few sequences of the
built-in motions through ``cmu-occlu generate`` (production56 markers, the packaged model's), tiled in time to
``--sequence-frames`` frames each and repeated as ``--sequences`` sequences through
:class:`occlu.formats.hdf5.DatasetWriter` (each copy's occlusion mask shifted in time, so no two are alike). The
defaults give 1.6 M frames: 1.08 GB of clean markers, 4.8 GB of per-frame data in all (2.1 GB on disk with
gzip), against 60 MB for the longest sequence; writing it takes 1 to 2.5 minutes on 2 shared CPU cores.

Each command runs in its own subprocess, started by a small launcher interpreter (a child inherits the peak RSS
of the process it is forked from, and this one holds the data); its peak resident memory is the launcher's
``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``, given beside the file's size, the longest sequence's size and
the seconds. The first two rows are the interpreter with the commands' imports and no work: the floor under the
others (``eval`` imports torch). ``eval`` runs a tiny untrained checkpoint with the packaged model's markers and
joints (``--model`` runs another: the packaged one manages ~400 frames/s on 2 CPU cores, an hour for the default
file; the tiny one ~6,000, so eval is the longest row); what is measured is the reading, not the network.
``--eval-sequences N`` runs eval on a second file of N of the sequences instead. ``--code DIR`` runs the
commands from another checkout (e.g. ``git archive`` of an older commit) for a before/after comparison; the
file is always made with this checkout.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# benchmarks/solver.py would shadow the solver package: keep this folder off the path, the repository on it
sys.path[:] = [str(REPO)] + [p for p in sys.path if Path(p or ".").resolve() != REPO / "benchmarks"]

import numpy as np  # noqa: E402

#: name -> what it runs (a module of cli/ and its arguments, or ``-c CODE``; {in} {tmp} {model} are filled in)
COMMANDS = {
    "baseline: numpy, h5py, scipy": ["-c", "import numpy, h5py, scipy, click, cli.occlu_cli, occlu.formats.hdf5"],
    "baseline: + torch": ["-c", "import numpy, h5py, scipy, click, torch, solver.evaluate, solver.model"],
    "cmu-occlu stats": ["cli.occlu_cli", "stats", "{in}", "--out", "{tmp}/stats.json", "-q", "--force"],
    "cmu-occlu oversample (weights)": ["cli.occlu_cli", "oversample", "{in}", "{tmp}/oversampled.h5", "-q",
                                       "--force"],
    "cmu-occlu export (c3d)": ["cli.occlu_cli", "export", "{in}", "--format", "c3d", "--out", "{tmp}/c3d", "-q",
                               "--force"],
    "cmu-occlu info": ["cli.occlu_cli", "info", "{in}"],
    "mocap-solve eval": ["cli.solve_cli", "eval", "{in}", "--model", "{model}", "--json", "{tmp}/eval.json",
                         "--device", "cpu", "-q", "--force"],
}
BASELINES = [k for k in COMMANDS if k.startswith("baseline")]
SHORT = {"stats": "cmu-occlu stats", "oversample": "cmu-occlu oversample (weights)",
         "export": "cmu-occlu export (c3d)", "info": "cmu-occlu info", "eval": "mocap-solve eval"}


def template(folder: Path):
    """Sequences of the built-in motions from `cmu-occlu generate` (production56, rig8): the material tiled."""
    from occlu.formats.hdf5 import open_dataset
    from occlu.pipeline.generate import GenerateConfig, generate

    small = folder / "template.h5"
    generate(GenerateConfig(layouts=["rig8"], motions=["builtin:walk", "builtin:squat", "builtin:kneel"],
                            fps=60, window=600, seed=0), small, quiet=True, force=True)
    with open_dataset(small) as ds:
        return ds.header(), [seq.read() for seq in ds]


def write_big(path: Path, n_seq: int, seq_frames: int, folder: Path) -> None:
    from occlu.formats.hdf5 import FRAME_FIELDS, DatasetWriter, SequenceRecord

    header, recs = template(folder)
    tiled = []
    for rec in recs:
        reps = -(-seq_frames // rec.num_frames)
        tiled.append({k: np.concatenate([getattr(rec, k)] * reps)[:seq_frames] for k in FRAME_FIELDS})
    with DatasetWriter(path, header) as w:
        for i in range(n_seq):
            base, src = tiled[i % len(tiled)], recs[i % len(recs)]
            shift = 7 * (i // len(tiled))  # a different occlusion pattern for every copy of a template
            arrays = {k: v for k, v in base.items()}
            for k in ("observed", "visible", "camera_count", "shifted"):
                arrays[k] = np.roll(base[k], shift, axis=0)
            w.append(SequenceRecord(name=f"{src.name}~{i}", fps=src.fps, source=f"{src.source}~{i}",
                                    layout=src.layout, body=src.body_json(), seed=i, **arrays))


def tiny_model(data: Path, out: Path) -> Path:
    """An untrained checkpoint with the data's markers and joints (eval measures the reading, not the network)."""
    import torch

    from solver.checkpoint import make_checkpoint, save_checkpoint
    from solver.data import read_info
    from solver.model import OpenMoCapSolver, SolverConfig, reference_indices

    info = read_info(data)
    ref = reference_indices(info.marker_names)
    torch.manual_seed(0)
    model = OpenMoCapSolver(SolverConfig(d_model=16, heads=2, pos_layers=1, rot_layers=1), len(info.marker_names),
                            len(info.joint_names), ref, torch.zeros(len(ref), 3), 1.0)
    save_checkpoint(out, make_checkpoint(model, marker_names=info.marker_names, joint_names=info.joint_names,
                                         joint_parents=info.joint_parents,
                                         reference_markers=[info.marker_names[i] for i in ref],
                                         rest_offsets=np.zeros((len(info.joint_names), 3))))
    return out


def sizes(path: Path) -> dict:
    """On-disk size, uncompressed per-frame bytes of the file and of its longest sequence."""
    from occlu.formats.hdf5 import FRAME_FIELDS, open_dataset

    with open_dataset(path) as ds:
        per_frame = sum(int(np.prod(ds.file[k].shape[1:])) * ds.file[k].dtype.itemsize for k in FRAME_FIELDS)
        markers = int(np.prod(ds.file["markers"].shape[1:])) * 4
        longest = int(ds.sequence_table()["length"].max()) if len(ds) else 0
        return {"disk_bytes": path.stat().st_size, "frames": ds.num_frames, "sequences": len(ds),
                "data_bytes": per_frame * ds.num_frames, "marker_bytes": markers * ds.num_frames,
                "longest_frames": longest, "longest_bytes": per_frame * longest}


#: run in a fresh small interpreter: starts the command and reports its peak RSS. (A child inherits the peak RSS
#: of the process it was forked from, so the command must not be forked from this one, which holds the data.)
LAUNCHER = """
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
p = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"rc": p.returncode, "seconds": time.perf_counter() - t0, "maxrss_kb": ru.ru_maxrss,
                  "stderr": p.stderr[-400:]}))
"""


def run(args: list[str], code: Path) -> tuple[int, float, int, str]:
    """(exit status, seconds, peak RSS bytes, stderr tail) of ``python -m ARGS`` (or ``python -c``) from ``code``."""
    cmd = [sys.executable] + (args if args[0] == "-c" else ["-m"] + args)
    env = dict(os.environ, PYTHONPATH=str(code))
    out = subprocess.run([sys.executable, "-c", LAUNCHER] + cmd, cwd=code, env=env, capture_output=True, text=True,
                         check=True)
    r = json.loads(out.stdout)
    return r["rc"], r["seconds"], r["maxrss_kb"] * 1024, r["stderr"]


def _gb(n: float) -> str:
    return f"{n / 1e9:.2f} GB" if n >= 1e9 else f"{n / 1e6:.0f} MB"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--input", type=Path, help="Measure this HDF5 file instead of writing one.")
    ap.add_argument("--sequences", type=int, default=80)
    ap.add_argument("--sequence-frames", type=int, default=20_000)
    ap.add_argument("--eval-sequences", type=int, default=0,
                    help="eval runs on a file of this many of the sequences (default 0: the whole file).")
    ap.add_argument("--keep", type=Path, help="Write the file and the outputs here (kept) instead of a temp folder.")
    ap.add_argument("--model", type=Path, help="Checkpoint for eval (default: a tiny untrained one).")
    ap.add_argument("--code", type=Path, default=REPO, help="Run the commands from this checkout.")
    ap.add_argument("--only", default=None, help="Comma-separated: stats,oversample,export,info,eval.")
    ap.add_argument("--json", type=Path, help="Also write the rows as JSON.")
    a = ap.parse_args(argv)
    names = list(COMMANDS) if a.only is None else BASELINES + [SHORT[k] for k in a.only.split(",")]
    tmp_ctx = tempfile.TemporaryDirectory(prefix="occlu-memory-") if a.keep is None else None
    folder = Path(tmp_ctx.name) if tmp_ctx else a.keep
    folder.mkdir(parents=True, exist_ok=True)
    try:
        data = a.input
        if data is None:
            data = folder / "big.h5"
            t0 = time.perf_counter()
            write_big(data, a.sequences, a.sequence_frames, folder)
            print(f"wrote {data} in {time.perf_counter() - t0:.0f} s", flush=True)
        eval_data = data
        if a.input is None and 0 < a.eval_sequences < a.sequences and "mocap-solve eval" in names:
            eval_data = folder / "eval.h5"
            write_big(eval_data, a.eval_sequences, a.sequence_frames, folder)
        info = {}
        for path in dict.fromkeys([data, eval_data]):
            info[path] = s = sizes(path)
            print(f"{path}: {s['sequences']} sequences, {s['frames']} frames; on disk {_gb(s['disk_bytes'])}, "
                  f"markers {_gb(s['marker_bytes'])}, all per-frame data {_gb(s['data_bytes'])}; longest sequence "
                  f"{s['longest_frames']} frames = {_gb(s['longest_bytes'])}", flush=True)
        model = a.model or tiny_model(data, folder / "tiny.pt")
        rows = []
        for name in names:
            path = eval_data if name == "mocap-solve eval" else data
            args = [x.format(**{"in": str(path), "tmp": str(folder), "model": str(model)}) for x in COMMANDS[name]]
            rc, sec, rss, err = run(args, a.code.resolve())
            rows.append({"command": name, "input": str(path), "exit": rc, "seconds": round(sec, 1),
                         "peak_rss_bytes": rss})
            print(f"  {name}: exit {rc}, {sec:.1f} s, peak RSS {_gb(rss)}" + (f"\n{err}" if rc else ""), flush=True)
        print(f"\n{time.strftime('%Y-%m-%d')}, {platform.node()}, {os.cpu_count()} CPUs (load average "
              f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}), code: {a.code}\n")
        head = ["command", "file: frames, per-frame data / on disk", "longest sequence", "peak RSS", "seconds"]
        print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
        for r in rows:
            s = info[Path(r["input"])]
            base = r["command"] in BASELINES
            cells = [r["command"],
                     "-" if base else f"{s['frames']:,}, {_gb(s['data_bytes'])} / {_gb(s['disk_bytes'])}",
                     "-" if base else f"{s['longest_frames']:,} frames, {_gb(s['longest_bytes'])}",
                     _gb(r["peak_rss_bytes"]) + ("" if r["exit"] == 0 else f" (exit {r['exit']})"),
                     f"{r['seconds']:.0f}"]
            print("| " + " | ".join(cells) + " |")
        if a.json:
            a.json.write_text(json.dumps({"sizes": {str(k): v for k, v in info.items()}, "rows": rows}, indent=2))
    finally:
        if tmp_ctx:
            tmp_ctx.cleanup()


if __name__ == "__main__":
    main()
