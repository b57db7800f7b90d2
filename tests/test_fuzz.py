"""No input file crashes the process: property-based fuzzing (hypothesis) of every kind of file the CLIs read.

Small real files (a C3D, a BVH cut to a few frames, the SFU text cut to a few rows, a rig YAML, a marker layout
YAML) and files the test writes (a TRC, a tiny HDF5 from ``cmu-occlu generate``) are mutated -- bits flipped,
bytes inserted or deleted, files truncated, lines swapped or dropped, numbers replaced by huge / NaN / negative /
garbage values, counts changed -- and then

* the library reader either returns or raises :class:`InputError` (one line), nothing else;
* the commands that read such a file (``mocap-solve IN OUT.bvh``, ``mocap-solve eval``, ``cmu-occlu stats``,
  ``cmu-occlu info``, ``cmu-occlu generate``) exit 0 or 2, print no traceback, and leave no output file (nor a
  temporary one) when they exit 2.

C3D files go through ezc3d's C++ code, where a bad file used to be a segmentation fault: they are read in a
separate worker process (a crash shows as a signal exit there instead of killing pytest), and a few whole CLI runs
are real subprocesses. Everything else runs in-process with click's CliRunner. ``derandomize=True``: the same
examples on every run.
"""
from __future__ import annotations

import math
import os
import re
import select
import struct
import subprocess
import sys
import textwrap
import traceback
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from occlu.core.errors import InputError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
needs_data = pytest.mark.skipif(not SHARED.is_dir(), reason=f"real data not found at {SHARED}")


#: OCCLU_FUZZ_SCALE=10 runs ten times as many examples (a longer local hunt; CI keeps the default 1)
FUZZ_SCALE = max(1, int(os.environ.get("OCCLU_FUZZ_SCALE", "1") or 1))


def fuzz(n: int):
    """Deterministic hypothesis settings with ``n`` examples (times OCCLU_FUZZ_SCALE)."""
    return settings(max_examples=n * FUZZ_SCALE, derandomize=True, deadline=None, database=None, print_blob=False,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                           HealthCheck.data_too_large, HealthCheck.filter_too_much])


# ---------------------------------------------------------------------------------------------- mutations

WORDS16 = [0, 1, 2, 0x7F, 0x80, 0xFF, 0x100, 0x7FFF, 0x8000, 0xFFFF, 32000]
FLOATS = [0.0, -1.0, math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38, 1e-30, 65535.0]
#: replacement words for numbers in text files
NUMBERS = ["nan", "NaN", "inf", "-inf", "1e308", "1e400", "-1e30", "1e30", "-1", "0", "-0", "99999999999", "1e-300",
           "abc", "", "0x10", "1,5", "--3", "3.", ".5e", "\u00b2", "\u0663", "1e8", "-123456", "5000", "1e-9", "720"]

_pos = st.floats(0.0, 1.0, exclude_max=True)
BYTE_OPS = st.one_of(
    st.tuples(st.just("flip"), _pos, st.integers(0, 7)),
    st.tuples(st.just("byte"), _pos, st.integers(0, 255)),
    st.tuples(st.just("word"), _pos, st.sampled_from(WORDS16)),
    st.tuples(st.just("float"), _pos, st.sampled_from(FLOATS)),
    st.tuples(st.just("insert"), _pos, st.binary(min_size=1, max_size=8)),
    st.tuples(st.just("delete"), _pos, st.integers(1, 16)),
    st.tuples(st.just("truncate"), _pos, st.just(0)),
)


def mutate_bytes(blob: bytes, ops, region: int | None = None) -> bytes:
    """Apply byte-level ``ops``; positions fall in the first ``region`` bytes (default: the whole file)."""
    b = bytearray(blob)
    for op, frac, arg in ops:
        if not b:
            break
        at = int(frac * min(len(b), region or len(b)))
        if op == "flip":
            b[at] ^= 1 << arg
        elif op == "byte":
            b[at] = arg
        elif op == "word":
            b[at:at + 2] = struct.pack("<H", arg)
        elif op == "float":
            b[at:at + 4] = struct.pack("<f", arg)
        elif op == "insert":
            b[at:at] = arg
        elif op == "delete":
            del b[at:at + arg]
        elif op == "truncate":
            del b[at:]
    return bytes(b)


_NUM = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_NUMBER_OP = st.tuples(st.just("number"), _pos, st.tuples(st.sampled_from(NUMBERS), st.integers(0, 64)))
TEXT_OPS = st.one_of(
    _NUMBER_OP,
    _NUMBER_OP,  # twice as likely: numbers matter most
    st.tuples(st.just("swap"), _pos, _pos),
    st.tuples(st.just("drop"), _pos, st.just(0)),
    st.tuples(st.just("dup"), _pos, st.just(0)),
    st.tuples(st.just("insert"), _pos, st.sampled_from(["", "}", "{", "- [", ":", "\t\t", "MOTION", "ROOT x",
                                                        "Frames: 3", "!!python/object:os.system", "&a [*a]",
                                                        "x: {y: [1, 2", "\x00\x01\xff", "%YAML 9.9"])),
    st.tuples(st.just("truncate"), _pos, st.just(0)),
    st.tuples(st.just("bytes"), _pos, st.binary(min_size=1, max_size=4)),
)


def mutate_text(text: str, ops) -> str:
    """Apply line/number-level ``ops`` to a text file."""
    lines = text.split("\n")
    for op, frac, arg in ops:
        if not lines:
            break
        i = int(frac * len(lines))
        if op == "number":
            word, k = arg
            nums = [(m.start(), m.end()) for m in _NUM.finditer(lines[i])]
            if nums:
                s, e = nums[k % len(nums)]
                lines[i] = lines[i][:s] + word + lines[i][e:]
        elif op == "swap":
            j = int(arg * len(lines))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "insert":
            lines.insert(i, arg)
        elif op == "truncate":
            lines = lines[:i] + [lines[i][: len(lines[i]) // 2]]
        elif op == "bytes":
            lines[i] = lines[i][: len(lines[i]) // 2] + arg.decode("latin-1") + lines[i][len(lines[i]) // 2:]
    return "\n".join(lines)


def text_blob(text: str, ops, raw=()) -> bytes:
    """A mutated text file as bytes: line/number edits, then (``raw``) byte edits that may break the UTF-8."""
    blob = mutate_text(text, ops).encode("utf-8", "surrogateescape")
    return mutate_bytes(blob, raw) if raw else blob


# ---------------------------------------------------------------------------------------------- checks

def library_ok(fn, *args, **kw):
    """``fn`` returns or raises a one-line InputError; anything else fails the example."""
    try:
        return fn(*args, **kw)
    except InputError as err:
        assert "\n" not in str(err), repr(str(err))
        return None


def cli_ok(main, args, outputs=(), folder: Path | None = None) -> int:
    """Run a click command in-process: exit 0 or 2, no traceback, nothing written when it fails."""
    r = CliRunner().invoke(main, [str(a) for a in args])
    if os.environ.get("OCCLU_FUZZ_LOG"):
        with open(os.environ["OCCLU_FUZZ_LOG"], "a") as fh:
            fh.write(f"{r.exit_code} {args[0]} {(r.output.strip().splitlines() or [''])[-1][:150]}\n")
    tb = "".join(traceback.format_exception(*r.exc_info)) if r.exc_info and r.exception is not None and \
        not isinstance(r.exception, SystemExit) else ""
    assert r.exit_code in (0, 2), f"exit {r.exit_code} for {args}\n{r.output}\n{tb}"
    assert "Traceback" not in r.output, r.output
    if r.exit_code == 2:
        err = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
        assert len(err) == 1, r.output
        for out in outputs:
            assert not Path(out).exists(), f"{out} written although the command failed:\n{r.output}"
        if folder is not None:  # (generate's `<out>.parts-<hash>/` of finished sequences is kept for --resume)
            assert not [p for p in folder.iterdir() if ".tmp" in p.name or p.name.endswith(".part")], \
                list(folder.iterdir())
    return r.exit_code


def _write(path: Path, data) -> Path:
    if isinstance(data, str):
        path.write_text(data, encoding="utf-8", errors="surrogateescape")
    else:
        path.write_bytes(data)
    return path


def _fresh(tmp_path: Path, name: str) -> Path:
    """A new empty folder per example (hypothesis reuses the test's tmp_path)."""
    k = 0
    while (tmp_path / f"{name}{k}").exists():
        k += 1
    d = tmp_path / f"{name}{k}"
    d.mkdir()
    return d


# ---------------------------------------------------------------------------------------------- seed files

class Seeds(dict):
    """The seed files; a short repr so that hypothesis' report of a failing example stays readable."""

    def __repr__(self) -> str:
        return f"<seed files: {', '.join(self)}>"


@pytest.fixture(scope="module")
def seeds(tmp_path_factory) -> dict:
    """Small seed files: real ones cut down, and the ones the test writes."""
    if not SHARED.is_dir():
        pytest.skip(f"real data not found at {SHARED}")
    from occlu.formats.c3d import read_c3d, write_c3d

    d = tmp_path_factory.mktemp("seeds")
    out = Seeds(dir=d)
    # C3D: two real files (Intel float, DEC) and a 12-frame CMU take rewritten by our writer (for the solver)
    out["c3d"] = Seeds(intel=(SHARED / "c3d/btkdata/type1.C3D").read_bytes(),
                       dec=(SHARED / "c3d/nimblephysics/cmu_dribble_shoot_basketball.c3d").read_bytes())
    cap = read_c3d(SHARED / "c3d/nimblephysics/cmu_dribble_shoot_basketball.c3d")
    small = write_c3d(d / "small.c3d", cap.positions[100:112], cap.labels, cap.fps, visible=cap.visible[100:112])
    out["c3d"]["small"] = small.read_bytes()
    # BVH: a CMU file cut to 6 frames
    lines = (SHARED / "bvh/cmu/npybvh_example_cmu_unknown_trial.bvh").read_text().split("\n")
    m = lines.index("MOTION")
    out["bvh"] = "\n".join(lines[:m + 1] + ["Frames: 6", "Frame Time: .0333333"] + lines[m + 3:m + 9]) + "\n"
    # SFU text: the header and 8 rows
    sfu = (SHARED / "sfu/0005_Jogging001.txt").read_text().split("\n")
    hi = next(i for i, ln in enumerate(sfu) if ln.strip())
    out["sfu"] = "\n".join(sfu[:hi + 9]) + "\n"
    # TRC written here from the C3D take (OpenSim layout, mm, Z-up kept as is)
    out["trc"] = _trc_text(cap.labels, cap.positions[100:108] * 1000.0, cap.fps)
    out["rig"] = (REPO / "camera_layouts/rig4.yaml").read_text()
    out["layout"] = (REPO / "occlu/assets/marker_layouts/cmu41.yaml").read_text()
    out["asf"] = (SHARED / "motion-extra/cmu-fairmotion-amc/11.asf").read_text()
    import gzip
    amc = gzip.decompress((SHARED / "motion-extra/cmu-fairmotion-amc/11_01.amc.gz").read_bytes()).decode()
    amc = amc.replace("\r\n", "\n")
    out["amc"] = amc[:amc.index("\n5\n") + 1]  # the header and 4 frames
    _write(d / "11.asf", out["asf"])
    return out


def _trc_text(labels, xyz_mm, fps) -> str:
    t, m, _ = xyz_mm.shape
    rows = ["PathFileType\t4\t(X/Y/Z)\ttake.trc",
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
            f"{fps:g}\t{fps:g}\t{t}\t{m}\tmm\t{fps:g}\t1\t{t}",
            "Frame#\tTime\t" + "\t\t\t".join(labels),
            "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(m))]
    for f in range(t):
        vals = ["" if np.isnan(v) else f"{v:.4f}" for v in xyz_mm[f].ravel()]
        rows.append(f"{f + 1}\t{f / fps:.5f}\t" + "\t".join(vals))
    return "\n".join(rows) + "\n"


@pytest.fixture(scope="module")
def h5_seed(seeds, tmp_path_factory) -> Seeds:
    """A tiny dataset written by the project's own pipeline (production56 markers: the default model's)."""
    from cli.occlu_cli import main

    d = tmp_path_factory.mktemp("h5seed")
    bvh = _write(d / "walk.bvh", seeds["bvh"])
    out = d / "tiny.h5"
    r = CliRunner().invoke(main, ["generate", "--motions", str(bvh), "--layout", str(REPO / "camera_layouts/rig4.yaml"),
                                  "--fps", "30", "--out", str(out), "-q", "--on-error", "stop"])
    assert r.exit_code == 0, r.output
    return Seeds(h5=out.read_bytes())


# ---------------------------------------------------------------------------------------------- C3D

WORKER = textwrap.dedent(r"""
    import sys, traceback
    from occlu.core.errors import InputError
    from occlu.formats.c3d import read_c3d
    for line in sys.stdin:
        try:
            read_c3d(line.rstrip("\n"))
            out = "ok"
        except InputError as err:
            out = "input " + str(err)
        except BaseException as err:
            out = "other " + "".join(traceback.format_exception(err))
        sys.stdout.write(out.replace("\n", "\\n") + "\n")
        sys.stdout.flush()
""")


class C3DWorker:
    """read_c3d in a separate process: a segfault (or a hang) in ezc3d is reported, not fatal to pytest."""

    def __init__(self):
        self.proc = None

    def _start(self):
        self.proc = subprocess.Popen([sys.executable, "-c", WORKER], cwd=REPO, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)

    def read(self, path: Path, timeout: float = 30.0) -> tuple[str, str]:
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self.proc.stdin.write(f"{path}\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            self.proc.kill()
            self.proc.wait()
            self.proc = None
            return "hang", f"no answer in {timeout} s"
        line = self.proc.stdout.readline()
        if not line:
            rc = self.proc.wait()
            self.proc = None
            return "crash", f"worker died with exit status {rc}"
        status, _, msg = line.rstrip("\n").partition(" ")
        return status, msg.replace("\\n", "\n")

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:  # a slow interpreter exit on a busy machine: not what is tested
                self.proc.kill()
                self.proc.wait()


@pytest.fixture(scope="module")
def c3d_worker():
    w = C3DWorker()
    yield w
    w.close()


def _c3d_entries(blob: bytes) -> list[tuple[int, int, int]]:
    """(entry start, offset word position, parameter type position or -1) of every parameter-section entry."""
    from occlu.formats.c3d import inspect_c3d

    lay = inspect_c3d("seed.c3d", blob)
    out = []
    for grp in lay.parameters.values():
        for prm in grp.values():
            n = abs(blob[prm.entry] - 256 if blob[prm.entry] > 127 else blob[prm.entry])
            out.append((prm.entry, prm.entry + 2 + n, prm.entry + 4 + n))
    return out


#: structure-aware C3D edits: (which entry, which byte of it, new value)
C3D_FIELD_OPS = st.tuples(st.just("field"), _pos, st.sampled_from(["nchar", "gid", "offset", "type", "ndim", "dim",
                                                                   "value", "desc"]),
                          st.sampled_from([0, 1, 2, 3, 4, 7, 8, 0x7F, 0x80, 0xFE, 0xFF]))


def mutate_c3d(blob: bytes, ops, field_ops) -> bytes:
    b = bytearray(blob)
    entries = _c3d_entries(blob)
    for _, frac, what, val in field_ops:
        start, off, typ = entries[int(frac * len(entries))]
        at = {"nchar": start, "gid": start + 1, "offset": off + 1, "type": typ, "ndim": typ + 1, "dim": typ + 2,
              "value": typ + 3, "desc": typ + 3}[what]
        if what == "desc":  # the description length byte after a scalar / first data bytes
            at = typ + 2 + b[typ + 1] + 2
        if at < len(b):
            b[at] = val
    pblock = blob[0]
    region = (pblock - 1 + max(1, blob[(pblock - 1) * 512 + 2])) * 512
    return mutate_bytes(bytes(b), ops, region=region)


@needs_data
@fuzz(400)
@given(which=st.sampled_from(["intel", "dec", "small"]), ops=st.lists(BYTE_OPS, max_size=3),
       field_ops=st.lists(C3D_FIELD_OPS, max_size=3))
def test_c3d_reader_never_crashes(seeds, c3d_worker, tmp_path, which, ops, field_ops):
    blob = mutate_c3d(seeds["c3d"][which], ops, field_ops)
    path = _write(_fresh(tmp_path, "c3d") / "in.c3d", blob)
    status, msg = c3d_worker.read(path)
    assert status in ("ok", "input"), f"{status}: {msg}"
    assert "\n" not in msg


@needs_data
@fuzz(300)
@given(ops=st.lists(BYTE_OPS, min_size=1, max_size=4))
def test_c3d_data_section_mutations(seeds, c3d_worker, tmp_path, ops):
    """Anywhere in the file, data section included (NaN/inf/huge samples must become missing, not crash)."""
    path = _write(_fresh(tmp_path, "c3dd") / "in.c3d", mutate_bytes(seeds["c3d"]["small"], ops))
    status, msg = c3d_worker.read(path)
    assert status in ("ok", "input"), f"{status}: {msg}"


@needs_data
@fuzz(8)
@given(ops=st.lists(BYTE_OPS, max_size=2), field_ops=st.lists(C3D_FIELD_OPS, max_size=2),
       values=st.lists(st.tuples(st.integers(0, 11), st.integers(0, 40), st.integers(0, 2),
                                 st.sampled_from(FLOATS)), max_size=4))
def test_c3d_through_the_solver_and_stats(seeds, c3d_worker, tmp_path, ops, field_ops, values):
    """`mocap-solve IN OUT.bvh --filled F.c3d` and `cmu-occlu stats` on corrupt C3Ds (only after the worker read
    them without crashing) and on sane files with absurd sample values (the SVD that did not converge)."""
    from cli.occlu_cli import main as occlu
    from cli.solve_cli import main as solve

    d = _fresh(tmp_path, "c3ds")
    blob = mutate_c3d(seeds["c3d"]["small"], ops, field_ops)
    if values:  # absurd coordinates written with our own writer
        from occlu.formats.c3d import read_c3d, write_c3d

        cap = read_c3d(_write(d / "seed.c3d", seeds["c3d"]["small"]))
        pos = cap.positions.copy()
        for f, m, a, v in values:
            pos[f, m, a] = v
        blob = write_c3d(d / "abs.c3d", pos, cap.labels, cap.fps, visible=np.ones(pos.shape[:2], bool)).read_bytes()
    path = _write(d / "in.c3d", blob)
    status, msg = c3d_worker.read(path)
    assert status in ("ok", "input"), f"{status}: {msg}"
    cli_ok(solve, [path, d / "out.bvh", "--filled", d / "filled.c3d", "--npz", d / "out.npz", "--device", "cpu",
                   "-q"], outputs=[d / "out.bvh", d / "filled.c3d", d / "out.npz"], folder=d)
    cli_ok(occlu, ["stats", path, "--out", d / "stats.json", "-q"], outputs=[d / "stats.json"], folder=d)


def _segfault_classes(blob: bytes) -> list[bytes]:
    """One-byte edits of a real file that make ezc3d 1.7 crash with SIGSEGV (found by fuzzing it without the
    checks): a negative number of dimensions, a text parameter without dimensions, a negative description
    length."""
    from occlu.formats.c3d import inspect_c3d

    point = inspect_c3d("seed.c3d", blob).parameters["POINT"]
    rate, used, units = point["RATE"], point["USED"], point["UNITS"]
    edits = [(rate.offset - len(rate.dims) - 1 if rate.dims != (1,) else rate.offset - 1, 0xFF),
             (used.offset - 2, 0xFF),  # type -1 with 0 dimensions
             (units.offset + units.count, 0xFF)]
    out = []
    for at, val in edits:
        b = bytearray(blob)
        b[at] = val
        out.append(bytes(b))
    return out


def _entry(module: str) -> list[str]:
    """A command line running ``module.main`` (the console script's entry point) in a fresh interpreter."""
    return [sys.executable, "-c", f"from {module} import main; main()"]


@needs_data
def test_c3d_crash_classes_in_real_processes(seeds, tmp_path):
    """Whole CLI runs as subprocesses on files that used to segfault ezc3d: exit 2, one line, no output."""
    files = [_write(tmp_path / f"bad{i}.c3d", b) for i, b in enumerate(_segfault_classes(seeds["c3d"]["intel"]))]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = tmp_path / "out.bvh"
    r = subprocess.run([*_entry("cli.solve_cli"), files[0], out, "--device", "cpu", "-q"], cwd=REPO,
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: ") and "Traceback" not in r.stderr
    assert not out.exists()
    for f in files[1:]:
        r = subprocess.run([*_entry("cli.occlu_cli"), "stats", f, "-q"], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 2 and r.stderr.startswith("error: ") and "Traceback" not in r.stderr, r.stderr


# ---------------------------------------------------------------------------------------------- BVH

@needs_data
@fuzz(400)
@given(ops=st.lists(TEXT_OPS, min_size=1, max_size=4), raw=st.lists(BYTE_OPS, max_size=1))
def test_bvh_reader(seeds, tmp_path, ops, raw):
    from occlu.formats import load_motion

    path = _write(_fresh(tmp_path, "bvh") / "in.bvh", text_blob(seeds["bvh"], ops, raw))
    motion = library_ok(load_motion, path)
    if motion is not None:
        assert np.isfinite(motion.skeleton.offsets).all() and np.isfinite(motion.root_translation).all()


@needs_data
@fuzz(25)
@given(ops=st.lists(TEXT_OPS, min_size=1, max_size=3), on_error=st.sampled_from(["stop", "skip"]))
def test_generate_from_a_corrupt_bvh(seeds, tmp_path, ops, on_error):
    from cli.occlu_cli import main

    d = _fresh(tmp_path, "gen")
    bvh = _write(d / "in.bvh", mutate_text(seeds["bvh"], ops))
    out = d / "out.h5"
    cli_ok(main, ["generate", "--motions", bvh, "--layout", REPO / "camera_layouts/rig4.yaml", "--markers",
                  REPO / "occlu/assets/marker_layouts/cmu41.yaml", "--fps", "30", "--out", out, "-q",
                  "--on-error", on_error], outputs=[out], folder=d)


# ---------------------------------------------------------------------------------------------- ASF

@needs_data
@fuzz(200)
@given(ops=st.lists(TEXT_OPS, min_size=1, max_size=4), raw=st.lists(BYTE_OPS, max_size=1))
def test_asf_reader(seeds, tmp_path, ops, raw):
    from occlu.formats.asf import read_asf

    path = _write(_fresh(tmp_path, "asf") / "in.asf", text_blob(seeds["asf"], ops, raw))
    asf = library_ok(read_asf, path)
    if asf is not None:
        library_ok(asf.skeleton)


@needs_data
@fuzz(150)
@given(ops=st.lists(TEXT_OPS, min_size=1, max_size=4), raw=st.lists(BYTE_OPS, max_size=1))
def test_amc_reader(seeds, tmp_path, ops, raw):
    """AMC motions on their (intact) ASF skeleton, through the motion registry (``load_motion``)."""
    from occlu.formats import load_motion

    path = _write(_fresh(tmp_path, "amc") / "in.amc", text_blob(seeds["amc"], ops, raw))
    motion = library_ok(load_motion, path, asf=seeds["dir"] / "11.asf")
    if motion is not None:
        assert np.isfinite(motion.root_translation).all() and np.isfinite(motion.rotations).all()


# ---------------------------------------------------------------------------------------------- SFU text, TRC

@needs_data
@fuzz(300)
@given(kind=st.sampled_from(["sfu", "trc"]), ops=st.lists(TEXT_OPS, min_size=1, max_size=4),
       raw=st.lists(BYTE_OPS, max_size=1))
def test_text_capture_readers(seeds, tmp_path, kind, ops, raw):
    from occlu.formats import load_capture

    suffix = {"sfu": ".txt", "trc": ".trc"}[kind]
    path = _write(_fresh(tmp_path, kind) / f"in{suffix}", text_blob(seeds[kind], ops, raw))
    cap = library_ok(load_capture, path)
    if cap is not None:
        assert np.isfinite(cap.positions[cap.visible]).all() and np.isfinite(cap.fps) and cap.fps > 0


@needs_data
@fuzz(8)
@given(kind=st.sampled_from(["sfu", "trc"]), ops=st.lists(TEXT_OPS, min_size=1, max_size=3))
def test_text_captures_through_stats_and_the_solver(seeds, tmp_path, kind, ops):
    from cli.occlu_cli import main as occlu
    from cli.solve_cli import main as solve

    d = _fresh(tmp_path, kind)
    suffix = {"sfu": ".txt", "trc": ".trc"}[kind]
    path = _write(d / f"in{suffix}", mutate_text(seeds[kind], ops))
    cli_ok(occlu, ["stats", path, "--out", d / "s.json", "-q"], outputs=[d / "s.json"], folder=d)
    cli_ok(solve, [path, d / "out.bvh", "--device", "cpu", "-q"], outputs=[d / "out.bvh"], folder=d)


# ---------------------------------------------------------------------------------------------- OpenMoCap npz

NPZ_FPS = st.sampled_from([None, math.nan, math.inf, -30.0, 0.0, 1e9, 1e-9, 60.0, "abc", (1.0, 2.0)])
NPZ_VALUES = st.lists(st.tuples(st.integers(0, 11), st.integers(0, 55), st.integers(0, 2), st.sampled_from(FLOATS)),
                      max_size=5)


def _npz(d: Path, values, fps, raw) -> Path:
    """An OpenMoCap sequence npz (``M1`` production-56 markers, optional ``fps``) with the given edits."""
    from occlu.core.marker_names import PRODUCTION56

    m1 = np.random.default_rng(0).uniform(-0.3, 0.3, (12, len(PRODUCTION56), 3)) + [0, 0, 1]
    for f, m, a, v in values:
        m1[f, m, a] = v
    path = d / "in.npz"
    np.savez(path, **({"M1": m1} if fps is None else {"M1": m1, "fps": np.asarray(fps)}))
    if raw:
        _write(path, mutate_bytes(path.read_bytes(), raw))
    return path


@fuzz(60)
@given(values=NPZ_VALUES, fps=NPZ_FPS, raw=st.lists(BYTE_OPS, max_size=1))
def test_openmocap_npz_reader(tmp_path, values, fps, raw):
    from occlu.formats import load_capture

    cap = library_ok(load_capture, _npz(_fresh(tmp_path, "npz"), values, fps, raw))
    if cap is not None:
        assert np.isfinite(cap.fps) and cap.fps > 0 and np.isfinite(cap.positions[cap.visible]).all()


@fuzz(3)
@given(values=NPZ_VALUES, fps=NPZ_FPS)
def test_openmocap_npz_through_stats_and_the_solver(tmp_path, values, fps):
    from cli.occlu_cli import main as occlu
    from cli.solve_cli import main as solve

    d = _fresh(tmp_path, "npzc")
    path = _npz(d, values, fps, ())
    cli_ok(occlu, ["stats", path, "--out", d / "s.json", "-q"], outputs=[d / "s.json"], folder=d)
    cli_ok(solve, [path, d / "out.bvh", "--device", "cpu", "-q"], outputs=[d / "out.bvh"], folder=d)


@fuzz(60)
@given(key=st.sampled_from(["poses", "trans", "betas", "mocap_framerate", "gender", None]),
       value=st.one_of(st.sampled_from(FLOATS), st.just("drop"), st.just("shape"), st.just("text")),
       fps=st.sampled_from([None, 30.0]), raw=st.lists(BYTE_OPS, max_size=1))
def test_amass_npz_reader(tmp_path, key, value, fps, raw):
    """AMASS pose npz (``generate --motions x.npz``): entries dropped, of the wrong shape or type, NaN / huge."""
    from occlu.formats import load_motion

    rng = np.random.default_rng(0)
    arrays = {"poses": rng.normal(0, 0.2, (5, 72)), "trans": rng.normal(0, 0.1, (5, 3)) + [0, 0, 1],
              "betas": np.zeros(10), "gender": np.array("male"), "mocap_framerate": np.array(120.0)}
    if key is not None:
        if value == "drop":
            del arrays[key]
        elif value == "shape":
            arrays[key] = np.zeros((2, 2, 2))
        elif value == "text":
            arrays[key] = np.array("abc")
        else:
            arrays[key] = np.array(arrays[key], dtype=np.float64) if key != "gender" else np.array(value)
            if key != "gender":
                arrays[key].reshape(-1)[0] = value
    path = _fresh(tmp_path, "amass") / "in.npz"
    np.savez(path, **arrays)
    if raw:
        _write(path, mutate_bytes(path.read_bytes(), raw))
    motion = library_ok(load_motion, path, **({} if fps is None else {"fps": fps}))
    if motion is not None:
        assert np.isfinite(motion.root_translation).all() and np.isfinite(motion.rotations).all()


# ---------------------------------------------------------------------------------------------- YAML

YAML_SEEDS = {"rig": REPO / "camera_layouts/rig4.yaml", "layout": REPO / "occlu/assets/marker_layouts/cmu41.yaml"}
MARKER_MAP = "# file label: model marker\nmarkers:\n  LASI: LFWT\n  RASI: RFWT\n  LPSI: LBWT\n  'Sub:RPSI': RBWT\n"


@fuzz(300)
@given(kind=st.sampled_from(["rig", "layout", "marker_map"]), ops=st.lists(TEXT_OPS, min_size=1, max_size=4),
       raw=st.lists(BYTE_OPS, max_size=1))
def test_yaml_loaders(tmp_path, kind, ops, raw):
    """Rig, marker layout and `mocap-solve --marker-map` YAML files."""
    from occlu.cameras.rig import load_rig
    from occlu.markers.layout import load_layout
    from solver.capture.matching import load_marker_map

    seed = MARKER_MAP if kind == "marker_map" else YAML_SEEDS[kind].read_text()
    path = _write(_fresh(tmp_path, kind) / "in.yaml", text_blob(seed, ops, raw))
    library_ok({"rig": load_rig, "layout": load_layout, "marker_map": load_marker_map}[kind], path)


@needs_data
@fuzz(25)
@given(kind=st.sampled_from(["rig", "layout"]), ops=st.lists(TEXT_OPS, min_size=1, max_size=3))
def test_generate_with_a_corrupt_yaml(seeds, tmp_path, kind, ops):
    from cli.occlu_cli import main

    d = _fresh(tmp_path, "geny")
    bvh = _write(d / "walk.bvh", seeds["bvh"])
    yml = _write(d / "in.yaml", mutate_text(seeds[kind], ops))
    rig = yml if kind == "rig" else REPO / "camera_layouts/rig4.yaml"
    markers = yml if kind == "layout" else REPO / "occlu/assets/marker_layouts/cmu41.yaml"
    out = d / "out.h5"
    cli_ok(main, ["generate", "--motions", bvh, "--layout", rig, "--markers", markers, "--fps", "30", "--out", out,
                  "-q", "--on-error", "stop"], outputs=[out], folder=d)


# ---------------------------------------------------------------------------------------------- HDF5

H5_EDITS = st.tuples(
    st.sampled_from(["observed", "visible", "markers", "joints", "sequences/start", "sequences/length",
                     "sequences/fps", "sequences/name", "attrs/marker_names", "attrs/joint_names",
                     "attrs/joint_parents", "attrs/units", "attrs/up_axis", "attrs/schema_version"]),
    st.sampled_from(["nan", "inf", "huge", "negative", "zero", "delete", "shrink", "garbage"]),
    _pos)


def mutate_h5(path: Path, edits) -> None:
    """Semantic edits with h5py: values replaced, datasets or attributes deleted, shrunk or of the wrong type."""
    import h5py

    with h5py.File(path, "r+") as f:
        for key, how, frac in edits:
            if key.startswith("attrs/"):
                name = key[6:]
                if how == "delete":
                    if name in f.attrs:
                        del f.attrs[name]
                elif how in ("garbage", "shrink"):
                    f.attrs[name] = np.arange(3) if how == "garbage" else ""
                else:
                    f.attrs[name] = {"nan": np.nan, "inf": np.inf, "huge": 1e300, "negative": -7,
                                     "zero": 0}[how]
                continue
            if key not in f:
                continue
            if how == "delete":
                del f[key]
                continue
            ds = f[key]
            data = ds[()]
            if how == "shrink":
                del f[key]
                f.create_dataset(key, data=data[: max(0, len(data) // 2)])
                continue
            if how == "garbage":
                del f[key]
                f.create_dataset(key, data=np.array([b"x", b"y"]))
                continue
            if data.dtype.kind in "fiub" and data.size:
                flat = data.reshape(-1).copy()
                k = int(frac * flat.size)
                val = {"nan": np.nan, "inf": np.inf, "huge": 1e30, "negative": -5, "zero": 0}[how]
                if data.dtype.kind == "b":
                    flat[k] = not flat[k]
                elif data.dtype.kind == "i":
                    flat[k] = {"nan": 2 ** 40, "inf": -(2 ** 40), "huge": 2 ** 31}.get(how, val)
                elif data.dtype.kind == "u":
                    flat[k] = {"negative": 5, "zero": 0}.get(how, 200)
                else:
                    flat[k] = val
                    if how in ("nan", "inf", "huge") and frac > 0.5:
                        flat[:] = val  # a whole field
                ds[...] = flat.reshape(data.shape)


H5_VALUE_EDITS = st.tuples(st.sampled_from(["observed", "markers", "joints", "joint_rotations", "visible", "shifted"]),
                           st.sampled_from(["nan", "inf", "huge", "negative", "zero"]), _pos)


def _h5_commands(path: Path, d: Path) -> None:
    from cli.occlu_cli import main as occlu
    from cli.solve_cli import main as solve
    from occlu.formats import load_captures
    from occlu.formats.c3d import read_c3d

    library_ok(load_captures, path)
    cli_ok(occlu, ["stats", path, "--out", d / "s.json", "-q"], outputs=[d / "s.json"], folder=d)
    cli_ok(occlu, ["info", path])
    cli_ok(occlu, ["oversample", path, d / "over.h5"], outputs=[d / "over.h5"], folder=d)
    if cli_ok(occlu, ["export", path, "--format", "c3d", "--out", d / "c3d", "-q"]) == 0:
        for c3d in sorted((d / "c3d").glob("*.c3d")):  # what we export, we read back
            library_ok(read_c3d, c3d)
    cli_ok(solve, ["eval", path, "--json", d / "e.json", "--device", "cpu", "-q", "-m",
                   REPO / "solver/default_model.pt"], outputs=[d / "e.json"], folder=d)
    cli_ok(solve, [path, d / "out.bvh", "--sequence", "0", "--device", "cpu", "-q"], outputs=[d / "out.bvh"],
           folder=d)


@needs_data
@fuzz(6)
@given(edits=st.lists(H5_VALUE_EDITS, min_size=1, max_size=3))
def test_hdf5_sample_values(seeds, h5_seed, tmp_path, edits):
    """NaN / inf / 1e30 / negative samples in a well-formed dataset: stats, info, eval and solve cope (the solver
    treats non-finite or absurd observations as gaps: no 'SVD did not converge')."""
    d = _fresh(tmp_path, "h5v")
    path = _write(d / "in.h5", h5_seed["h5"])
    mutate_h5(path, edits)
    _h5_commands(path, d)


@needs_data
@fuzz(10)
@given(edits=st.lists(H5_EDITS, min_size=1, max_size=3), raw=st.lists(BYTE_OPS, max_size=2))
def test_hdf5_structure(seeds, h5_seed, tmp_path, edits, raw):
    """Damaged datasets: attributes and tables of the wrong type or size, deleted datasets, flipped bytes."""
    d = _fresh(tmp_path, "h5")
    path = _write(d / "in.h5", h5_seed["h5"])
    mutate_h5(path, edits)
    if raw:
        _write(path, mutate_bytes(path.read_bytes(), raw))
    _h5_commands(path, d)


@needs_data
@fuzz(3)
@given(edits=st.lists(st.one_of(H5_EDITS, H5_VALUE_EDITS), min_size=1, max_size=2))
def test_hdf5_render_and_train(seeds, h5_seed, tmp_path, edits):
    """`cmu-occlu render` (re-poses the body from joints/rotations) and `mocap-solve train` on damaged datasets
    (slow commands: a few examples)."""
    from cli.occlu_cli import main as occlu
    from cli.solve_cli import main as solve

    d = _fresh(tmp_path, "h5rt")
    path = _write(d / "in.h5", h5_seed["h5"])
    mutate_h5(path, edits)
    cli_ok(occlu, ["render", path, "--sequence", "walk", "--out", d / "f.png"], outputs=[d / "f.png"], folder=d)
    cli_ok(solve, ["train", path, "--out", d / "m.pt", "--epochs", "1", "--max-steps", "2", "--batch-size", "4",
                   "--d-model", "8", "--val-fraction", "0", "--device", "cpu", "-q"], outputs=[d / "m.pt"], folder=d)
