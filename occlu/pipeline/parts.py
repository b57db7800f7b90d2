"""Resumable generation: each finished sequence saved as a *part* file, and the final dataset merged from them.

A part is ``<parts_dir>/<safe sequence id>-<hash>.npz`` (:func:`part_path`), written atomically by
:func:`write_part` (temp file + rename, so a part is either complete or absent); a part made on another machine
arrives as the bytes of that file and is saved by :func:`write_part_bytes`; :func:`part_exists` tells a
resumed run what is already done, and :func:`merge_parts` writes the final HDF5 file
(:mod:`occlu.formats.hdf5`) from the parts in a deterministic order; :class:`PartMerger` writes the same file
while the parts are still being made (``generate`` feeds it each job's sequences, in plan order, as the job
finishes).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from occlu.core.atomic import atomic_path
from occlu.core.errors import InputError
from occlu.formats.hdf5 import FRAME_FIELDS, DatasetHeader, DatasetWriter, SequenceRecord, write_dataset

_SAFE_ID = re.compile(r"[^A-Za-z0-9._-]+")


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


def write_part_bytes(parts_dir: str | os.PathLike, sequence_id: str, data: bytes) -> Path:
    """Save a part that another machine wrote (the bytes of its :func:`write_part` file), atomically as
    :func:`write_part` does. The bytes are checked to be a readable part of that sequence first."""
    import io

    target = part_path(parts_dir, sequence_id)
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            if json.loads(str(z["meta"])).get("sequence_id") != sequence_id:
                raise ValueError("part of another sequence")
    except (OSError, ValueError, KeyError) as err:
        raise InputError(target, None, f"received an unreadable sequence part ({err})") from None
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target, ".tmp") as tmp, open(tmp, "wb") as fh:
        fh.write(data)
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


class PartMerger:
    """The final dataset written from the parts as they come: :meth:`add` appends the parts of the given
    sequences that exist (in the order given: a failed sequence has none and is skipped), :meth:`close` puts the
    file in place and removes the merged parts (and the folder, once empty). Fed every sequence id in plan order,
    it writes the bytes :func:`merge_parts` writes from the same parts. Until :meth:`close` the file is
    ``<out>.tmp``; :meth:`abort` (or leaving a ``with`` block on an exception) removes it, keeping the parts."""

    def __init__(self, parts_dir: str | os.PathLike, out_path: str | os.PathLike, header: DatasetHeader):
        self.parts_dir = Path(parts_dir)
        self.merged: list[str] = []
        self.seconds = 0.0  # spent reading parts and writing (the merge's share of the run)
        self._writer = DatasetWriter(out_path, header)

    def add(self, sequence_ids: Iterable[str]) -> None:
        import time

        t0 = time.perf_counter()
        for sid in sequence_ids:
            path = part_path(self.parts_dir, sid)
            if path.is_file():
                self._writer.append(read_part(path))
                self.merged.append(sid)
        self.seconds += time.perf_counter() - t0

    def close(self, remove_parts: bool = True) -> Path:
        import time

        t0 = time.perf_counter()
        out = self._writer.close()
        if remove_parts:
            for sid in self.merged:
                part_path(self.parts_dir, sid).unlink(missing_ok=True)
            try:
                self.parts_dir.rmdir()
            except OSError:
                pass
        self.seconds += time.perf_counter() - t0
        return out

    def abort(self) -> None:
        self._writer.abort()

    def __enter__(self) -> "PartMerger":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
