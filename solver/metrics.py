"""Training metrics people can watch: a CSV beside the checkpoint, a PNG of the curves, TensorBoard when installed.

For ``--out model.pt`` training writes

* ``model.metrics.csv``: one row per logged point. ``kind`` is ``epoch`` (after each epoch: the epoch's mean loss
  terms, validation JPE / JOE / constrained JOE) or ``step`` (every ``--log-every`` optimiser steps: the loss terms
  averaged since the last row). Every row has ``epoch``, ``step``, ``time_s`` (training seconds since the start of
  the run, counting the resumed runs before it), ``lr`` and ``frames_per_s`` (training frames per second since the
  last row, over all ranks). Empty cells: not measured in that row.
* ``model.metrics.png``: the curves (:func:`plot_metrics`), written at the end of training; ``mocap-solve
  train-plot model.metrics.csv`` draws it at any time from the CSV of a running job.
* ``model.tb/``: TensorBoard event files of the same scalars, when the ``tensorboard`` package is installed
  (``pip install 'cmu-occlu[tensorboard]'``); nothing otherwise.

``--resume`` appends: rows of the interrupted run past the checkpoint's step (logged after its last checkpoint) are
dropped first, so the file holds each step once. Only rank 0 writes (:class:`MetricsLog` with ``enabled=False`` on
the other ranks).
"""
from __future__ import annotations

import csv
import math
import os

LOSS_TERMS = ("total", "pos", "occ", "shift", "vis", "joint", "rot")
VAL_FIELDS = ("val_jpe_cm", "val_joe_deg", "val_joe_constrained_deg")
FIELDS = ("kind", "epoch", "step", "time_s", "lr", "frames_per_s",
          *(f"loss_{k}" for k in LOSS_TERMS), *VAL_FIELDS)


def metrics_paths(out) -> dict[str, str]:
    """The CSV, PNG and TensorBoard folder that go with the checkpoint ``out``."""
    out = os.fspath(out)
    stem = out[:-3] if out.endswith(".pt") else out
    return {"csv": stem + ".metrics.csv", "png": stem + ".metrics.png", "tensorboard": stem + ".tb"}


def read_metrics(path) -> list[dict]:
    """The rows of a metrics CSV, numbers as floats (``epoch``/``step`` as ints), empty cells left out."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row: dict = {"kind": r.get("kind", "")}
            for k, v in r.items():
                if k == "kind" or v in (None, ""):
                    continue
                try:
                    row[k] = int(v) if k in ("epoch", "step") else float(v)
                except ValueError:
                    continue
            rows.append(row)
    return rows


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


class MetricsLog:
    """Appends rows to the CSV (and TensorBoard). ``resume_step``: keep only the rows up to that step of an
    existing file (None: a new run, the file is started afresh)."""

    def __init__(self, out, enabled: bool = True, resume_step: int | None = None, tensorboard: bool = True):
        self.paths = metrics_paths(out)
        self.enabled = enabled
        self.tb = None
        if not enabled:
            return
        path = self.paths["csv"]
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        kept: list[dict] = []
        if resume_step is not None and os.path.exists(path):
            with open(path, newline="") as f:
                kept = [r for r in csv.DictReader(f) if r.get("step") and int(r["step"]) <= resume_step]
        tmp = path + ".tmp"
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=FIELDS, extrasaction="ignore")
            w.writeheader()
            for r in kept:
                w.writerow({k: r.get(k, "") for k in FIELDS})
        os.replace(tmp, path)
        self.time_offset = max((float(r["time_s"]) for r in kept if r.get("time_s")), default=0.0)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is optional
                SummaryWriter = None
            if SummaryWriter is not None:
                self.tb = SummaryWriter(self.paths["tensorboard"], purge_step=resume_step + 1
                                        if resume_step is not None else None)

    def log(self, row: dict) -> None:
        if not self.enabled:
            return
        with open(self.paths["csv"], "a", newline="") as f:
            csv.DictWriter(f, fieldnames=FIELDS, extrasaction="ignore").writerow(
                {k: _cell(row.get(k)) for k in FIELDS})
            f.flush()
        if self.tb is not None:
            step = int(row["step"])
            prefix = "epoch" if row.get("kind") == "epoch" else "step"
            for k, v in row.items():
                if k in ("kind", "epoch", "step") or v is None:
                    continue
                if isinstance(v, (int, float)) and math.isfinite(v):
                    group = "val" if k.startswith("val_") else prefix
                    self.tb.add_scalar(f"{group}/{k}", v, step)
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
            self.tb = None


def plot_metrics(csv_path, png_path=None) -> str:
    """Draw the curves of a metrics CSV into a PNG (default: the CSV's name with .png); returns its path.

    Four panels against the optimiser step: the loss terms (log scale; step rows thin, epoch rows with markers),
    validation JPE and JOE / constrained JOE, the learning rate, training frames/s."""
    from matplotlib.figure import Figure  # no pyplot: no backend or global figure state is touched

    from occlu.core.atomic import atomic_path

    rows = read_metrics(csv_path)
    if png_path is None:
        png_path = os.fspath(csv_path)
        png_path = (png_path[:-4] if png_path.endswith(".csv") else png_path) + ".png"
    fig = Figure(figsize=(11, 7), layout="constrained")
    ax = fig.subplots(2, 2)

    def series(kind, key):
        pts = [(r["step"], r[key]) for r in rows if r["kind"] == kind and key in r and "step" in r]
        return [p[0] for p in pts], [p[1] for p in pts]

    a = ax[0, 0]
    for i, term in enumerate(LOSS_TERMS):
        key = f"loss_{term}"
        colour = f"C{i}"
        x, y = series("step", key)
        if x:
            a.plot(x, y, color=colour, lw=0.8, alpha=0.6)
        x, y = series("epoch", key)
        if x:
            a.plot(x, y, color=colour, marker="o", ms=3, lw=1.5, label=term)
    if a.lines:
        a.set_yscale("log")
        a.legend(fontsize=7, ncol=2)
    a.set_title("training loss terms (epoch means; thin: per logged steps)")
    a.set_xlabel("step")

    a = ax[0, 1]
    x, y = series("epoch", "val_jpe_cm")
    if x:
        a.plot(x, y, "C0o-", ms=3, label="JPE cm")
        a.set_ylabel("JPE (cm)", color="C0")
    b2 = a.twinx()
    for key, style, label in (("val_joe_deg", "C1s-", "JOE deg (all joints)"),
                              ("val_joe_constrained_deg", "C2^-", "JOE deg (constrained joints)")):
        x, y = series("epoch", key)
        if x:
            b2.plot(x, y, style, ms=3, label=label)
    b2.set_ylabel("JOE (deg)")
    handles = a.get_legend_handles_labels()[0] + b2.get_legend_handles_labels()[0]
    if handles:
        a.legend(handles, [h.get_label() for h in handles], fontsize=7)
    a.set_title("validation")
    a.set_xlabel("step")

    for a, key, title in ((ax[1, 0], "lr", "learning rate"), (ax[1, 1], "frames_per_s", "training frames/s")):
        for kind, style in (("step", "-"), ("epoch", "o-")):
            x, y = series(kind, key)
            if x:
                a.plot(x, y, style, ms=3, lw=1, label=kind)
        if a.lines:
            a.legend(fontsize=7)
        a.set_title(title)
        a.set_xlabel("step")
    fig.suptitle(os.path.basename(os.fspath(csv_path)))
    with atomic_path(png_path, ".tmp.png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    return png_path
