"""Large files (issue 15): `mocap-solve eval`, `cmu-occlu stats / oversample / export / info` and the training
loader read an HDF5 file a sequence (or a bounded chunk of frames) at a time, and give what the whole-file
computation gives. Every read of a per-frame dataset is recorded: none may span more than the longest sequence."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import solver_synth
from occlu.formats import hdf5

LENGTHS = [40, 95, 23, 140, 61, 77, 12, 88]  # the longest sequence: 140 frames of 536 in all


def write_file(path, lengths=LENGTHS, seed=0) -> None:
    """Sequences of the solver's synthetic chain (tests/solver_synth.py), of different lengths, through the
    project's own DatasetWriter."""
    rng = np.random.default_rng(seed)
    names = sorted(solver_synth.MARKERS)
    header = hdf5.DatasetHeader(names, solver_synth.JOINTS, solver_synth.PARENTS, generator_version="test")
    with hdf5.DatasetWriter(path, header) as w:
        for i, n in enumerate(lengths):
            mk, p, g = solver_synth.sequence(n, rng)
            m = mk.shape[1]
            vis = rng.random((n, m)) >= rng.uniform(0, 0.4, (n, 1))
            vis[: n // 4, i % m] = False  # an edge gap, and an interior one
            vis[n // 2: n // 2 + 3, (i + 3) % m] = False
            shifted = vis & (rng.random((n, m)) < 0.05)
            obs = (mk + shifted[..., None] * rng.uniform(-0.05, 0.05, (n, m, 3))).astype(np.float32)
            obs[~vis] = np.nan
            w.append(hdf5.SequenceRecord(
                name=f"take{i}", markers=mk, observed=obs, visible=vis, camera_count=vis * (2 + i % 3),
                shifted=shifted, joints=p, joint_rotations=g, fps=[60.0, 120.0][i % 2], source=f"src{i // 2}",
                layout="synthetic"))


@pytest.fixture(scope="module")
def h5(tmp_path_factory):
    path = tmp_path_factory.mktemp("stream") / "data.h5"
    write_file(path)
    return path


@pytest.fixture()
def reads(monkeypatch):
    """Frames of every read of a per-frame dataset through occlu.formats.hdf5 (all readers go through it)."""
    seen: list[tuple[str, int]] = []
    read = hdf5._read

    def tracking(f, name, sel):
        out = read(f, name, sel)
        if name in hdf5.FRAME_FIELDS:
            seen.append((name, int(np.shape(out)[0])))
        return out

    monkeypatch.setattr(hdf5, "_read", tracking)
    return seen


def whole(path) -> dict[str, np.ndarray]:
    with hdf5.open_dataset(path) as ds:
        return {k: ds.read_field(k) for k in hdf5.FRAME_FIELDS} | {"table": ds.sequence_table()}


def assert_bounded(reads, limit=max(LENGTHS)):
    assert reads, "nothing was read through occlu.formats.hdf5"
    assert max(n for _, n in reads) <= limit, max(reads, key=lambda r: r[1])


# ------------------------------------------------------------------------------------------------------ stats
def test_gap_lengths_give_numpys_median_and_percentile_bit_for_bit():
    from occlu.analysis.stats import GapLengths

    rng = np.random.default_rng(3)
    for _ in range(300):
        g, parts = GapLengths(), []
        for _ in range(rng.integers(1, 4)):
            fps = float(rng.choice([30.0, 60.0, 100.0, 120.0, 29.97]))
            n = rng.integers(1, rng.choice([3, 30, 300]), size=rng.integers(1, 60))
            g.add(n, fps)
            parts.append(n / fps)
        v = np.concatenate(parts)
        assert g.median() == float(np.median(v)) and g.max() == float(v.max()) and len(g) == len(v)
        for q in (90, 10, 50, 99, 0, 100):
            assert g.percentile(q) == float(np.percentile(v, q)), (q, len(v))
    assert GapLengths().median() == GapLengths().percentile(90) == GapLengths().max() == 0.0


def test_stats_read_a_sequence_at_a_time_and_match_the_whole_file(h5, reads):
    from occlu.analysis.stats import compute_stats, stats_from_files
    from occlu.core.capture import Capture
    from occlu.core.marker_names import normalise_labels

    streamed = stats_from_files([h5])
    assert_bounded(reads)
    a = whole(h5)  # the captures cut from whole-file arrays, all in memory at once
    t = a["table"]
    names = sorted(solver_synth.MARKERS)
    caps = []
    for s, n, nm, fps in zip(t["start"], t["length"], t["name"], t["fps"]):
        vis = a["visible"][s:s + n]
        pos = a["observed"][s:s + n].astype(np.float64)
        pos[~vis] = np.nan
        caps.append(Capture(normalise_labels(names), pos, vis, float(fps), str(h5), labels=names, name=nm))
    assert json.dumps(streamed, sort_keys=True) == json.dumps(compute_stats(caps), sort_keys=True)
    assert streamed["totals"]["takes"] == len(LENGTHS) and streamed["totals"]["n_interior_gaps"] > 0


def test_load_capture_of_one_hdf5_sequence_reads_only_that_one(h5, reads):
    from occlu.formats import iter_captures, load_capture

    cap = load_capture(h5, sequence="take3")
    assert cap.n_frames == 140 and [n for _, n in reads] == [140, 140]
    it = iter_captures(h5)
    assert next(it).name == "take0" and len(reads) == 4  # the next sequence is not read before it is asked for
    it.close()


# ------------------------------------------------------------------------------------------------------- eval
def _reference_eval(model, path) -> dict:
    """The whole-file computation: every frame's metrics concatenated, then means (in float64)."""
    from solver.data import read_frames, read_info
    from solver.evaluate import METRICS, SEVERITY_THRESHOLDS, _frame_metrics, constrained_joints
    from solver.infer import solve

    info = read_info(path)
    per = []
    with hdf5.open_file(path) as f:
        for a, b in info.ranges():
            fr = read_frames(f, a, b)
            pred = solve(model, fr["observed"], fr["visible"], batch_size=2048, device=torch.device("cpu"))
            per.append(_frame_metrics(*pred, fr))

    def means(ms):
        out = {}
        for k in METRICS:
            v = np.concatenate([m[k] for m in ms]).astype(np.float64)
            v = v[np.isfinite(v)]
            out[k] = float(v.mean()) if len(v) else None
        return out

    allj = np.concatenate([m["joe_per_joint"] for m in per])
    idx = [info.joint_names.index(n) for n in constrained_joints(info.joint_names, info.marker_names)]
    by = {}
    for t in SEVERITY_THRESHOLDS:
        chosen = [m for m in per if (m["occluded_fraction"] > t / 100).mean() > 0.5]
        by[f"over_{t}pct"] = {"sequences": len(chosen), **(means(chosen) if chosen else {})}
    return {"frames": int(sum(len(m["jpe_cm"]) for m in per)), **means(per),
            "occluded_fraction": float(np.concatenate([m["occluded_fraction"] for m in per]).mean()),
            "joe_deg_per_joint": dict(zip(info.joint_names, allj.mean(0).tolist())),
            "joe_constrained_deg": float(allj[:, idx].mean()), "by_severity": by}


def _tiny_model(path):
    from solver.data import read_info
    from solver.model import OpenMoCapSolver, SolverConfig, reference_indices

    torch.manual_seed(0)
    info = read_info(path)
    ref = reference_indices(info.marker_names)
    return OpenMoCapSolver(SolverConfig(d_model=16, heads=2, pos_layers=1, rot_layers=1), len(info.marker_names),
                           len(info.joint_names), ref, torch.zeros(len(ref), 3), 1.0).eval()


@pytest.fixture()
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_eval_streams_sequences_and_matches_the_whole_file_means(h5, reads, one_thread):
    from solver.evaluate import evaluate

    model = _tiny_model(h5)
    got = evaluate(model, h5, progress=False, device=torch.device("cpu"))
    assert_bounded(reads)
    ref = _reference_eval(model, h5)
    assert got["frames"] == ref["frames"] == sum(LENGTHS) and got["sequences"] == len(LENGTHS)
    for key in ("jpe_cm", "joe_deg", "occluded_marker_error_cm", "shifted_marker_error_cm",
                "visible_marker_error_cm", "occluded_fraction", "joe_constrained_deg"):
        assert got[key] == pytest.approx(ref[key], rel=1e-12), key
    assert got["joe_deg_per_joint"] == ref["joe_deg_per_joint"]  # frames added in the same order: exact
    for key, r in ref["by_severity"].items():
        g = got["by_severity"][key]
        assert g["sequences"] == r["sequences"]
        for k, v in r.items():
            assert g[k] == pytest.approx(v, rel=1e-12), (key, k)
    assert [s["name"] for s in got["per_sequence"]] == [f"take{i}" for i in range(len(LENGTHS))]


# ------------------------------------------------------------------------------------------ oversample, export
@pytest.mark.parametrize("mode", ["weights", "copies"])
def test_oversample_reads_in_bounded_chunks_and_writes_the_same_bytes(h5, tmp_path, reads, monkeypatch, mode):
    import occlu.analysis.oversample as os_module

    cfg = dict(mode=mode, by="occluded-ratio", seed=1)
    big = os_module.oversample(h5, tmp_path / "big.h5", os_module.OversampleConfig(**cfg))
    monkeypatch.setattr(os_module, "READ_FRAMES", 50)  # chunks that cut through sequences
    del reads[:]
    small = os_module.oversample(h5, tmp_path / "small.h5", os_module.OversampleConfig(**cfg))
    assert_bounded(reads)
    assert big == small and (tmp_path / "big.h5").read_bytes() == (tmp_path / "small.h5").read_bytes()
    with hdf5.open_dataset(h5) as ds:
        np.testing.assert_array_equal(os_module.occluded_ratio(ds), 1.0 - ds.read_field("visible").mean(axis=1))


def test_export_reads_a_sequence_at_a_time(h5, tmp_path, reads):
    from cli.occlu_cli import main

    r = CliRunner().invoke(main, ["export", str(h5), "--format", "openmocap-npz", "--out", str(tmp_path), "-q"])
    assert r.exit_code == 0, r.output
    assert_bounded(reads)
    a = whole(h5)
    s, n = int(a["table"]["start"][3]), int(a["table"]["length"][3])
    with np.load(tmp_path / "take3.npz") as z:
        np.testing.assert_array_equal(z["M"], a["markers"][s:s + n])
        np.testing.assert_array_equal(z["J_R"], a["joint_rotations"][s:s + n])


def test_writing_c3d_files_keeps_no_memory_behind(tmp_path):
    """ezc3d 1.7.2 kept a double copy of every file's camera masks (occlu.formats.c3d works around it): writing
    many files must not add up."""
    import gc
    import tracemalloc

    from occlu.formats.c3d import write_c3d

    pts = np.random.default_rng(0).normal(size=(2000, 56, 3))
    labels = [f"M{i}" for i in range(56)]
    write_c3d(tmp_path / "warm.c3d", pts, labels, 60.0)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for i in range(3):  # each file's masks as doubles: 6.3 MB
            write_c3d(tmp_path / f"{i}.c3d", pts, labels, 60.0)
        gc.collect()
        kept = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert kept < 1_000_000, kept
    assert (tmp_path / "0.c3d").read_bytes() == (tmp_path / "warm.c3d").read_bytes()


def test_dataset_summary_in_chunks_equals_the_whole_file(h5, reads, monkeypatch):
    import occlu.pipeline.generate as gen

    monkeypatch.setattr(gen, "SUMMARY_READ_FRAMES", 64)
    s = gen.dataset_summary(h5)
    assert_bounded(reads)
    a = whole(h5)
    vis = a["visible"]
    assert s["occluded_pct"] == round(100 * float(1 - vis.mean()), 3)
    assert s["mean_cameras_per_marker"] == round(float(a["camera_count"].mean()), 3)
    assert s["shifted_pct"] == round(100 * float(a["shifted"].mean()), 3)
    per_marker = 1 - vis.mean(axis=0)
    names = sorted(solver_synth.MARKERS)
    assert s["most_occluded"] == [(names[i], round(100 * float(per_marker[i]), 2)) for i in np.argsort(-per_marker)[:5]]
    assert s["frames"] == sum(LENGTHS) and s["longest_gap_frames"] >= 140 // 4


# ------------------------------------------------------------------------------------------- training loader
def test_the_training_loader_reads_chunk_blocks_only(h5, reads):
    from solver.data import FrameStream, read_info, sample_frames

    info = read_info(h5)
    stream = FrameStream(h5, info.ranges(), batch_size=32, shuffle=True, seed=0, block=64, buffer_blocks=2)
    frames = sum(len(b["visible"]) for b in stream)
    assert frames == sum(LENGTHS)
    sample_frames(h5, info.ranges(), 100, np.random.default_rng(0), block=64)
    assert_bounded(reads, limit=64)
