"""How rigidly each generated marker rides the bone its layout binds it to, and how far it drifts from its rest offset.

    .venv/bin/python benchmarks/marker_rigidity.py data.h5 [--max-sequences 40] [--worst 0]

``data.h5`` is a file of ``cmu-occlu generate`` (its clean ``markers``, ground-truth ``joints`` and
``joint_rotations``, and each sequence's body and marker placement). Per marker of the placement's layout, over up
to ``--max-sequences`` sequences spread evenly through the file (:mod:`occlu.analysis.marker_rigidity`):

* wobble (cm) of the marker in the frame of its layout bone, and of the best of that bone's parent and children --
  the bone the skin actually carries it with (a marker is flagged when another bone's wobble is under 0.7x);
* drift (cm): the mean over sequences of (the take's mean offset in the layout bone's frame - the offset with the
  sequence's body at rest, from ``solver/shape_prior.npz``), its length, and the spread of that drift between
  sequences.

The solver's calibration treats a marker as fixed on its layout bone and its body-shape prior puts it at its rest
offset; these columns say where generated data departs from both (docs/mocap_solve.md, "What is left").
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from occlu.analysis.marker_rigidity import bone_frame_offsets, candidate_bones, wobble  # noqa: E402
from occlu.formats.hdf5 import open_file  # noqa: E402
from occlu.markers.layout import load_layout  # noqa: E402
from solver.capture.shape_prior import shape_bank  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", type=Path, help="a generated HDF5 file")
    ap.add_argument("--max-sequences", type=int, default=40, help="sequences used, spread evenly (default 40)")
    ap.add_argument("--worst", type=int, default=0, help="print only the N markers of largest drift (0: all)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    bank = shape_bank()
    with open_file(str(a.file)) as f:
        names = [str(x) for x in f.attrs["marker_names"]]
        jn = [str(x) for x in f.attrs["joint_names"]]
        parents = np.asarray(f.attrs["joint_parents"])
        seq = f["sequences"]
        n_seq = len(seq["start"])
        pick = np.unique(np.linspace(0, n_seq - 1, max(1, min(a.max_sequences, n_seq))).astype(int))
        bodies = [json.loads(seq["body"][i]) for i in pick]
        placement = {b.get("placement") for b in bodies}
        if len(placement) != 1 or None in placement:
            print(f"{a.file}: sequences: one marker placement expected, found {sorted(map(str, placement))}",
                  file=sys.stderr)
            return 2
        layout = placement.pop()
        rules = {r.name: r for r in load_layout(layout).rules}
        cols = [c for c, n in enumerate(names) if n in rules]
        bones = [jn.index(rules[names[c]].bone) for c in cols]
        cands = [candidate_bones(parents, b) for b in bones]
        lay_names = bank.marker_names.get(layout, [])
        wob = np.full((len(pick), len(cols), max(len(c) for c in cands)), np.nan)
        drift = np.full((len(pick), len(cols), 3), np.nan)
        for k, i in enumerate(pick):
            s, n = int(seq["start"][i]), int(seq["length"][i])
            x = f["markers"][s:s + n][:, cols].astype(np.float64)
            j = f["joints"][s:s + n].astype(np.float64)
            r = f["joint_rotations"][s:s + n].astype(np.float64)
            for q in range(wob.shape[2]):
                use = [m for m in range(len(cols)) if q < len(cands[m])]
                wob[k, use, q] = wobble(x[:, use], j, r, [cands[m][q] for m in use])
            body = bodies[k].get("bank_name")
            if body in bank.body_names and layout in bank.marker_offsets:
                bi = bank.body_names.index(body)
                for m, c in enumerate(cols):
                    if names[c] in lay_names:
                        o = bone_frame_offsets(x[:, m:m + 1], j, r, bones[m])[:, 0].mean(0)
                        drift[k, m] = o - bank.marker_offsets[layout][bi, lay_names.index(names[c])]
    with warnings.catch_warnings():  # columns past a marker's candidates are all NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        w = np.nanmean(wob, 0) * 100.0  # (M, Q) cm
        d_mean = np.nanmean(drift, 0) * 100.0
        d_sd = np.linalg.norm(np.nanstd(drift, 0), axis=-1) * 100.0
    order = list(range(len(cols)))
    if a.worst:
        order = list(np.argsort(-np.nan_to_num(np.linalg.norm(d_mean, axis=-1))))[:a.worst]
    print(f"# Marker rigidity: {a.file.name}, layout {layout}, {len(pick)} of {n_seq} sequences "
          f"({time.perf_counter() - t0:.0f} s)\n")
    print("| marker | layout bone | wobble cm | best other bone | its wobble cm | drift from rest cm (x, y, z) | "
          "|drift| cm | drift spread cm |")
    print("|---|---|---:|---|---:|---|---:|---:|")
    for m in order:
        q = 1 + int(np.nanargmin(w[m, 1:len(cands[m])])) if len(cands[m]) > 1 else 0
        other = f"{jn[cands[m][q]]}" if q else "-"
        flag = " **" if q and w[m, q] < 0.7 * w[m, 0] else ""
        dm = d_mean[m]
        dtxt = "-" if not np.isfinite(dm).all() else f"{dm[0]:+.1f}, {dm[1]:+.1f}, {dm[2]:+.1f}"
        print(f"| {names[cols[m]]} | {jn[bones[m]]} | {w[m, 0]:.2f} | {other}{flag} | "
              f"{(w[m, q] if q else float('nan')):.2f} | {dtxt} | {np.linalg.norm(dm):.1f} | {d_sd[m]:.1f} |")
    print("\n** : the marker moves more rigidly with that bone (wobble under 0.7x its layout bone's)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
