"""The HDF5 dataset: many sequences concatenated along frames (design.md section 8, the contract with the solver).

Layout of a file::

    /markers          (F, M, 3)    f4   clean marker positions, metres, Z-up
    /observed         (F, M, 3)    f4   NaN where not reconstructable / randomly occluded; shifted markers displaced
    /visible          (F, M)       bool
    /camera_count     (F, M)       u1   cameras that see each marker (0 for purely random corruption)
    /shifted          (F, M)       bool
    /joints           (F, J, 3)    f4   global joint positions
    /joint_rotations  (F, J, 3, 3) f4   global joint rotations
    /sequences/       group of parallel datasets, one row per sequence:
        start, length (i8), name, source, layout, body (UTF-8 text; body = JSON of the shape parameters),
        fps (f8), seed (u8)
    attributes: marker_names, joint_names, joint_parents, units ("m"), up_axis ("Z"),
        rig_yaml (JSON object: layout name -> YAML text), generator_version, config (text), schema_version

Per-frame datasets are resizable along frames, chunked (1024, ...), lzf-compressed; no timestamps are stored and
creation order is tracked, so the same inputs give a byte-identical file.

Writing: :class:`DatasetWriter` writes ``<out>.tmp`` beside the target and renames it on a clean close; on an
exception the temporary file is removed. For resumable generation each finished sequence is first saved as a
*part* (``<out>.parts/<sequence-id>.npz``, written atomically, see :func:`write_part`), and :func:`merge_parts`
builds the final file from the parts in a deterministic order. Reading: :func:`open_dataset`.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import h5py
import numpy as np

from occlu.core.errors import InputError
from occlu.formats.text import atomic_path

SCHEMA_VERSION = 1
CHUNK_FRAMES = 1024

#: per-frame datasets: name -> (dtype, trailing shape given M markers and J joints)
FRAME_FIELDS: dict[str, tuple[str, str]] = {
    "markers": ("f4", "M3"),
    "observed": ("f4", "M3"),
    "visible": ("bool", "M"),
    "camera_count": ("u1", "M"),
    "shifted": ("bool", "M"),
    "joints": ("f4", "J3"),
    "joint_rotations": ("f4", "J33"),
}
SEQUENCE_TEXT_FIELDS = ("name", "source", "layout", "body")
SEQUENCE_FIELDS = {"start": "i8", "length": "i8", "name": "str", "source": "str", "layout": "str", "body": "str",
                   "fps": "f8", "seed": "u8"}
REQUIRED_ATTRS = ("marker_names", "joint_names", "joint_parents", "units", "up_axis", "rig_yaml",
                  "generator_version", "config")


def _trailing(kind: str, m: int, j: int) -> tuple[int, ...]:
    return {"M3": (m, 3), "M": (m,), "J3": (j, 3), "J33": (j, 3, 3)}[kind]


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
        for name, (dtype, kind) in FRAME_FIELDS.items():
            shape = np.shape(getattr(self, name))
            want = (t,) + _trailing(kind, num_markers, num_joints)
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
        for name, (dtype, kind) in FRAME_FIELDS.items():
            tail = _trailing(kind, self._m, self._j)
            f.create_dataset(name, shape=(0,) + tail, maxshape=(None,) + tail, dtype=dtype,
                             chunks=(chunk_frames,) + tail, compression="lzf", shuffle=False,
                             fillvalue=np.nan if dtype == "f4" else None, track_times=False)
        g = f.create_group("sequences", track_order=True)
        for name, dtype in SEQUENCE_FIELDS.items():
            dt = h5py.string_dtype("utf-8") if dtype == "str" else dtype
            g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(256,), track_times=False)
        a = f.attrs
        a["schema_version"] = np.int64(SCHEMA_VERSION)
        a["marker_names"] = np.array(h.marker_names, dtype=h5py.string_dtype("utf-8"))
        a["joint_names"] = np.array(h.joint_names, dtype=h5py.string_dtype("utf-8"))
        a["joint_parents"] = h.joint_parents.astype(np.int64)
        a["units"] = h.units
        a["up_axis"] = h.up_axis
        a["rig_yaml"] = json.dumps(dict(h.rig_yaml), sort_keys=True)
        a["generator_version"] = h.generator_version
        a["config"] = h.config
        for k, v in sorted(h.extra_attrs.items()):
            if k in a:
                raise ValueError(f"extra attribute {k!r} clashes with a schema attribute")
            a[k] = v

    @property
    def num_frames(self) -> int:
        return self._frames

    def append(self, rec: SequenceRecord) -> None:
        if self._closed:
            raise ValueError("writer is closed")
        rec.check(self._m, self._j)
        if rec.name in self._names:
            raise ValueError(f"duplicate sequence name {rec.name!r}")
        self._names.add(rec.name)
        f, t, start = self._f, rec.num_frames, self._frames
        for name, (dtype, _kind) in FRAME_FIELDS.items():
            ds = f[name]
            ds.resize(start + t, axis=0)
            if t:
                ds[start:start + t] = np.asarray(getattr(rec, name)).astype(dtype, copy=False)
        row = {"start": start, "length": t, "name": rec.name, "source": rec.source, "layout": rec.layout,
               "body": rec.body_json(), "fps": float(rec.fps), "seed": int(rec.seed)}
        g = f["sequences"]
        n = g["start"].shape[0]
        for name, value in row.items():
            ds = g[name]
            ds.resize(n + 1, axis=0)
            ds[n] = value
        self._frames = start + t

    def close(self) -> Path:
        """Finish the file and rename it to its final name. Returns the final path."""
        if not self._closed:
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


# ----------------------------------------------------------------------------------------- parts (resume)
_SAFE_ID = re.compile(r"[^A-Za-z0-9._-]+")


def parts_dir_for(out_path: str | os.PathLike) -> Path:
    """The work directory of a run writing ``out_path``: ``<out>.parts``."""
    p = Path(out_path)
    return p.with_name(p.name + ".parts")


def part_path(parts_dir: str | os.PathLike, sequence_id: str) -> Path:
    """File of one finished sequence: a filesystem-safe form of ``sequence_id`` plus a short hash of the exact id,
    so that ids differing only in unsafe characters (``a/b`` vs ``a_b``) never share a file."""
    safe = _SAFE_ID.sub("_", sequence_id).strip("._")[:80] or "_"
    digest = hashlib.sha1(sequence_id.encode("utf-8")).hexdigest()[:8]
    return Path(parts_dir) / f"{safe}-{digest}.npz"


def part_exists(parts_dir: str | os.PathLike, sequence_id: str) -> bool:
    return part_path(parts_dir, sequence_id).is_file()


def write_part(parts_dir: str | os.PathLike, sequence_id: str, rec: SequenceRecord) -> Path:
    """Save one finished sequence atomically (temp file + rename): a part is either complete or absent."""
    target = part_path(parts_dir, sequence_id)
    target.parent.mkdir(parents=True, exist_ok=True)
    arrays = {name: np.asarray(getattr(rec, name)).astype(dtype if dtype != "bool" else bool, copy=False)
              for name, (dtype, _k) in FRAME_FIELDS.items()}
    meta = {"name": rec.name, "source": rec.source, "layout": rec.layout, "body": rec.body_json(),
            "fps": float(rec.fps), "seed": int(rec.seed), "sequence_id": sequence_id}
    with atomic_path(target, ".tmp") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    return target


def read_part(path: str | os.PathLike) -> SequenceRecord:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {name: z[name] for name in FRAME_FIELDS}
    except (OSError, ValueError, KeyError) as err:
        raise InputError(path, None, f"unreadable sequence part ({err})") from None
    return SequenceRecord(name=meta["name"], source=meta["source"], layout=meta["layout"], body=meta["body"],
                          fps=meta["fps"], seed=meta["seed"], **arrays)


def merge_parts(parts_dir: str | os.PathLike, out_path: str | os.PathLike, header: DatasetHeader,
                sequence_ids: Sequence[str] | None = None, *, remove_parts: bool = False,
                progress: bool = False) -> Path:
    """Merge the parts into the final dataset, in the order of ``sequence_ids`` (default: sorted part names).

    A missing part is an error (the run is not finished). With ``remove_parts`` the work directory is deleted
    after the final file is in place.
    """
    parts_dir = Path(parts_dir)
    if sequence_ids is None:
        paths = sorted(parts_dir.glob("*.npz"))
    else:
        paths = [part_path(parts_dir, s) for s in sequence_ids]
        missing = [s for s, p in zip(sequence_ids, paths) if not p.is_file()]
        if missing:
            raise InputError(parts_dir, None, f"{len(missing)} sequence part(s) missing, e.g. {missing[0]!r}")
    iterator: Iterable[Path] = paths
    if progress:
        from tqdm import tqdm
        iterator = tqdm(paths, desc="merge", unit="seq")
    out = write_dataset(out_path, header, (read_part(p) for p in iterator))
    if remove_parts:
        for p in paths:
            p.unlink(missing_ok=True)
        try:
            parts_dir.rmdir()
        except OSError:
            pass
    return out


# --------------------------------------------------------------------------------------------------- reading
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
        if name not in FRAME_FIELDS:
            raise KeyError(name)
        s = slice(self.start, self.stop) if frames is None else _sub(frames, self.start, self.length)
        return self._file[name][s]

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
    """An open dataset file (read-only). Open one per process / DataLoader worker: h5py handles do not pickle."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, None, "no such dataset file")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as err:
            raise InputError(self.path, None, f"not an HDF5 file ({err})") from None
        try:
            self._validate()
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
        self.marker_names = [_text(s) for s in f.attrs["marker_names"]]
        self.joint_names = [_text(s) for s in f.attrs["joint_names"]]
        self.joint_parents = np.asarray(f.attrs["joint_parents"], dtype=np.int64)
        if self.joint_parents.shape != (len(self.joint_names),):
            self._fail("joint_parents", f"{self.joint_parents.shape[0]} entries for {len(self.joint_names)} joints")
        m, j = len(self.marker_names), len(self.joint_names)
        frames = None
        for name, (dtype, kind) in FRAME_FIELDS.items():
            if name not in f or not isinstance(f[name], h5py.Dataset):
                self._fail(name, "missing dataset")
            ds = f[name]
            tail = _trailing(kind, m, j)
            if ds.shape[1:] != tail:
                self._fail(name, f"shape {ds.shape} does not match {m} markers / {j} joints (expected (F,)+{tail})")
            if frames is None:
                frames = ds.shape[0]
            elif ds.shape[0] != frames:
                self._fail(name, f"{ds.shape[0]} frames, but markers has {frames}")
        self.num_frames = int(frames or 0)
        if "sequences" not in f or not isinstance(f["sequences"], h5py.Group):
            self._fail("sequences", "missing group")
        g = f["sequences"]
        n = None
        for name in SEQUENCE_FIELDS:
            if name not in g:
                self._fail(f"sequences/{name}", "missing dataset")
            if n is None:
                n = g[name].shape[0]
            elif g[name].shape[0] != n:
                self._fail(f"sequences/{name}", f"{g[name].shape[0]} rows, but sequences/start has {n}")
        starts = g["start"][()].astype(np.int64)
        lengths = g["length"][()].astype(np.int64)
        if np.any(lengths < 0) or np.any(starts < 0) or np.any(starts + lengths > self.num_frames):
            self._fail("sequences/start", "sequence frame ranges fall outside the per-frame datasets")
        self._rows = {
            "start": starts, "length": lengths, "fps": g["fps"][()].astype(np.float64),
            "seed": g["seed"][()].astype(np.uint64),
            **{k: [_text(s) for s in g[k][()]] for k in SEQUENCE_TEXT_FIELDS},
        }
        names = self._rows["name"]
        if len(set(names)) != len(names):
            self._fail("sequences/name", "duplicate sequence names")
        self._by_name = {s: i for i, s in enumerate(names)}
        try:
            self.rig_yaml: dict[str, str] = json.loads(_text(f.attrs["rig_yaml"]) or "{}")
        except json.JSONDecodeError as err:
            self._fail("rig_yaml", f"not a JSON object ({err})")
        self.units = _text(f.attrs["units"])
        self.up_axis = _text(f.attrs["up_axis"])
        self.generator_version = _text(f.attrs["generator_version"])
        self.config = _text(f.attrs["config"])

    # --- access
    @property
    def attrs(self) -> h5py.AttributeManager:
        return self._f.attrs

    @property
    def file(self) -> h5py.File:
        return self._f

    @property
    def sequence_names(self) -> list[str]:
        return list(self._rows["name"])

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
        known = set(REQUIRED_ATTRS) | {"schema_version"}
        extra = {k: v for k, v in self._f.attrs.items() if k not in known}
        return DatasetHeader(self.marker_names, self.joint_names, self.joint_parents, dict(self.rig_yaml),
                             self.generator_version, self.config, self.units, self.up_axis, extra)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "Dataset":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _text(v: Any) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.ndarray) and v.shape == ():
        return _text(v[()])
    return str(v)


def open_dataset(path: str | os.PathLike) -> Dataset:
    """Open and validate a dataset; :class:`InputError` names the file and the missing/mismatched piece."""
    return Dataset(path)


# --------------------------------------------------------------------------------------------------- exports
def openmocap_arrays(rec: SequenceRecord | SequenceView) -> dict[str, np.ndarray]:
    """OpenMoCap npz arrays of one sequence: ``M`` clean (T,M,3), ``M1`` input with 0 where occluded (the official
    format's convention), ``J_t`` (T,J,3), ``J_R`` (T,J,3,3) global rotations. All float32."""
    obs = np.asarray(rec.observed, dtype=np.float32)
    vis = np.asarray(rec.visible, dtype=bool)
    m1 = np.where(vis[..., None] & ~np.isnan(obs), obs, np.float32(0.0)).astype(np.float32)
    return {"M": np.asarray(rec.markers, dtype=np.float32), "M1": m1,
            "J_t": np.asarray(rec.joints, dtype=np.float32), "J_R": np.asarray(rec.joint_rotations, dtype=np.float32)}


def write_openmocap_npz(path: str | os.PathLike, rec: SequenceRecord | SequenceView) -> Path:
    """Write one sequence as an OpenMoCap input npz, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".tmp") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **openmocap_arrays(rec))
    return path


def export_openmocap(dataset: Dataset, out_dir: str | os.PathLike, names: Sequence[str] | None = None) -> list[Path]:
    """One ``<sequence>.npz`` per sequence (names made filesystem-safe) under ``out_dir``."""
    out = []
    for key in (names if names is not None else dataset.sequence_names):
        seq = dataset.sequence(key)
        safe = _SAFE_ID.sub("_", seq.name).strip("._") or f"sequence{seq.index:05d}"
        out.append(write_openmocap_npz(Path(out_dir) / f"{safe}.npz", seq))
    return out


def export_c3d(dataset: Dataset, out_dir: str | os.PathLike, names: Sequence[str] | None = None, *,
               which: str = "observed") -> list[Path]:
    """One ``<sequence>.c3d`` per sequence: ``which="observed"`` (gaps as missing samples, shifts kept: a synthetic
    capture) or ``"markers"`` (the clean ground truth)."""
    from occlu.formats.c3d_write import write_c3d

    if which not in ("observed", "markers"):
        raise ValueError("which must be 'observed' or 'markers'")
    out = []
    for key in (names if names is not None else dataset.sequence_names):
        seq = dataset.sequence(key)
        pts = seq.read_field(which)
        vis = seq.read_field("visible") if which == "observed" else None
        safe = _SAFE_ID.sub("_", seq.name).strip("._") or f"sequence{seq.index:05d}"
        out.append(write_c3d(Path(out_dir) / f"{safe}.c3d", pts, dataset.marker_names, seq.fps, visible=vis))
    return out
