"""What a generation run is asked to do and how it splits into work: the config, the motion sources, the jobs.

* :class:`GenerateConfig` – every setting of ``cmu-occlu generate`` (validated before any work starts);
* :func:`expand_motions` / :func:`load_source` – motion files, folders, globs and ``builtin:<name>`` sources;
* :func:`plan_jobs` – one :class:`Job` per source, cut into sequences (windows × layouts) with stable ids;
* :func:`sequence_seed` – the seed of a sequence, from the global seed and its id only;
* :func:`source_stem` / :func:`unique_name` – the name a source's sequences are called by, made unique the one
  way the package does it (``walk``, ``walk~2``, ``walk~3`` ...), also used by ``kl-select``.
"""
from __future__ import annotations

import glob
import hashlib
import json
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from occlu.core.errors import InputError

ON_ERROR = ("skip", "stop")
OCCLUSION = ("raytrace", "random", "both")
OCCLUDERS = ("full", "low")  # the mesh the visibility rays are traced against (markers are always on the full one)
LAYOUT_MODES = ("random", "all")
BUILTIN_PREFIX = "builtin:"


@dataclass
class GenerateConfig:
    layouts: list[str]  # rig YAML paths or preset names
    motions: list[str] = field(default_factory=list)  # files / globs; empty = the built-in library
    marker_layout: str = "production56"
    bodies: list[str] = field(default_factory=list)  # bank names/indices to draw from; empty = whole bank
    body_categories: list[str] = field(default_factory=list)
    placement_jitter: float | None = None  # metres; None = the layout's per-marker default; 0 = none
    fps: float | None = None
    #: every take is generated once per factor, played that many times as fast (speed augmentation; 1 = as read)
    speeds: list[float] = field(default_factory=lambda: [1.0])
    window: int | None = None  # frames per sequence (after resampling); None = whole takes
    stride: int | None = None
    seed: int = 0
    backend: str = "numba"
    occlusion: str = "both"
    occluder: str = "low"  # trace against the bank's low-res mesh with the full mesh's feet ("full": the full one;
    #                        docs/generate.md, "Speed")
    layout_mode: str = "random"
    random_heading: bool = True  # rotate each sequence about the up axis by a random angle
    centre: bool = True  # move each sequence's mean root position to the volume centre
    min_cameras: int | None = None  # override the rigs' visibility.min_cameras
    merge_px: float | None = None
    corruption: dict = field(default_factory=dict)  # occlu.corruption.CorruptionConfig fields
    retarget_map: str | None = None
    on_error: str = "skip"
    smpl_model: str | None = None  # a user's SMPL/SMPL-H model file or folder: bodies from it instead of the bank
    smpl_betas_sigma: float = 1.0  # each sequence draws betas ~ N(0, sigma^2) (10 coefficients)
    smpl_gender: str = "neutral"
    #: the physical model (:meth:`occlu.visibility.physical.SimParams.to_dict`, ``--sim-params``); None = the
    #: original centre-ray model without flicker
    sim_params: dict | None = None

    def validate(self) -> None:
        from occlu.visibility import BACKENDS

        if not self.layouts:
            raise InputError(None, "--layout", "at least one camera layout is needed")
        for name, value, allowed in (("--backend", self.backend, tuple(BACKENDS)),
                                     ("--occlusion", self.occlusion, OCCLUSION),
                                     ("--occluder", self.occluder, OCCLUDERS),
                                     ("--layout-mode", self.layout_mode, LAYOUT_MODES),
                                     ("--on-error", self.on_error, ON_ERROR)):
            if value not in allowed:
                raise InputError(None, name, f"must be one of {', '.join(allowed)}, got {value!r}")
        if self.fps is not None and not self.fps > 0:
            raise InputError(None, "--fps", f"must be positive, got {self.fps}")
        if self.window is not None and self.window < 2:
            raise InputError(None, "--window", f"must be at least 2 frames, got {self.window}")
        if not self.speeds:
            raise InputError(None, "--speed", "at least one factor is needed")
        for f in self.speeds:
            if not 0.1 <= f <= 10:
                raise InputError(None, "--speed", f"factors must be between 0.1 and 10, got {f:g}")
        if len({round(f, 9) for f in self.speeds}) != len(self.speeds):
            raise InputError(None, "--speed", "a factor is given twice")
        if self.stride is not None and self.stride < 1:
            raise InputError(None, "--stride", f"must be at least 1, got {self.stride}")
        if self.placement_jitter is not None and self.placement_jitter < 0:
            raise InputError(None, "--placement-jitter", "must not be negative")
        if self.min_cameras is not None and self.min_cameras < 1:
            raise InputError(None, "--min-cameras", "must be at least 1")
        if self.smpl_model is not None and (self.bodies or self.body_categories):
            raise InputError(None, "--smpl-model", "cannot be combined with --body / --body-category (bank bodies)")
        if self.smpl_betas_sigma < 0:
            raise InputError(None, "--smpl-betas-sigma", "must not be negative")
        if self.sim_params is not None:
            from occlu.visibility.physical import SimParams

            SimParams.from_dict(self.sim_params, "--sim-params")

    def to_json(self) -> str:
        d = asdict(self)
        if d["sim_params"] is None:  # the centre-ray model: the same JSON (and part digest) as before issue 14
            del d["sim_params"]
        if d["speeds"] == [1.0]:  # no speed augmentation: the same JSON (and part digest) as before it existed
            del d["speeds"]
        return json.dumps(d, sort_keys=True)

    def digest(self) -> str:
        return hashlib.sha1(self.to_json().encode()).hexdigest()[:10]


@dataclass
class Job:
    source: str  # a file path or "builtin:<name>"
    sequences: list[tuple[str, int, int, str]]  # (sequence id, start, stop, layout name)
    speed: float = 1.0  # the take played this many times as fast (occlu.motion.ops.change_speed)

    def motion(self, motion):
        """``motion`` (the source as read) at this job's speed."""
        from occlu.motion.ops import change_speed

        return change_speed(motion, self.speed)


# --------------------------------------------------------------------------------------------------- sources
def expand_motions(patterns: list[str]) -> list[str]:
    """Files named or matched by globs (sorted, de-duplicated, in argument order); directories are searched for
    motion files. An entry that matches nothing is an error."""
    from occlu.formats import MOTION_SUFFIXES

    out: list[str] = []
    for pat in patterns:
        if pat.startswith(BUILTIN_PREFIX):
            out.append(pat)
            continue
        p = Path(pat)
        if p.is_dir():
            hits = sorted(str(f) for f in p.rglob("*") if f.is_file() and _is_motion(f, MOTION_SUFFIXES))
        elif any(ch in pat for ch in "*?["):
            hits = sorted(f for f in glob.glob(pat, recursive=True) if _is_motion(Path(f), MOTION_SUFFIXES))
        else:
            hits = [pat] if p.exists() else []
        if not hits:
            raise InputError(pat, "--motions", "no motion file found")
        out.extend(h for h in hits if h not in out)
    return out


def _is_motion(p: Path, suffixes) -> bool:
    name = p.name.lower()
    return any(name.endswith(s) for s in suffixes)


def load_source(source: str, fps: float | None):
    """The Motion of a source (a file or ``builtin:<name>``), resampled to ``fps`` when given; InputError for a
    take of fewer than 2 frames. BVH files go through the motion cache (:mod:`occlu.motion.cache`)."""
    from occlu.motion.ops import resample

    def parse():
        if source.startswith(BUILTIN_PREFIX):
            from occlu.motion.builtin import builtin_motion
            m = builtin_motion(source[len(BUILTIN_PREFIX):])
        else:
            from occlu.formats import load_motion
            m = load_motion(source)
        return resample(m, fps) if fps is not None else m

    if source.startswith(BUILTIN_PREFIX):
        motion = parse()
    else:  # parsed BVH takes are kept on disk, keyed by content and fps (occlu.motion.cache)
        from occlu.motion.cache import load_cached
        motion = load_cached(source, fps, parse)
    if motion.num_frames < 2:
        raise InputError(source, "frames", f"only {motion.num_frames} frame(s); need at least 2")
    return motion


def source_stem(source: str) -> str:
    """The name a source's sequences are called by: a built-in motion's name, or the file name without its
    motion suffixes (``walk.bvh.gz`` -> ``walk``, ``01_02.amc`` -> ``01_02``, ``take.npz`` -> ``take``)."""
    from occlu.formats.text import file_stem

    if source.startswith(BUILTIN_PREFIX):
        return source[len(BUILTIN_PREFIX):]
    name = file_stem(source)
    return name[:-4] if name.lower().endswith(".npz") else name


def unique_name(name: str, used: set[str]) -> str:
    """``name``, or the first of ``name~2``, ``name~3`` ... not in ``used`` (two files with the same stem in
    different folders); the result is added to ``used``."""
    out, k = name, 2
    while out in used:
        out = f"{name}~{k}"
        k += 1
    used.add(out)
    return out


# --------------------------------------------------------------------------------------------------- the plan
def sequence_seed(global_seed: int, sequence_id: str) -> int:
    """A 63-bit seed from the global seed and the sequence id only (stable across runs and machines)."""
    ss = np.random.SeedSequence([int(global_seed) & 0xFFFFFFFF, zlib.crc32(sequence_id.encode("utf-8"))])
    return int(ss.generate_state(2, np.uint64)[0] >> np.uint64(1))


def plan_jobs(config: GenerateConfig, sources: list[str], frame_counts: dict[str, int],
              layout_names: list[str]) -> list[Job]:
    """Sequence ids are ``<stem>[%x<speed>][#k][@layout]`` (``%x0.8``: the take at 0.8 times its speed, only for a
    factor other than 1); with ``layout_mode='random'`` a sequence's layout is drawn from a generator seeded by the
    sequence id, so the plan itself is deterministic. ``frame_counts``: each source's frames as read (after
    ``fps``)."""
    from occlu.motion.ops import speed_frame_count, windows

    jobs, used = [], set()
    for src in sources:
        stem = unique_name(source_stem(src), used)
        for speed in config.speeds:
            base = stem if abs(speed - 1.0) < 1e-12 else f"{stem}%x{speed:g}"
            wins = windows(speed_frame_count(frame_counts[src], speed), config.window, config.stride)
            seqs = []
            for w, (a, b) in enumerate(wins):
                sid = base if len(wins) == 1 else f"{base}#{w}"
                if config.layout_mode == "all":
                    seqs += [(f"{sid}@{lay}", a, b, lay) for lay in layout_names]
                else:
                    rng = np.random.default_rng(sequence_seed(config.seed, "layout:" + sid))
                    seqs.append((sid, a, b, layout_names[int(rng.integers(len(layout_names)))]))
            jobs.append(Job(src, seqs, float(speed)))
    return jobs
