"""The HDF5 dataset schema: the one contract between the generator (which writes it) and every reader, the
solver included. Names, dtypes and shapes are defined once here, as the constants below; the writer
(:class:`DatasetWriter`, :func:`write_dataset`), the validating reader (:func:`open_dataset`, :class:`Dataset`,
:class:`SequenceView`) and the lenient low-level helpers the solver reads with (:func:`open_file`,
:func:`check_frame_datasets`, :func:`read_sequence_table`, :func:`read_frame_range`, :func:`as_names`,
:func:`as_text`) all use them. User documentation: docs/generate.md, "The HDF5 file".

A file holds many sequences concatenated along frames (F frames in all, M markers, J joints)::

    /markers          (F, M, 3)    f4   clean marker positions, metres, Z-up
    /observed         (F, M, 3)    f4   NaN where not reconstructable / randomly occluded; shifted markers displaced
    /visible          (F, M)       bool
    /camera_count     (F, M)       u1   cameras that see each marker (0 for purely random corruption)
    /shifted          (F, M)       bool
    /joints           (F, J, 3)    f4   global joint positions
    /joint_rotations  (F, J, 3, 3) f4   global joint rotations (relative to the body's rest pose)
    /sequences/       group of parallel datasets, one row per sequence:
        start, length (i8), name, source, layout, body (UTF-8 text; body = JSON of the shape parameters),
        fps (f8), seed (u8)
    attributes: marker_names, joint_names, joint_parents, units ("m"), up_axis ("Z"),
        rig_yaml (JSON object: layout name -> YAML text), generator_version, config (text), schema_version;
        extensions written by the generator: seed (global seed), marker_layout

Additive extension written by ``cmu-occlu oversample --mode weights`` (docs/kl_select.md; readers that ignore it
see the same file): datasets ``sample_weights`` (F,) f4 and ``frame_index`` (N,) i8, attribute ``oversample``
(JSON report).

Per-frame datasets are resizable along frames, chunked (1024, ...), compressed with byte shuffle + gzip level 1
(:data:`COMPRESSION`) and written in whole, aligned chunks (each compressed once); no timestamps are stored and
creation order is tracked, so the same inputs give a byte-identical file. (Not lzf: h5py's bundled LZF filter
leaves its hash table uninitialised, so the same chunk can compress to different bytes from run to run.)

Writing: :class:`DatasetWriter` writes ``<out>.tmp`` beside the target and renames it on a clean close; on an
exception the temporary file is removed (resumable generation writes per-sequence parts first:
:mod:`occlu.pipeline.parts`). Reading: :func:`open_dataset` validates strictly; open it inside each DataLoader
worker, h5py handles cannot be pickled.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import h5py
import numpy as np

from occlu.core.errors import InputError

SCHEMA_VERSION = 1
CHUNK_FRAMES = 1024
#: the filter every per-frame dataset is written with: deterministic (see the module docstring)
COMPRESSION = {"compression": "gzip", "compression_opts": 1, "shuffle": True}

# ---------------------------------------------------------------------------------------------- the schema
# per-frame datasets
MARKERS = "markers"
OBSERVED = "observed"
VISIBLE = "visible"
CAMERA_COUNT = "camera_count"
SHIFTED = "shifted"
JOINTS = "joints"
JOINT_ROTATIONS = "joint_rotations"

#: per-frame datasets: name -> (dtype, trailing shape given M markers and J joints: see :func:`trailing_shape`)
FRAME_FIELDS: dict[str, tuple[str, str]] = {
    MARKERS: ("f4", "M3"),
    OBSERVED: ("f4", "M3"),
    VISIBLE: ("bool", "M"),
    CAMERA_COUNT: ("u1", "M"),
    SHIFTED: ("bool", "M"),
    JOINTS: ("f4", "J3"),
    JOINT_ROTATIONS: ("f4", "J33"),
}

#: the group holding the sequences table
SEQUENCES = "sequences"
#: sequences table: column -> dtype ("str" = UTF-8 text); ``body`` holds JSON
SEQUENCE_FIELDS: dict[str, str] = {"start": "i8", "length": "i8", "name": "str", "source": "str", "layout": "str",
                                   "body": "str", "fps": "f8", "seed": "u8"}
SEQUENCE_TEXT_FIELDS = tuple(k for k, v in SEQUENCE_FIELDS.items() if v == "str")

# file attributes
ATTR_SCHEMA_VERSION = "schema_version"
ATTR_MARKER_NAMES = "marker_names"
ATTR_JOINT_NAMES = "joint_names"
ATTR_JOINT_PARENTS = "joint_parents"
ATTR_UNITS = "units"
ATTR_UP_AXIS = "up_axis"
ATTR_RIG_YAML = "rig_yaml"
ATTR_GENERATOR_VERSION = "generator_version"
ATTR_CONFIG = "config"
REQUIRED_ATTRS = (ATTR_MARKER_NAMES, ATTR_JOINT_NAMES, ATTR_JOINT_PARENTS, ATTR_UNITS, ATTR_UP_AXIS, ATTR_RIG_YAML,
                  ATTR_GENERATOR_VERSION, ATTR_CONFIG)
# extension attributes (written through DatasetHeader.extra_attrs)
ATTR_SEED = "seed"
ATTR_MARKER_LAYOUT = "marker_layout"
ATTR_OVERSAMPLE = "oversample"

# oversampling extension datasets
SAMPLE_WEIGHTS = "sample_weights"
FRAME_INDEX = "frame_index"

#: where a missing piece of the schema is explained, for error messages
SCHEMA_DOC = "docs/generate.md, 'The HDF5 file'"


def trailing_shape(name: str, num_markers: int, num_joints: int) -> tuple[int, ...]:
    """Shape of one frame of the per-frame dataset ``name`` (everything after the frame axis)."""
    kind = FRAME_FIELDS[name][1]
    return {"M3": (num_markers, 3), "M": (num_markers,), "J3": (num_joints, 3),
            "J33": (num_joints, 3, 3)}[kind]


@dataclass
class DatasetHeader:
    """File-level facts, written once as attributes."""

    marker_names: list[str]
    joint_names: list[str]
    joint_parents: np.ndarray | list[int]
    rig_yaml: dict[str, str] = field(default_factory=dict)  # layout name -> YAML text of the rig
    generator_version: str = ""
    config: str = ""  # the full generate config as YAML/JSON text
    units: str = "m"
    up_axis: str = "Z"
    extra_attrs: dict[str, Any] = field(default_factory=dict)  # anything else (e.g. global seed)

    def __post_init__(self) -> None:
        self.marker_names = [str(n) for n in self.marker_names]
        self.joint_names = [str(n) for n in self.joint_names]
        self.joint_parents = np.asarray(self.joint_parents, dtype=np.int64)
        if self.joint_parents.shape != (len(self.joint_names),):
            raise ValueError("joint_parents must have one entry per joint name")


@dataclass
class SequenceRecord:
    """One generated sequence, in memory. Arrays are converted to the file's dtypes on write."""

    name: str
    markers: np.ndarray  # (T, M, 3)
    observed: np.ndarray  # (T, M, 3)
    visible: np.ndarray  # (T, M)
    camera_count: np.ndarray  # (T, M)
    shifted: np.ndarray  # (T, M)
    joints: np.ndarray  # (T, J, 3)
    joint_rotations: np.ndarray  # (T, J, 3, 3)
    fps: float
    source: str = ""
    layout: str = ""
    body: dict | str = field(default_factory=dict)  # shape parameters (dict -> JSON text)
    seed: int = 0

    @property
    def num_frames(self) -> int:
        return int(np.shape(self.markers)[0])

    def body_json(self) -> str:
        if isinstance(self.body, str):
            return self.body
        return json.dumps(self.body, sort_keys=True, default=_json_default)

    def check(self, num_markers: int, num_joints: int) -> None:
        t = self.num_frames
        for name in FRAME_FIELDS:
            shape = np.shape(getattr(self, name))
            want = (t,) + trailing_shape(name, num_markers, num_joints)
            if shape != want:
                raise ValueError(f"sequence {self.name!r}: {name} has shape {shape}, expected {want}")
        if not self.fps > 0:
            raise ValueError(f"sequence {self.name!r}: fps must be positive")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# --------------------------------------------------------------------------------------------------- writing
class DatasetWriter:
    """Append sequences one at a time; the file appears under ``path`` only after a clean :meth:`close`.

    >>> with DatasetWriter("data.h5", header) as w:      # doctest: +SKIP
    ...     w.append(record)
    """

    def __init__(self, path: str | os.PathLike, header: DatasetHeader, *, chunk_frames: int = CHUNK_FRAMES):
        self.path = Path(path)
        self.header = header
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self._m = len(header.marker_names)
        self._j = len(header.joint_names)
        self._frames = 0
        self._chunk = int(chunk_frames)
        #: frames appended but not yet written (fewer than a chunk), one chunk's buffer per dataset: per-frame
        #: datasets are written only in whole, chunk-aligned chunks (each compressed once), the last one on close
        self._pending: dict[str, np.ndarray] = {}
        self._pending_frames = 0
        self._written = 0
        self._names: set[str] = set()
        self._closed = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = h5py.File(self.tmp_path, "w", track_order=True)
        try:
            self._create(chunk_frames)
        except BaseException:
            self.abort()
            raise

    def _create(self, chunk_frames: int) -> None:
        f, h = self._f, self.header
        for name, (dtype, _kind) in FRAME_FIELDS.items():
            tail = trailing_shape(name, self._m, self._j)
            f.create_dataset(name, shape=(0,) + tail, maxshape=(None,) + tail, dtype=dtype,
                             chunks=(chunk_frames,) + tail, **COMPRESSION,
                             fillvalue=np.nan if dtype == "f4" else None, track_times=False)
        g = f.create_group(SEQUENCES, track_order=True)
        for name, dtype in SEQUENCE_FIELDS.items():
            dt = h5py.string_dtype("utf-8") if dtype == "str" else dtype
            g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(256,), track_times=False)
        a = f.attrs
        a[ATTR_SCHEMA_VERSION] = np.int64(SCHEMA_VERSION)
        a[ATTR_MARKER_NAMES] = np.array(h.marker_names, dtype=h5py.string_dtype("utf-8"))
        a[ATTR_JOINT_NAMES] = np.array(h.joint_names, dtype=h5py.string_dtype("utf-8"))
        a[ATTR_JOINT_PARENTS] = h.joint_parents.astype(np.int64)
        a[ATTR_UNITS] = h.units
        a[ATTR_UP_AXIS] = h.up_axis
        a[ATTR_RIG_YAML] = json.dumps(dict(h.rig_yaml), sort_keys=True)
        a[ATTR_GENERATOR_VERSION] = h.generator_version
        a[ATTR_CONFIG] = h.config
        for k, v in sorted(h.extra_attrs.items()):
            if k in a:
                raise ValueError(f"extra attribute {k!r} clashes with a schema attribute")
            a[k] = v

    @property
    def num_frames(self) -> int:
        return self._frames

    def _write_frames(self, arrays: dict[str, np.ndarray], t: int) -> None:
        """Write ``t`` new frames of every per-frame dataset, whole chunks only: the frames that complete the
        pending partial chunk (kept in a one-chunk buffer per dataset), then every whole chunk of the rest
        straight from ``arrays``; what is left (less than a chunk) is copied into the buffer for the next call or
        :meth:`close`. Writing a chunk once, aligned, compresses it once: appending a sequence that ends
        mid-chunk used to compress that chunk, read it back, and compress it again with the next frames."""
        c, lo = self._chunk, 0
        if self._pending_frames:
            lo = min(t, c - self._pending_frames)
            self._buffer(arrays, 0, lo)
            if self._pending_frames < c:
                return
            self._flush_pending()
        hi = lo + (t - lo) // c * c
        if hi > lo:
            self._put({name: a[lo:hi] for name, a in arrays.items()}, hi - lo)
        if hi < t:
            self._buffer(arrays, hi, t)

    def _buffer(self, arrays: dict[str, np.ndarray], a: int, b: int) -> None:
        p = self._pending_frames
        for name, data in arrays.items():
            buf = self._pending.get(name)
            if buf is None:
                buf = self._pending[name] = np.empty((self._chunk,) + data.shape[1:], data.dtype)
            buf[p:p + b - a] = data[a:b]
        self._pending_frames = p + b - a

    def _flush_pending(self) -> None:
        if self._pending_frames:
            n = self._pending_frames
            self._put({name: buf[:n] for name, buf in self._pending.items()}, n)
            self._pending_frames = 0

    def _put(self, arrays: dict[str, np.ndarray], n: int) -> None:
        a = self._written
        for name, data in arrays.items():
            ds = self._f[name]
            ds.resize(a + n, axis=0)
            ds[a:a + n] = data
        self._written = a + n

    def append(self, rec: SequenceRecord) -> None:
        if self._closed:
            raise ValueError("writer is closed")
        rec.check(self._m, self._j)
        if rec.name in self._names:
            raise ValueError(f"duplicate sequence name {rec.name!r}")
        self._names.add(rec.name)
        f, t, start = self._f, rec.num_frames, self._frames
        if t:
            self._write_frames({name: np.asarray(getattr(rec, name)).astype(dtype, copy=False)
                                for name, (dtype, _kind) in FRAME_FIELDS.items()}, t)
        row = {"start": start, "length": t, "name": rec.name, "source": rec.source, "layout": rec.layout,
               "body": rec.body_json(), "fps": float(rec.fps), "seed": int(rec.seed)}
        g = f[SEQUENCES]
        n = g["start"].shape[0]
        for name, value in row.items():
            ds = g[name]
            ds.resize(n + 1, axis=0)
            ds[n] = value
        self._frames = start + t

    def close(self) -> Path:
        """Finish the file and rename it to its final name. Returns the final path."""
        if not self._closed:
            self._flush_pending()
            self._closed = True
            self._f.close()
            os.replace(self.tmp_path, self.path)
        return self.path

    def abort(self) -> None:
        """Drop the temporary file (the final name is never touched)."""
        self._closed = True
        try:
            self._f.close()
        except Exception:
            pass
        try:
            self.tmp_path.unlink()
        except FileNotFoundError:
            pass

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_dataset(path: str | os.PathLike, header: DatasetHeader, records: Iterable[SequenceRecord]) -> Path:
    with DatasetWriter(path, header) as w:
        for rec in records:
            w.append(rec)
    return Path(path)


# ------------------------------------------------------------------------------ reading: low-level helpers
def open_file(path: str | os.PathLike) -> h5py.File:
    """The raw read-only h5py handle of a dataset file, unvalidated (open one per process / DataLoader worker:
    h5py handles do not pickle). A missing file raises FileNotFoundError, anything else h5py cannot open
    :class:`InputError`."""
    try:
        return h5py.File(path, "r")
    except FileNotFoundError:
        raise
    except OSError as err:
        raise InputError(path, None, f"not an HDF5 file ({err})") from None


def as_names(value: Any) -> list[str]:
    """An attribute holding a list of names: an array of (byte) strings, or JSON/whitespace text."""
    if isinstance(value, bytes):
        value = value.decode("utf-8")
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return [str(v) for v in json.loads(text)]
        return text.split()
    return [v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in np.asarray(value).ravel()]


def as_text(value: Any, default: str = "") -> str:
    """An attribute or table cell as text (``default`` for None; an array of strings joined by newlines)."""
    if value is None:
        return default
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.ndarray):
        return "\n".join(as_names(value))
    return str(value)


def check_stored(ds: h5py.Dataset, path: str | os.PathLike, key: str) -> None:
    """InputError unless the data ``ds`` declares is actually in the file: every chunk of a chunked dataset
    allocated (this writer writes every frame), the full byte count of a contiguous one. A tiny file that declares
    hundreds of millions of frames is refused here, before anything is allocated for it."""
    shape = ds.shape
    if not shape or 0 in shape:
        return
    if ds.chunks:
        expected = 1
        for n, c in zip(shape, ds.chunks):
            expected *= -(-n // c)
        stored = ds.id.get_num_chunks()
        if stored < expected:
            raise InputError(path, key, f"declares {shape[0]} frames but stores only {stored} of its {expected} "
                                        "chunks (a truncated or forged file)")
    elif ds.id.get_storage_size() < ds.size * ds.dtype.itemsize:
        raise InputError(path, key, f"declares {shape[0]} frames but stores only {ds.id.get_storage_size()} of "
                                    f"{ds.size * ds.dtype.itemsize} bytes (a truncated or forged file)")


def check_frame_datasets(f: h5py.File, path: str | os.PathLike, required: Iterable[str],
                         optional: Iterable[str] = ()) -> tuple[int, int, int]:
    """Check that the ``required`` per-frame datasets (which must include markers and joints) exist and that they
    and the ``optional`` ones present have the schema's shapes; returns (frames, markers, joints)."""
    required = tuple(required)
    try:
        missing = [key for key in required if key not in f]
    except READ_ERRORS as err:  # metadata h5py cannot read
        raise InputError(path, None, f"not a readable dataset ({type(err).__name__}: {err})") from None
    for key in missing:
        raise InputError(path, key, f"dataset missing (see {SCHEMA_DOC})")
    for key in (MARKERS, JOINTS):
        if f[key].ndim != 3:
            raise InputError(path, key, f"shape {f[key].shape}, expected (frames, {key}, 3)")
    n, m = f[MARKERS].shape[:2]
    j = f[JOINTS].shape[1]
    for key in required + tuple(k for k in optional if k in f):
        shape = (n,) + trailing_shape(key, m, j)
        if f[key].shape != shape:
            raise InputError(path, key, f"shape {f[key].shape}, expected {shape}")
        check_stored(f[key], path, key)
    return int(n), int(m), int(j)


def read_sequence_table(f: h5py.File, path: str | os.PathLike, n_frames: int) -> dict[str, np.ndarray]:
    """The sequences table as parallel columns (text as object arrays), read leniently: the schema's group of
    datasets, a compound dataset, or no table at all (the whole file is one sequence ``all``). ``start`` and
    ``length`` are required in a table and become i8; missing ``name`` / ``source`` are filled in. Raises
    :class:`InputError` when a range falls outside the ``n_frames`` frames."""
    if SEQUENCES not in f:  # no table: the whole file is one sequence
        return {"start": np.array([0]), "length": np.array([n_frames]), "name": np.array(["all"], dtype=object),
                "source": np.array([""], dtype=object)}
    node = f[SEQUENCES]
    cols: dict[str, np.ndarray] = {}
    if isinstance(node, h5py.Group):
        for key in node:
            ds = node[key]
            if ds.dtype.kind in "OSU":
                cols[key] = np.array(ds.asstr()[()], dtype=object).reshape(-1)
            else:
                cols[key] = np.asarray(ds[()]).reshape(len(ds), *ds.shape[1:]) if ds.ndim else np.asarray([ds[()]])
    else:  # compound dataset
        table = node[()]
        for key in table.dtype.names:
            col = table[key]
            if col.dtype.kind in "OS":
                col = np.array([c.decode("utf-8") if isinstance(c, bytes) else str(c) for c in col], dtype=object)
            cols[key] = col
    for key in ("start", "length"):
        if key not in cols:
            raise InputError(path, f"{SEQUENCES}/{key}", "missing")
        try:
            cols[key] = cols[key].astype(np.int64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(path, f"{SEQUENCES}/{key}", "not integers") from None
    n = len(cols["start"])
    for key in ("name", "source"):
        if key not in cols:
            cols[key] = np.array([f"seq{i}" if key == "name" else "" for i in range(n)], dtype=object)
    for key, col in cols.items():
        if len(col) != n:
            raise InputError(path, f"{SEQUENCES}/{key}", f"{len(col)} rows, but start has {n}")
    if np.any(cols["length"] < 0) or np.any(cols["start"] < 0) or np.any(cols["start"] + cols["length"] > n_frames):
        raise InputError(path, SEQUENCES, f"start/length point outside the {n_frames} frames")
    return cols


def read_frame_range(f: h5py.File, start: int, stop: int, names: Iterable[str] = tuple(FRAME_FIELDS)
                     ) -> dict[str, np.ndarray]:
    """Frames [start, stop) of each per-frame dataset in ``names`` that the file has (absent ones are left out)."""
    return {k: _read(f, k, slice(start, stop)) for k in names if k in f}


#: what h5py (and numpy on attributes of the wrong type) raise on a damaged file
READ_ERRORS = (TypeError, ValueError, IndexError, KeyError, OSError, RuntimeError)


def _read(f: h5py.File, name: str, sel) -> np.ndarray:
    """``f[name][sel]``; InputError naming the file and dataset when h5py cannot read it (corrupt chunks)."""
    try:
        return f[name][sel]
    except READ_ERRORS as err:
        raise InputError(f.filename, name, f"cannot read ({type(err).__name__}: {err})") from None


def _positive(ds: "Dataset", fps: np.ndarray) -> np.ndarray:
    if not (np.isfinite(fps) & (fps > 0)).all():
        ds._fail(f"{SEQUENCES}/fps", "frame rates must be positive and finite")
    return fps


# --------------------------------------------------------------------------------- reading: the validated view
@dataclass
class SequenceView:
    """Lazy view of one sequence: metadata now, arrays read on access."""

    _file: h5py.File
    index: int
    name: str
    start: int
    length: int
    source: str
    layout: str
    body_json: str
    fps: float
    seed: int

    @property
    def body(self) -> dict:
        return json.loads(self.body_json) if self.body_json else {}

    @property
    def stop(self) -> int:
        return self.start + self.length

    def read_field(self, name: str, frames: slice | None = None) -> np.ndarray:
        """Per-frame dataset ``name`` over this sequence, or over ``frames`` (a slice relative to its start)."""
        if name not in FRAME_FIELDS:
            raise KeyError(name)
        s = slice(self.start, self.stop) if frames is None else _sub(frames, self.start, self.length)
        return _read(self._file, name, s)

    def __getattr__(self, name: str) -> np.ndarray:
        if name in FRAME_FIELDS:
            return self.read_field(name)
        raise AttributeError(name)

    def read(self) -> SequenceRecord:
        return SequenceRecord(name=self.name, source=self.source, layout=self.layout, body=self.body_json,
                              fps=self.fps, seed=self.seed, **{n: self.read_field(n) for n in FRAME_FIELDS})


def _sub(frames: slice, start: int, length: int) -> slice:
    a, b, step = frames.indices(length)
    return slice(start + a, start + b, step)


class Dataset:
    """An open dataset file (read-only), validated against the schema. Open one per process / DataLoader worker:
    h5py handles do not pickle.

    Metadata: ``marker_names``, ``joint_names``, ``joint_parents``, ``num_frames``, ``units``, ``up_axis``,
    ``rig_yaml``, ``generator_version``, ``config``, :attr:`attrs`, :meth:`header`. Sequences: ``len(ds)``,
    :attr:`sequence_names`, ``ds[i]`` / ``ds["name"]`` / iteration (:class:`SequenceView`), :meth:`sequence_table`
    (all rows as columns). Frames of the whole file: :meth:`read_field`.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, None, "no such dataset file")
        self._f = open_file(self.path)
        try:
            self._validate()
        except InputError:
            self._f.close()
            raise
        except READ_ERRORS as err:  # attributes/tables of the wrong type, or metadata h5py cannot read
            self._f.close()
            raise InputError(self.path, None, f"not a readable dataset ({type(err).__name__}: {err})") from None
        except BaseException:
            self._f.close()
            raise

    def _fail(self, field_name: str, message: str) -> None:
        raise InputError(self.path, field_name, message)

    def _validate(self) -> None:
        f = self._f
        for a in REQUIRED_ATTRS:
            if a not in f.attrs:
                self._fail(a, "missing attribute")
        self.marker_names = [as_text(s) for s in f.attrs[ATTR_MARKER_NAMES]]
        self.joint_names = [as_text(s) for s in f.attrs[ATTR_JOINT_NAMES]]
        self.joint_parents = np.asarray(f.attrs[ATTR_JOINT_PARENTS], dtype=np.int64)
        if self.joint_parents.shape != (len(self.joint_names),):
            self._fail(ATTR_JOINT_PARENTS,
                       f"{self.joint_parents.shape[0]} entries for {len(self.joint_names)} joints")
        m, j = len(self.marker_names), len(self.joint_names)
        frames = None
        for name in FRAME_FIELDS:
            if name not in f or not isinstance(f[name], h5py.Dataset):
                self._fail(name, "missing dataset")
            ds = f[name]
            tail = trailing_shape(name, m, j)
            if ds.shape[1:] != tail:
                self._fail(name, f"shape {ds.shape} does not match {m} markers / {j} joints (expected (F,)+{tail})")
            if frames is None:
                frames = ds.shape[0]
            elif ds.shape[0] != frames:
                self._fail(name, f"{ds.shape[0]} frames, but markers has {frames}")
            check_stored(ds, self.path, name)
        self.num_frames = int(frames or 0)
        if SEQUENCES not in f or not isinstance(f[SEQUENCES], h5py.Group):
            self._fail(SEQUENCES, "missing group")
        g = f[SEQUENCES]
        n = None
        for name in SEQUENCE_FIELDS:
            if name not in g:
                self._fail(f"{SEQUENCES}/{name}", "missing dataset")
            if n is None:
                n = g[name].shape[0]
            elif g[name].shape[0] != n:
                self._fail(f"{SEQUENCES}/{name}", f"{g[name].shape[0]} rows, but {SEQUENCES}/start has {n}")
        starts = g["start"][()].astype(np.int64)
        lengths = g["length"][()].astype(np.int64)
        if np.any(lengths < 0) or np.any(starts < 0) or np.any(starts + lengths > self.num_frames):
            self._fail(f"{SEQUENCES}/start", "sequence frame ranges fall outside the per-frame datasets")
        self._rows = {
            "start": starts, "length": lengths, "fps": _positive(self, g["fps"][()].astype(np.float64)),
            "seed": g["seed"][()].astype(np.uint64),
            **{k: [as_text(s) for s in g[k][()]] for k in SEQUENCE_TEXT_FIELDS},
        }
        names = self._rows["name"]
        if len(set(names)) != len(names):
            self._fail(f"{SEQUENCES}/name", "duplicate sequence names")
        self._by_name = {s: i for i, s in enumerate(names)}
        try:
            self.rig_yaml: dict[str, str] = json.loads(as_text(f.attrs[ATTR_RIG_YAML]) or "{}")
        except json.JSONDecodeError as err:
            self._fail(ATTR_RIG_YAML, f"not a JSON object ({err})")
        if not isinstance(self.rig_yaml, dict) or not all(isinstance(v, str) for v in self.rig_yaml.values()):
            self._fail(ATTR_RIG_YAML, "not a JSON object of layout name -> rig YAML text")
        self.units = as_text(f.attrs[ATTR_UNITS])
        self.up_axis = as_text(f.attrs[ATTR_UP_AXIS])
        self.generator_version = as_text(f.attrs[ATTR_GENERATOR_VERSION])
        self.config = as_text(f.attrs[ATTR_CONFIG])

    # --- access
    @property
    def attrs(self) -> h5py.AttributeManager:
        return self._f.attrs

    @property
    def file(self) -> h5py.File:
        """The raw h5py handle. Prefer :meth:`read_field` and :meth:`sequence_table`, which keep callers on the
        schema."""
        return self._f

    @property
    def sequence_names(self) -> list[str]:
        return list(self._rows["name"])

    def sequence_table(self) -> dict[str, np.ndarray]:
        """Every row of the sequences table as parallel columns (copies): ``start``, ``length`` (i8), ``fps``
        (f8), ``seed`` (u8) and the text columns ``name``, ``source``, ``layout``, ``body`` (object arrays of str)."""
        return {k: np.array(v, dtype=object) if k in SEQUENCE_TEXT_FIELDS else v.copy()
                for k, v in self._rows.items()}

    def read_field(self, name: str, frames: slice | None = None) -> np.ndarray:
        """Per-frame dataset ``name`` (one of :data:`FRAME_FIELDS`) over all frames of the file, or over
        ``frames`` (a slice of file frame numbers)."""
        if name not in FRAME_FIELDS:
            raise KeyError(name)
        return _read(self._f, name, () if frames is None else frames)

    def __len__(self) -> int:
        return len(self._rows["name"])

    def sequence(self, key: int | str) -> SequenceView:
        if isinstance(key, str):
            if key not in self._by_name:
                raise InputError(self.path, "sequence", f"no sequence named {key!r}")
            i = self._by_name[key]
        else:
            i = int(key)
            if not -len(self) <= i < len(self):
                raise InputError(self.path, "sequence", f"index {i} out of range ({len(self)} sequences)")
            i %= len(self)
        r = self._rows
        return SequenceView(self._f, i, r["name"][i], int(r["start"][i]), int(r["length"][i]), r["source"][i],
                            r["layout"][i], r["body"][i], float(r["fps"][i]), int(r["seed"][i]))

    __getitem__ = sequence

    def __iter__(self) -> Iterator[SequenceView]:
        for i in range(len(self)):
            yield self.sequence(i)

    def header(self) -> DatasetHeader:
        known = set(REQUIRED_ATTRS) | {ATTR_SCHEMA_VERSION}
        extra = {k: v for k, v in self._f.attrs.items() if k not in known}
        return DatasetHeader(self.marker_names, self.joint_names, self.joint_parents, dict(self.rig_yaml),
                             self.generator_version, self.config, self.units, self.up_axis, extra)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "Dataset":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_dataset(path: str | os.PathLike) -> Dataset:
    """Open and validate a dataset; :class:`InputError` names the file and the missing/mismatched piece."""
    return Dataset(path)
