"""Reading the generator's HDF5 schema (design.md §8) for training and evaluation.

The solver knows the generator only through this schema: it never imports ``occlu``'s generation modules.

* :func:`read_info` opens a file once, checks the schema and returns names, parents and the sequence table.
* :func:`split_sequences` splits by *sequence group* (never by frame): sequences that share a ``source`` motion
  (the same take rendered with other bodies/rigs) always land on the same side.
* :class:`FrameStream` is a torch ``IterableDataset`` that opens the file lazily inside each DataLoader worker
  (h5py handles cannot be pickled), reads whole chunk-aligned blocks of frames (fast with lzf chunks), shuffles
  frames inside a buffer of blocks and yields ready-made batches, optionally augmented by :class:`Augment`.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import h5py
import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from occlu.core.errors import InputError

from .rotations import rotation_about_z

FRAME_FIELDS = ("markers", "observed", "visible", "shifted", "joints", "joint_rotations")
REQUIRED = ("markers", "observed", "visible", "joints", "joint_rotations")


def _strings(value) -> list[str]:
    """An attribute holding a list of names: an array of (byte) strings, or JSON/whitespace text."""
    if isinstance(value, bytes):
        value = value.decode("utf-8")
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return [str(v) for v in json.loads(text)]
        return text.split()
    return [v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in np.asarray(value).ravel()]


def _text(value, default: str = "") -> str:
    if value is None:
        return default
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.ndarray):
        return "\n".join(_strings(value))
    return str(value)


@dataclass
class DatasetInfo:
    path: str
    n_frames: int
    marker_names: list[str]
    joint_names: list[str]
    joint_parents: np.ndarray
    units: str = "m"
    up_axis: str = "Z"
    generator_version: str = ""
    sequences: dict[str, np.ndarray] = field(default_factory=dict)  # parallel arrays, one entry per sequence

    @property
    def n_sequences(self) -> int:
        return len(self.sequences["start"])

    def ranges(self, ids=None) -> list[tuple[int, int]]:
        ids = range(self.n_sequences) if ids is None else ids
        st, ln = self.sequences["start"], self.sequences["length"]
        return [(int(st[i]), int(st[i] + ln[i])) for i in ids]


def _read_sequences(f: h5py.File, path: str, n_frames: int) -> dict[str, np.ndarray]:
    if "sequences" not in f:  # no table: the whole file is one sequence
        return {"start": np.array([0]), "length": np.array([n_frames]), "name": np.array(["all"], dtype=object),
                "source": np.array([""], dtype=object)}
    node = f["sequences"]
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
            raise InputError(path, f"sequences/{key}", "missing")
        cols[key] = cols[key].astype(np.int64)
    n = len(cols["start"])
    for key in ("name", "source"):
        if key not in cols:
            cols[key] = np.array([f"seq{i}" if key == "name" else "" for i in range(n)], dtype=object)
    if np.any(cols["length"] < 0) or np.any(cols["start"] < 0) or np.any(cols["start"] + cols["length"] > n_frames):
        raise InputError(path, "sequences", f"start/length point outside the {n_frames} frames")
    return cols


def read_info(path) -> DatasetInfo:
    """Open ``path``, check the schema, return its :class:`DatasetInfo`. Raises InputError on a bad file."""
    path = str(path)
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        if isinstance(err, FileNotFoundError):
            raise
        raise InputError(path, None, f"not an HDF5 file ({err})") from None
    with f:
        for key in REQUIRED:
            if key not in f:
                raise InputError(path, key, "dataset missing (see design.md §8)")
        n, m = f["markers"].shape[:2]
        j = f["joints"].shape[1]
        shapes = {"markers": (n, m, 3), "observed": (n, m, 3), "visible": (n, m), "joints": (n, j, 3),
                  "joint_rotations": (n, j, 3, 3)}
        if "shifted" in f:
            shapes["shifted"] = (n, m)
        for key, shape in shapes.items():
            if f[key].shape != shape:
                raise InputError(path, key, f"shape {f[key].shape}, expected {shape}")
        try:
            marker_names = _strings(f.attrs["marker_names"])
            joint_names = _strings(f.attrs["joint_names"])
            parents = np.asarray(f.attrs["joint_parents"], dtype=np.int64).ravel()
        except KeyError as err:
            raise InputError(path, str(err.args[0]), "attribute missing") from None
        if len(marker_names) != m:
            raise InputError(path, "marker_names", f"{len(marker_names)} names for {m} markers")
        if len(joint_names) != j or len(parents) != j:
            raise InputError(path, "joint_names", f"{len(joint_names)} names / {len(parents)} parents for {j} joints")
        units = _text(f.attrs.get("units"), "m")
        if units not in ("m", "metre", "meter", "metres", "meters"):
            raise InputError(path, "units", f"{units!r}: the solver reads metres")
        up = _text(f.attrs.get("up_axis"), "Z").upper()
        if up != "Z":
            raise InputError(path, "up_axis", f"{up!r}: the solver expects Z-up data")
        seqs = _read_sequences(f, path, n)
        return DatasetInfo(path, n, marker_names, joint_names, parents, units, up,
                           _text(f.attrs.get("generator_version")), seqs)


def split_sequences(info: DatasetInfo, val_fraction: float = 0.1, seed: int = 0) -> tuple[list[int], list[int]]:
    """Sequence-level split. Sequences sharing a non-empty ``source`` form one group; whole groups go to validation
    until about ``val_fraction`` of the frames are there (at least one group when there are two or more)."""
    src = info.sequences["source"]
    name = info.sequences["name"]
    keys = [s if s else f"name:{nm}" for s, nm in zip(src, name)]
    groups: dict[str, list[int]] = {}
    for i, k in enumerate(keys):
        groups.setdefault(k, []).append(i)
    order = list(groups)
    if val_fraction <= 0 or len(order) < 2:
        return list(range(info.n_sequences)), []
    rng = np.random.default_rng(seed)
    rng.shuffle(order)
    total = int(info.sequences["length"].sum())
    val, frames = [], 0
    for k in order[:-1]:  # leave at least one group for training
        if val and frames >= val_fraction * total:
            break
        val.extend(groups[k])
        frames += int(info.sequences["length"][groups[k]].sum())
    val_set = set(val)
    train = [i for i in range(info.n_sequences) if i not in val_set]
    return train, sorted(val)


@dataclass
class Augment:
    """On-the-fly augmentation of a batch (numpy, seeded Generator passed in).

    * a random rotation about the up axis Z (uniform angle) applied to markers, observed points, joints and rotations;
    * extra random occlusion, Holden-style: per frame p = min(|N(0, occlusion_sigma)|, 2·occlusion_sigma);
    * extra shifted markers: per frame p = min(|N(0, shift_sigma)|, 2·shift_sigma), offset U(-shift_beta, shift_beta)^3.
    At least ``min_visible`` markers per frame stay visible (extra occlusion is skipped on frames that would drop below).
    """
    rotate_z: bool = True
    occlusion_sigma: float = 0.1
    shift_sigma: float = 0.05
    shift_beta: float = 0.1
    min_visible: int = 4

    def __call__(self, batch: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
        b, m = batch["visible"].shape
        out = dict(batch)
        if self.rotate_z:
            rz = rotation_about_z(rng.uniform(-math.pi, math.pi, size=b)).astype(np.float32)
            for key in ("markers", "observed", "joints"):
                out[key] = np.einsum("bij,bnj->bni", rz, batch[key])
            out["joint_rotations"] = np.einsum("bij,bnjk->bnik", rz, batch["joint_rotations"])
        vis = batch["visible"].copy()
        shifted = batch["shifted"].copy()
        obs = out["observed"].copy()
        if self.shift_sigma > 0 and self.shift_beta > 0:
            p = np.minimum(np.abs(rng.normal(0, self.shift_sigma, size=(b, 1))), 2 * self.shift_sigma)
            sh = (rng.random((b, m)) < p) & vis
            off = rng.uniform(-self.shift_beta, self.shift_beta, size=(b, m, 3)).astype(np.float32)
            obs = np.where(sh[..., None], obs + off, obs)
            shifted |= sh
        if self.occlusion_sigma > 0:
            p = np.minimum(np.abs(rng.normal(0, self.occlusion_sigma, size=(b, 1))), 2 * self.occlusion_sigma)
            occ = (rng.random((b, m)) < p) & vis
            ok = (vis & ~occ).sum(1) >= self.min_visible
            occ &= ok[:, None]
            vis &= ~occ
        obs = np.where(vis[..., None], obs, np.float32(np.nan))
        out.update(observed=obs.astype(np.float32), visible=vis, shifted=shifted & vis)
        return out


def _blocks(ranges: list[tuple[int, int]], block: int) -> list[tuple[int, int]]:
    out = []
    for a, b in ranges:
        s = a
        while s < b:
            e = min(b, (s // block + 1) * block)  # chunk-aligned ends
            out.append((s, e))
            s = e
    return out


def read_frames(f: h5py.File, a: int, b: int) -> dict[str, np.ndarray]:
    """Frames [a, b) of every per-frame field the solver uses (``shifted`` all False when the file lacks it)."""
    out = {k: f[k][a:b] for k in FRAME_FIELDS if k in f}
    if "shifted" not in out:
        out["shifted"] = np.zeros(out["visible"].shape, dtype=bool)
    out["visible"] = out["visible"].astype(bool) & np.isfinite(out["observed"]).all(-1)
    out["shifted"] = out["shifted"].astype(bool)
    return out


class FrameStream(IterableDataset):
    """Batches of frames from the given frame ranges, streamed lazily from HDF5 (use with ``batch_size=None``).

    Each worker opens the file itself and reads its share of chunk-aligned blocks. With ``shuffle`` the block order
    and the frames inside a buffer of ``buffer_blocks`` blocks are permuted by a Generator seeded from
    (seed, epoch, worker id); call :meth:`set_epoch` before each epoch. Yields dicts of torch tensors.
    """

    def __init__(self, path, ranges: list[tuple[int, int]], batch_size: int = 256, shuffle: bool = True,
                 seed: int = 0, augment: Augment | None = None, block: int = 1024, buffer_blocks: int = 8,
                 drop_last: bool = False):
        self.path = str(path)
        self.ranges = list(ranges)
        self.batch_size = int(batch_size)
        self.shuffle = shuffle
        self.seed = int(seed)
        self.augment = augment
        self.block = int(block)
        self.buffer_blocks = int(buffer_blocks)
        self.drop_last = drop_last
        self.epoch = 0
        self.n_frames = sum(b - a for a, b in self.ranges)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:  # batches per epoch (approximate with several workers: each may end with a short one)
        return (self.n_frames // self.batch_size) if self.drop_last else math.ceil(self.n_frames / self.batch_size)

    def _emit(self, buf: dict[str, np.ndarray], n: int, rng):
        batch = {k: v[:n] for k, v in buf.items()}
        if self.augment is not None:
            batch = self.augment(batch, rng)
        return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in batch.items()}

    def __iter__(self):
        wi = get_worker_info()
        wid, nw = (0, 1) if wi is None else (wi.id, wi.num_workers)
        rng = np.random.default_rng([self.seed, self.epoch, wid])
        blocks = _blocks(self.ranges, self.block)
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(len(blocks))
            blocks = [blocks[i] for i in order]
        blocks = blocks[wid::nw]
        bs = self.batch_size
        with h5py.File(self.path, "r") as f:
            pending: dict[str, np.ndarray] | None = None
            for i in range(0, len(blocks), self.buffer_blocks):
                parts = [read_frames(f, a, b) for a, b in blocks[i:i + self.buffer_blocks]]
                buf = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
                if self.shuffle:
                    perm = rng.permutation(len(buf["visible"]))
                    buf = {k: v[perm] for k, v in buf.items()}
                if pending is not None:
                    buf = {k: np.concatenate([pending[k], v]) for k, v in buf.items()}
                n = len(buf["visible"])
                s = 0
                while n - s >= bs:
                    yield self._emit({k: v[s:s + bs] for k, v in buf.items()}, bs, rng)
                    s += bs
                pending = {k: v[s:] for k, v in buf.items()} if s < n else None
            if pending is not None and not self.drop_last:
                yield self._emit(pending, len(pending["visible"]), rng)


def sample_frames(path, ranges: list[tuple[int, int]], max_frames: int, rng: np.random.Generator,
                  block: int = 256) -> dict[str, np.ndarray]:
    """Up to ``max_frames`` frames drawn as random contiguous blocks of the ranges (for statistics)."""
    blocks = _blocks(ranges, block)
    order = rng.permutation(len(blocks))
    picked, total = [], 0
    for i in order:
        if total >= max_frames:
            break
        picked.append(blocks[i])
        total += blocks[i][1] - blocks[i][0]
    picked.sort()
    with h5py.File(str(path), "r") as f:
        parts = [read_frames(f, a, b) for a, b in picked]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
