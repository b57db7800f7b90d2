"""End-to-end generation on the built-in motions (small: 30 fps, short windows)."""
import hashlib
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from cli.occlu_cli import main
from occlu.core.errors import InputError
from occlu.pipeline.generate import GenerateConfig, generate, run_job
from occlu.pipeline.plan import load_source, plan_jobs, sequence_seed, source_stem, unique_name
from occlu.pipeline.resources import Resources

SMALL = dict(layouts=["rig8"], motions=["builtin:walk", "builtin:squat"], fps=30, window=45, seed=7)


def sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_same_seed_gives_a_bit_identical_file_and_another_seed_does_not(tmp_path):
    a = generate(GenerateConfig(**SMALL), tmp_path / "a.h5", quiet=True)
    generate(GenerateConfig(**SMALL), tmp_path / "b.h5", quiet=True)
    generate(GenerateConfig(**{**SMALL, "seed": 8}), tmp_path / "c.h5", quiet=True)
    assert sha(tmp_path / "a.h5") == sha(tmp_path / "b.h5")
    assert sha(tmp_path / "a.h5") != sha(tmp_path / "c.h5")
    assert a["sequences"] >= 2 and a["frames"] == a["frames_generated"]
    assert not list(tmp_path.glob("*.parts-*")) and not list(tmp_path.glob("*.tmp*"))


def test_file_follows_the_schema_and_masks_agree(tmp_path):
    generate(GenerateConfig(**SMALL), tmp_path / "d.h5", quiet=True)
    with h5py.File(tmp_path / "d.h5") as f:
        m, obs, vis = f["markers"][:], f["observed"][:], f["visible"][:]
        cams, shifted = f["camera_count"][:], f["shifted"][:]
        assert m.shape[1:] == (56, 3) and f["joints"].shape[1:] == (31, 3)
        assert f["joint_rotations"].shape[1:] == (31, 3, 3)
        assert list(f.attrs["marker_names"])[:3] == ["ARIEL", "C7", "CLAV"]
        assert np.isnan(obs[~vis]).all() and not np.isnan(obs[vis]).any()
        assert not (shifted & ~vis).any()
        # a marker the cameras cannot reconstruct is never visible; random occlusion hides some more
        assert not (vis & (cams < 2)).any()
        assert (~vis & (cams >= 2)).any()
        # unshifted visible markers are exactly the clean ones; shifted ones moved at most 0.3 m per axis
        keep = vis & ~shifted
        np.testing.assert_array_equal(obs[keep], m[keep])
        d = np.abs(obs[shifted] - m[shifted])
        assert d.max() <= 0.3 + 1e-6 and d.max() > 0.01
        # feet near the floor, rotations orthonormal
        assert -0.05 < np.nanmin(m[..., 2]) < 0.15
        r = f["joint_rotations"][:50]
        np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-5)
        starts, lengths = f["sequences/start"][:], f["sequences/length"][:]
        assert starts[0] == 0 and (np.diff(starts) == lengths[:-1]).all() and lengths.sum() == len(m)


def test_raytrace_only_and_random_only(tmp_path):
    generate(GenerateConfig(**{**SMALL, "occlusion": "raytrace"}), tmp_path / "r.h5", quiet=True)
    generate(GenerateConfig(**{**SMALL, "occlusion": "random"}), tmp_path / "n.h5", quiet=True)
    with h5py.File(tmp_path / "r.h5") as f:
        np.testing.assert_array_equal(f["visible"][:], f["camera_count"][:] >= 2)
        assert not f["shifted"][:].any()
    with h5py.File(tmp_path / "n.h5") as f:
        assert (f["camera_count"][:] == 0).all() and f["shifted"][:].any()
        assert 0.02 < 1 - f["visible"][:].mean() < 0.2


def test_resume_keeps_finished_sequences_and_gives_the_same_file(tmp_path):
    cfg = GenerateConfig(**SMALL)
    generate(cfg, tmp_path / "full.h5", quiet=True)
    # an interrupted run: only the first job finished, its parts are on disk
    out = tmp_path / "resumed.h5"
    sources = SMALL["motions"]
    counts = {s: load_source(s, cfg.fps).num_frames for s in sources}
    jobs = plan_jobs(cfg, sources, counts, ["rig8"])
    from occlu.cameras.rig import resolve_layout
    parts = out.with_name(f"{out.name}.parts-{cfg.digest()}")
    parts.mkdir()
    run_job(Resources(cfg, {"rig8": str(resolve_layout("rig8"))}), jobs[0], parts)
    summary = generate(GenerateConfig(**SMALL), out, resume=True, quiet=True)
    assert summary["resumed_sequences"] == len(jobs[0].sequences)
    assert summary["frames_generated"] == sum(b - a for _, a, b, _ in jobs[1].sequences)
    assert sha(out) == sha(tmp_path / "full.h5")


def test_stems_and_the_one_de_duplication(tmp_path):
    assert [source_stem(s) for s in ("builtin:walk", "a/01_02.amc", "b/walk.bvh.gz", "c/take.npz", "d/x.BVH")] == \
        ["walk", "01_02", "walk", "take", "x"]
    used: set[str] = set()
    assert [unique_name(n, used) for n in ("walk", "walk", "run", "walk")] == ["walk", "walk~2", "run", "walk~3"]
    cfg = GenerateConfig(**SMALL)
    jobs = plan_jobs(cfg, ["x/walk.bvh", "y/walk.bvh"], {"x/walk.bvh": 40, "y/walk.bvh": 40}, ["rig8"])
    assert [j.sequences[0][0] for j in jobs] == ["walk", "walk~2"]


def test_sequence_seed_depends_on_seed_and_id_only():
    assert sequence_seed(1, "walk#0") == sequence_seed(1, "walk#0")
    assert len({sequence_seed(1, "walk#0"), sequence_seed(2, "walk#0"), sequence_seed(1, "walk#1")}) == 3


def test_bad_inputs_stop_before_work_and_leave_no_file(tmp_path):
    bad_rig = tmp_path / "bad.yaml"
    bad_rig.write_text("version: 1\ncameras: []\n")
    with pytest.raises(InputError, match="bad.yaml"):
        generate(GenerateConfig(**{**SMALL, "layouts": [str(bad_rig)]}), tmp_path / "x.h5", quiet=True)
    assert not (tmp_path / "x.h5").exists()
    broken = tmp_path / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n")
    summary = generate(GenerateConfig(**{**SMALL, "motions": [str(broken), "builtin:walk"]}), tmp_path / "y.h5",
                       quiet=True)
    assert len(summary["errors"]) == 1 and "broken.bvh" in summary["errors"][0]["error"]
    with pytest.raises(InputError, match="broken.bvh"):
        generate(GenerateConfig(**{**SMALL, "motions": [str(broken)], "on_error": "stop"}), tmp_path / "z.h5",
                 quiet=True)
    assert not (tmp_path / "z.h5").exists()
    with pytest.raises(InputError, match="exists"):
        generate(GenerateConfig(**SMALL), tmp_path / "y.h5", quiet=True)


def test_cli_generate_and_info(tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli.h5"
    r = runner.invoke(main, ["generate", "--motions", "builtin:kneel", "--fps", "30", "--out", str(out), "-q",
                             "--layout", "rig6", "--layout", "rig12", "--layout-mode", "all"])
    assert r.exit_code == 0, r.output
    assert "occluded marker-frames" in r.output and "rig12, rig6" in r.output
    r = runner.invoke(main, ["info", str(out)])
    assert r.exit_code == 0 and "kneel@rig6" in r.output and "kneel@rig12" in r.output
    r = runner.invoke(main, ["generate", "--out", str(tmp_path / "w.h5"), "--fps", "-1"])
    assert r.exit_code == 2 and r.output.strip().startswith("error:") and "--fps" in r.output


def test_generate_with_a_user_smpl_model(tmp_path):
    from smpl_synth import make_model, write_npz

    model = write_npz(tmp_path / "smpl.npz", make_model())
    cfg = GenerateConfig(**{**SMALL, "motions": ["builtin:walk"], "smpl_model": str(model)})
    s = generate(cfg, tmp_path / "smpl.h5", quiet=True)
    with h5py.File(tmp_path / "smpl.h5") as f:
        names = [n.decode() if isinstance(n, bytes) else n for n in f.attrs["joint_names"]]
        assert names[0] == "pelvis" and f["joints"].shape[1] == 24
        assert np.isfinite(f["markers"][:]).all() and s["frames"] > 0
        import json
        assert "betas" in json.loads(f["sequences/body"][0])
    with pytest.raises(InputError, match="--smpl-model"):
        GenerateConfig(**{**SMALL, "smpl_model": str(model), "bodies": ["0"]}).validate()


def test_speed_factors_plan_and_generate(tmp_path):
    cfg = GenerateConfig(**{**SMALL, "motions": ["builtin:walk"], "window": None, "speeds": [1.0, 0.5]})
    jobs = plan_jobs(cfg, ["builtin:walk"], {"builtin:walk": 100}, ["rig8"])
    assert [(j.speed, j.sequences) for j in jobs] == [(1.0, [("walk", 0, 100, "rig8")]),
                                                      (0.5, [("walk%x0.5", 0, 199, "rig8")])]
    generate(cfg, tmp_path / "s.h5", quiet=True)
    plain = GenerateConfig(**{**SMALL, "motions": ["builtin:walk"], "window": None})
    generate(plain, tmp_path / "p.h5", quiet=True)
    with h5py.File(tmp_path / "s.h5") as f, h5py.File(tmp_path / "p.h5") as g:
        names = [n.decode() if isinstance(n, bytes) else n for n in f["sequences/name"][:]]
        n = int(g["sequences/length"][0])
        assert names == ["walk", "walk%x0.5"] and list(f["sequences/length"][:]) == [n, 2 * n - 1]
        np.testing.assert_array_equal(f["markers"][:n], g["markers"][:])  # factor 1: the sequence as before
        assert "speeds" not in g.attrs["config"] and "speeds" in f.attrs["config"]
    for bad, msg in (([0.0], "between"), ([1.0, 1.0], "twice"), ([], "at least one")):
        with pytest.raises(InputError, match=msg):
            GenerateConfig(**{**SMALL, "speeds": bad}).validate()
    out = tmp_path / "bad.h5"
    r = CliRunner().invoke(main, ["generate", "--motions", "builtin:walk", "--speed", "0.5", "--speed", "20",
                                  "--out", str(out), "-q"])
    assert r.exit_code == 2 and "--speed" in r.output and not out.exists()
