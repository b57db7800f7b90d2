"""Training and evaluation data from the generator's HDF5 files (schema: docs/generate.md, "The HDF5 file").

The solver knows the generator only through that schema, which it reads with the helpers of
:mod:`occlu.formats.hdf5` (the one module defining it); it never imports ``occlu``'s generation modules. What is
solver-specific lives here:

* :func:`read_info` opens a file once, checks what the solver needs (metres, Z-up, the per-frame fields it reads;
  ``shifted`` and the sequences table are optional) and returns names, parents and the sequence table.
* :func:`split_sequences` splits by *sequence group* (never by frame): sequences that share a ``source`` motion
  (the same take rendered with other bodies/rigs) always land on the same side.
* :class:`FrameStream` is a torch ``IterableDataset`` that opens the file lazily inside each DataLoader worker
  (h5py handles cannot be pickled), reads whole chunk-aligned blocks of frames (one decompression per chunk), shuffles
  frames inside a buffer of blocks and yields ready-made batches, optionally augmented by :class:`Augment`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import h5py
import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from occlu.core.errors import InputError
from occlu.formats import hdf5 as schema

from .augment import SEQUENCE_KEY, Mirror, SubjectAugment
from .context import CONTEXT_OBSERVED, CONTEXT_VISIBLE, neighbours
from .rotations import rotation_about_z

#: the per-frame fields the solver reads (``camera_count`` is the generator's own diagnostic)
SOLVER_FIELDS = (schema.MARKERS, schema.OBSERVED, schema.VISIBLE, schema.SHIFTED, schema.JOINTS,
                 schema.JOINT_ROTATIONS)
#: FrameStream's buffer keys of the context frames (prefix) and of whether a step stays inside the sequence
_CTX = "ctx:"
_CTX_INSIDE = "ctx_inside"
#: the ones a file must have (``shifted`` is all False when absent)
REQUIRED_FIELDS = tuple(k for k in SOLVER_FIELDS if k != schema.SHIFTED)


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


def read_info(path) -> DatasetInfo:
    """Open ``path``, check the schema, return its :class:`DatasetInfo`. Raises InputError on a bad file."""
    path = str(path)
    try:
        return _read_info(path)
    except FileNotFoundError:
        raise
    except schema.READ_ERRORS as err:  # metadata h5py cannot read (a damaged file)
        raise InputError(path, None, f"not a readable dataset ({type(err).__name__}: {err})") from None


def _read_info(path: str) -> DatasetInfo:
    with schema.open_file(path) as f:
        n, m, j = schema.check_frame_datasets(f, path, REQUIRED_FIELDS, optional=(schema.SHIFTED,))
        try:
            marker_names = schema.as_names(f.attrs[schema.ATTR_MARKER_NAMES])
            joint_names = schema.as_names(f.attrs[schema.ATTR_JOINT_NAMES])
            parents = np.asarray(f.attrs[schema.ATTR_JOINT_PARENTS], dtype=np.int64).ravel()
        except KeyError as err:
            raise InputError(path, str(err.args[0]), "attribute missing") from None
        except (TypeError, ValueError):
            raise InputError(path, schema.ATTR_JOINT_PARENTS, "not a list of joint indices") from None
        if len(marker_names) != m:
            raise InputError(path, "marker_names", f"{len(marker_names)} names for {m} markers")
        if len(joint_names) != j or len(parents) != j:
            raise InputError(path, "joint_names", f"{len(joint_names)} names / {len(parents)} parents for {j} joints")
        units = schema.as_text(f.attrs.get(schema.ATTR_UNITS), "m")
        if units not in ("m", "metre", "meter", "metres", "meters"):
            raise InputError(path, "units", f"{units!r}: the solver reads metres")
        up = schema.as_text(f.attrs.get(schema.ATTR_UP_AXIS), "Z").upper()
        if up != "Z":
            raise InputError(path, "up_axis", f"{up!r}: the solver expects Z-up data")
        seqs = schema.read_sequence_table(f, path, n)
        return DatasetInfo(path, n, marker_names, joint_names, parents, units, up,
                           schema.as_text(f.attrs.get(schema.ATTR_GENERATOR_VERSION)), seqs)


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
    ``groups`` (B,) int: frames of one group (a frame and its temporal context) share one rotation, drawn per group;
    occlusion and shifts stay per frame.
    """
    rotate_z: bool = True
    occlusion_sigma: float = 0.1
    shift_sigma: float = 0.05
    shift_beta: float = 0.1
    min_visible: int = 4

    def __call__(self, batch: dict[str, np.ndarray], rng: np.random.Generator,
                 groups: np.ndarray | None = None) -> dict[str, np.ndarray]:
        b, m = batch["visible"].shape
        out = dict(batch)
        if self.rotate_z:
            if groups is None:
                rz = rotation_about_z(rng.uniform(-math.pi, math.pi, size=b)).astype(np.float32)
            else:
                groups = np.asarray(groups, dtype=np.int64)
                n_groups = int(groups.max()) + 1
                rz = rotation_about_z(rng.uniform(-math.pi, math.pi, size=n_groups)).astype(np.float32)[groups]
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
    """Chunk-aligned (start, end) blocks of the ranges."""
    out = []
    for a, b in ranges:
        s = a
        while s < b:
            e = min(b, (s // block + 1) * block)  # chunk-aligned ends
            out.append((s, e))
            s = e
    return out


def read_frames(f: h5py.File, a: int, b: int) -> dict[str, np.ndarray]:
    """Frames [a, b) of every per-frame field the solver uses (``shifted`` all False when the file lacks it), from
    a handle of :func:`occlu.formats.hdf5.open_file`. ``visible`` is cleared where ``observed`` is not finite."""
    out = schema.read_frame_range(f, a, b, SOLVER_FIELDS)
    if "shifted" not in out:
        out["shifted"] = np.zeros(out["visible"].shape, dtype=bool)
    out["visible"] = out["visible"].astype(bool) & np.isfinite(out["observed"]).all(-1)
    out["shifted"] = out["shifted"].astype(bool)
    return out


class FrameStream(IterableDataset):
    """Batches of frames from the given frame ranges, streamed lazily from HDF5 (use with ``batch_size=None``).

    Each worker opens the file itself and reads its share of chunk-aligned blocks. With ``shuffle`` the block order
    and the frames inside a buffer of ``buffer_blocks`` blocks are permuted by a Generator seeded from
    (seed, epoch, worker id), and (seed, epoch, rank, worker id) when a data-parallel ``rank`` is given (each rank
    streams its own ranges); call :meth:`set_epoch` before each epoch. Yields dicts of torch tensors.

    ``subject`` (:class:`solver.augment.SubjectAugment`, with ``marker_joint`` and ``parents``): a subject per
    sequence (each range is one sequence, keyed by its first frame), drawn from (seed, epoch, sequence) and applied
    before ``augment``. ``mirror`` (:class:`solver.augment.Mirror`): a share of the frames mirrored left-right,
    after the subject and before ``augment``.

    ``context`` (frame steps, :func:`solver.context.frame_offsets`): every frame also carries the frames at those
    steps from it in its own sequence (:data:`~solver.context.CONTEXT_OBSERVED` (B, K, M, 3), NaN where missing,
    and :data:`~solver.context.CONTEXT_VISIBLE` (B, K, M)). A frame and its context go through the augmentation
    together: the same subject, the same mirroring and rotation; extra occlusion and shifts are drawn per frame.
    A step outside the sequence is missing.
    """

    def __init__(self, path, ranges: list[tuple[int, int]], batch_size: int = 256, shuffle: bool = True,
                 seed: int = 0, augment: Augment | None = None, block: int = 1024, buffer_blocks: int = 8,
                 drop_last: bool = False, rank: int | None = None, subject: SubjectAugment | None = None,
                 marker_joint=None, parents=None, mirror: Mirror | None = None, context=None):
        self.path = str(path)
        self.context = tuple(int(k) for k in context) if context else ()
        if 0 in self.context:
            raise ValueError("a context step of 0 is the frame itself")
        self.ranges = list(ranges)
        self.batch_size = int(batch_size)
        self.shuffle = shuffle
        self.seed = int(seed)
        self.augment = augment
        self.block = int(block)
        self.buffer_blocks = int(buffer_blocks)
        self.drop_last = drop_last
        self.epoch = 0
        self.rank = rank
        self.subject = subject
        self.mirror = mirror
        if subject is not None and (marker_joint is None or parents is None):
            raise ValueError("subject augmentation needs marker_joint and parents")
        self.marker_joint = None if marker_joint is None else np.asarray(marker_joint, dtype=np.int64)
        self.parents = None if parents is None else np.asarray(parents, dtype=np.int64)
        self.n_frames = sum(b - a for a, b in self.ranges)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:  # batches per epoch (approximate with several workers: each may end with a short one)
        return (self.n_frames // self.batch_size) if self.drop_last else math.ceil(self.n_frames / self.batch_size)

    def _read(self, f, a: int, b: int, start: int, end: int) -> dict[str, np.ndarray]:
        if self.context:
            out = self._read_with_context(f, a, b, start, end)
        else:
            out = read_frames(f, a, b)
        if self.subject is not None:
            out[SEQUENCE_KEY] = np.full(b - a, start, np.int64)
        return out

    def _read_with_context(self, f, a: int, b: int, start: int, end: int) -> dict[str, np.ndarray]:
        """Frames [a, b) of the sequence [start, end) and, under ``_CTX + key``, their context frames (n, K, ...);
        ``_CTX_INSIDE`` (n, K): whether the step stays inside the sequence."""
        steps = np.asarray(self.context, dtype=np.int64)
        lo, hi = max(start, a + min(int(steps.min()), 0)), min(end, b + max(int(steps.max()), 0))
        span = read_frames(f, lo, hi)
        rows = np.arange(a, b) - lo
        safe, inside = neighbours(rows, steps, 0, hi - lo)  # [lo, hi) holds every frame a step can reach
        out = {k: v[rows] for k, v in span.items()}
        out.update({_CTX + k: v[safe] for k, v in span.items()})
        out[_CTX_INSIDE] = inside
        return out

    def _emit(self, buf: dict[str, np.ndarray], n: int, rng):
        batch = {k: v[:n] for k, v in buf.items()}
        groups = None
        if self.context:  # the frames and their context frames, flattened, augmented together
            k = len(self.context)
            inside = batch.pop(_CTX_INSIDE)
            ctx = {key[len(_CTX):]: batch.pop(key) for key in list(batch) if key.startswith(_CTX)}
            batch = {key: np.concatenate([v, ctx[key].reshape(n * k, *ctx[key].shape[2:])]) if key in ctx
                     else np.concatenate([v, np.repeat(v, k, axis=0)]) for key, v in batch.items()}
            groups = np.concatenate([np.arange(n), np.repeat(np.arange(n), k)])
        if self.subject is not None:
            batch = self.subject(batch, (self.seed, self.epoch), self.marker_joint, self.parents)
            batch.pop(SEQUENCE_KEY)
        if self.mirror is not None:
            batch = self.mirror(batch, rng, groups)
        if self.augment is not None:
            batch = self.augment(batch, rng, groups)
        if self.context:
            m = batch["visible"].shape[1]
            cvis = batch["visible"][n:].reshape(n, k, m) & inside[..., None]
            cobs = batch["observed"][n:].reshape(n, k, m, 3)
            batch = {key: v[:n] for key, v in batch.items()}
            batch[CONTEXT_VISIBLE] = cvis
            batch[CONTEXT_OBSERVED] = np.where(cvis[..., None], cobs, np.float32(np.nan)).astype(np.float32)
        return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in batch.items()}

    def __iter__(self):
        wi = get_worker_info()
        wid, nw = (0, 1) if wi is None else (wi.id, wi.num_workers)
        key = [self.seed, self.epoch, wid] if self.rank is None else [self.seed, self.epoch, self.rank, wid]
        rng = np.random.default_rng(key)
        blocks = [(s, e, a, b) for a, b in self.ranges for s, e in _blocks([(a, b)], self.block)]
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(len(blocks))
            blocks = [blocks[i] for i in order]
        blocks = blocks[wid::nw]
        bs = self.batch_size
        with schema.open_file(self.path) as f:  # opened here, inside the worker
            pending: dict[str, np.ndarray] | None = None
            for i in range(0, len(blocks), self.buffer_blocks):
                parts = [self._read(f, a, b, start, end) for a, b, start, end in blocks[i:i + self.buffer_blocks]]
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
    with schema.open_file(str(path)) as f:
        parts = [read_frames(f, a, b) for a, b in picked]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
