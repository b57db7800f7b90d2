"""`cmu-occlu generate --dask`: the same jobs on a Dask cluster give the arrays of `--workers 1`, with parts sent
back or written to a shared folder, resumed, and with a worker killed in the middle of a job."""
from __future__ import annotations

import logging
import os
import signal
import threading
import time
from pathlib import Path

import distributed
import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from cli.occlu_cli import main
from occlu.cameras.rig import resolve_layout
from occlu.core.errors import InputError
from occlu.pipeline.cluster import parse_spec
from occlu.pipeline.generate import GenerateConfig, generate, run_job
from occlu.pipeline.plan import load_source, plan_jobs
from occlu.pipeline.resources import Resources

SMALL = dict(layouts=["rig8"], motions=["builtin:squat", "builtin:twist", "builtin:kneel"], fps=20, window=30,
             seed=11)


def assert_same_arrays(a: Path, b: Path):
    with h5py.File(a) as fa, h5py.File(b) as fb:
        names = []
        fa.visit(names.append)
        other = []
        fb.visit(other.append)
        assert names == other
        for n in names:
            if isinstance(fa[n], h5py.Dataset):
                np.testing.assert_array_equal(fa[n][()], fb[n][()], err_msg=n)
        assert dict(fa.attrs) .keys() == dict(fb.attrs).keys()
        for k in fa.attrs:
            assert np.array_equal(fa.attrs[k], fb.attrs[k]), k


@pytest.fixture(scope="module")
def one_worker_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("w1") / "w1.h5"
    generate(GenerateConfig(**SMALL), out, workers=1, quiet=True)
    return out


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=logging.ERROR) as c, distributed.Client(c) as client:
        yield c, client


def test_a_two_worker_local_cluster_gives_the_arrays_of_one_worker(tmp_path, one_worker_file):
    out = tmp_path / "d2.h5"
    summary = generate(GenerateConfig(**SMALL), out, dask="local:2", quiet=True)
    assert summary["sequences"] == 9 and summary["frames_generated"] == summary["frames"]
    assert_same_arrays(out, one_worker_file)
    assert out.read_bytes() == one_worker_file.read_bytes()  # and the file's very bytes
    assert not list(tmp_path.glob("*.parts-*"))


def test_existing_cluster_shared_folder_and_resume(tmp_path, cluster, one_worker_file):
    c, _client = cluster
    shared = tmp_path / "shared"
    shared.mkdir()
    out = tmp_path / "s.h5"
    generate(GenerateConfig(**SMALL), out, dask=c.scheduler_address, dask_shared_dir=shared, quiet=True)
    assert_same_arrays(out, one_worker_file)
    assert not list(shared.iterdir())  # the resume folder in the shared one is gone after the merge

    # an interrupted run: the first job's parts on disk; the cluster does the rest
    cfg = GenerateConfig(**SMALL)
    out = tmp_path / "r.h5"
    counts = {s: load_source(s, cfg.fps).num_frames for s in cfg.motions}
    jobs = plan_jobs(cfg, cfg.motions, counts, ["rig8"])
    parts = out.with_name(f"{out.name}.parts-{cfg.digest()}")
    parts.mkdir()
    run_job(Resources(cfg, {"rig8": str(resolve_layout("rig8"))}), jobs[0], parts)
    summary = generate(cfg, out, dask=c.scheduler_address, resume=True, quiet=True)
    assert summary["resumed_sequences"] == len(jobs[0].sequences)
    assert summary["frames_generated"] == sum(b - a for j in jobs[1:] for _, a, b, _ in j.sequences)
    assert out.read_bytes() == one_worker_file.read_bytes()


@pytest.mark.skipif(os.name != "posix", reason="SIGKILL is POSIX")
def test_a_worker_killed_mid_job_is_retried_and_the_file_is_the_same(tmp_path, cluster):
    c, client = cluster
    cfg = dict(layouts=["rig8"], motions=["builtin:walk", "builtin:squat", "builtin:twist"], fps=60, seed=4)
    ref = tmp_path / "ref.h5"
    generate(GenerateConfig(**cfg), ref, workers=1, quiet=True)

    out = tmp_path / "k.h5"
    box: dict = {}

    def run():
        try:
            box["summary"] = generate(GenerateConfig(**cfg), out, dask=c.scheduler_address, quiet=True)
        except BaseException as err:  # noqa: BLE001 - reported below
            box["error"] = err

    t = threading.Thread(target=run)
    t0 = time.time()
    t.start()
    victim = None
    deadline = time.monotonic() + 120
    while victim is None and t.is_alive() and time.monotonic() < deadline:
        for addr, keys in client.processing().items():
            if any(str(k).startswith("occlu-job-") for k in keys):
                victim = addr
                break
        else:
            time.sleep(0.02)
    assert victim is not None, "no job was seen running: the workload is too small to kill a worker in"
    pid = client.run(os.getpid, workers=[victim])[victim]
    os.kill(pid, signal.SIGKILL)  # the nanny starts a new worker process; the scheduler gives the job to a live one
    t.join(timeout=300)
    assert not t.is_alive() and "error" not in box, box.get("error")
    assert box["summary"]["sequences"] == 3
    assert out.read_bytes() == ref.read_bytes()
    assert pid not in client.run(os.getpid).values()  # that process really died

    def starts(dask_scheduler):  # how often the scheduler sent each of our jobs to a worker
        n: dict = {}
        for key, _start, finish, *_rest, stamp in dask_scheduler.transition_log:
            if str(key).startswith("occlu-job-") and finish == "processing" and stamp >= t0:
                n[str(key)] = n.get(str(key), 0) + 1
        return n

    assert max(client.run_on_scheduler(starts).values()) >= 2, "the killed worker's job was not given out again"


def test_bad_dask_specs_are_one_line_errors_before_any_work(tmp_path):
    for bad in ("local:0", "local:x", "nowhere", "missing.json"):
        with pytest.raises(InputError):
            parse_spec(bad)
    assert parse_spec("local:3").workers == 3 and parse_spec("tcp://h:8786").address == "tcp://h:8786"
    for extra in (["--dask", "local:0"], ["--dask", "local:2", "--workers", "2"], ["--dask-shared-dir", str(tmp_path)],
                  ["--dask", "local:1", "--dask-shared-dir", str(tmp_path / "nope")]):
        r = CliRunner().invoke(main, ["generate", "--out", str(tmp_path / "x.h5"), "--quiet", *extra])
        assert r.exit_code == 2, r.output
        assert r.output.startswith("error:") and len(r.output.strip().splitlines()) == 1
    assert not list(tmp_path.glob("x.h5*"))
