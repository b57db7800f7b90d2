"""Generate a data set whose markers ride their layout bones rigidly: what the solver's joint error is without skin.

    .venv/bin/python benchmarks/rigid_markers.py [--markers all|NAME,NAME...] -- GENERATE-OPTIONS...

runs ``cmu-occlu generate GENERATE-OPTIONS`` (every option of it, e.g. ``--seed 11 --placement-jitter 0 --out
rigid.h5``) with one change: after each frame's markers are placed on the skinned mesh, the chosen markers (default:
all) are moved to where their layout bone carries them rigidly, ``S_j(t) p_rest`` (``S_j`` the bone's skinning
matrix, ``p_rest`` the marker on the body at rest, placement jitter included). Visibility is still traced at the
markers' skin positions (a rigid point can sink a few millimetres into the skin, and the tracer would then call it
hidden), so the occlusion is the skin markers'; the observed and clean marker positions are the rigid ones.

This is an analysis tool, not a generator mode: real skin markers slide (docs/markers.md, "How rigidly a generated
marker rides its bone"), and the generated sets keep them on the skin. It answers one question, how much of the
capture-level solve's joint error on generated takes comes from the markers not being rigid on the bones the solver
binds them to: ``mocap-solve eval rigid.h5 --mode capture`` against the same command on a set generated without
this script (docs/mocap_solve.md, "Where the joint-rotation error is").
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import occlu.pipeline.sequence as sequence  # noqa: E402
from occlu.body.skinning import skinning_matrices  # noqa: E402
from occlu.markers.layout import canonical_indices, place_markers  # noqa: E402


def rigid_simulate(names: set[str] | None):
    """``sequence.simulate`` with the markers named (None: all) moved to their layout bone's rigid motion."""
    skin_simulate = sequence.simulate

    def simulate(res, body, target, global_transforms, placed, *args, **kwargs):
        markers, counts = skin_simulate(res, body, target, global_transforms, placed, *args, **kwargs)
        bone_index = canonical_indices(body)
        rest = np.asarray(place_markers(placed, body.rest_vertices, body.faces), dtype=np.float64)
        mats = skinning_matrices(global_transforms, body.skeleton.rest_global())
        for m, (name, bone) in enumerate(zip(placed.names, placed.bones)):
            if (names is None or name in names) and bone in bone_index:
                s = mats[:, bone_index[bone]]
                markers[:, m] = np.einsum("tij,j->ti", s[:, :3, :3], rest[m]) + s[:, :3, 3]
        return markers, counts

    return simulate


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    own, rest = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else ([], argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--markers", default="all", help="'all' or comma-separated marker names to make rigid")
    a = ap.parse_args(own)
    names = None if a.markers == "all" else {n.strip() for n in a.markers.split(",") if n.strip()}
    sequence.simulate = rigid_simulate(names)
    from cli.occlu_cli import main as occlu_main

    occlu_main(args=["generate", *rest], prog_name="cmu-occlu")   # exits with the command's status
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
