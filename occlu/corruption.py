"""Classic random marker corruption, composable with the ray-traced occlusion.

Every function takes marker positions ``(T, M, 3)`` (metres, NaN where a marker is already missing, e.g. not
reconstructable by the camera rig) and a boolean ``visible`` mask ``(T, M)``, and returns *new* arrays; the inputs
are never modified. Every random draw comes from the ``numpy.random.Generator`` passed in, so the same seed gives
the same corruption.

Pieces (docs/generate.md, corruption):

* :func:`random_occlusion_and_shift` -- Holden 2018 as re-implemented by MoCap-Solver: per frame draw
  ``a_o ~ N(0, s_o)`` and ``a_s ~ N(0, s_s)``, take ``p = min(|a|, 2 s)``; every marker of that frame is occluded with
  probability ``p_o`` or, if still visible, shifted by ``v ~ U(-beta, beta)^3`` with probability ``p_s``.
* :func:`long_gaps` -- LocalMoCap-style long gaps: gap starts form a Bernoulli process per marker and frame with
  ``gap_rate`` starts per marker per second; each gap's length (frames) is drawn from an exponential distribution
  with mean ``gap_mean_frames`` and clipped to ``[gap_min_frames, gap_max_frames]`` (default ``[1, 200]``).
* :func:`flicker_mask` -- short tracking drop-outs of the physical model (issue 14,
  :class:`occlu.visibility.physical.FlickerModel`): a per-marker process on top of the ray-traced visibility.
* :func:`jitter` -- isotropic Gaussian noise (sigma in metres) on every visible marker.
* :func:`corrupt` -- all of the above in that order, driven by a :class:`CorruptionConfig`.

Exempt markers (by name or index; MoCap-Solver kept its 8 waist reference markers clean) are never randomly occluded,
gapped or shifted; ray-traced occlusion and sensor jitter still apply to them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Iterable, Sequence

import numpy as np

from occlu.core.errors import InputError
from occlu.core.marker_names import REFERENCE_MARKERS  # the usual choice for ``exempt``
from occlu.core.units import DEFAULT_FPS


@dataclass(frozen=True)
class CorruptionConfig:
    """Parameters of the random corruption. Zero disables a piece (``occlusion_sigma=0`` -> no random occlusion)."""

    occlusion_sigma: float = 0.1  # s_o of Holden's per-frame occlusion probability
    shift_sigma: float = 0.1  # s_s of the per-frame shift probability
    shift_max: float = 0.3  # beta, metres: shift offsets are U(-beta, beta) per axis
    gap_rate: float = 0.0  # long gaps started per marker per second (0 = off)
    gap_mean_frames: float = 60.0  # mean of the exponential gap length, frames
    gap_min_frames: int = 1
    gap_max_frames: int = 200
    jitter_sigma: float = 0.0  # metres, Gaussian noise on visible markers (0 = off)
    exempt: tuple = field(default_factory=tuple)  # marker names or indices never randomly occluded/shifted

    def __post_init__(self) -> None:
        object.__setattr__(self, "exempt", tuple(self.exempt))
        self.validate()

    def validate(self, path: str | None = None) -> None:
        """Raise :class:`InputError` naming the field for impossible values."""
        prefix = "corruption."

        def bad(name: str, msg: str) -> None:
            raise InputError(path, prefix + name, msg)

        for name in ("occlusion_sigma", "shift_sigma", "shift_max", "gap_rate", "gap_mean_frames", "jitter_sigma"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                bad(name, f"must be a finite number, got {v!r}")
            if v < 0:
                bad(name, f"must be >= 0, got {v}")
        # p = min(|a|, 2 sigma) is a probability: 2 sigma above 1 cannot be meant.
        for name in ("occlusion_sigma", "shift_sigma"):
            if 2 * getattr(self, name) > 1:
                bad(name, f"2*sigma is the largest per-frame probability and must be <= 1, got sigma={getattr(self, name)}")
        for name in ("gap_min_frames", "gap_max_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                bad(name, f"must be an integer >= 1, got {v!r}")
        if self.gap_max_frames < self.gap_min_frames:
            bad("gap_max_frames", f"must be >= gap_min_frames ({self.gap_min_frames}), got {self.gap_max_frames}")
        for e in self.exempt:
            if isinstance(e, bool) or not isinstance(e, (str, int, np.integer)):
                bad("exempt", f"entries are marker names or indices, got {e!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None, path: str | None = None) -> "CorruptionConfig":
        """Build from a config mapping (e.g. the ``corruption:`` section of a YAML file); unknown keys are errors."""
        data = dict(data or {})
        known = {f.name for f in fields(cls)}
        for k in data:
            if k not in known:
                raise InputError(path, f"corruption.{k}", f"unknown field (known: {', '.join(sorted(known))})")
        if "exempt" in data:
            ex = data["exempt"]
            if ex is None:
                data["exempt"] = ()
            elif isinstance(ex, str):
                data["exempt"] = (ex,)
            elif not isinstance(ex, (list, tuple)):
                raise InputError(path, "corruption.exempt", f"must be a list of marker names or indices, got {ex!r}")
        try:
            return cls(**data)
        except InputError as err:
            raise InputError(path, err.field, err.message) from None

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["exempt"] = list(self.exempt)
        return d


@dataclass
class CorruptionResult:
    observed: np.ndarray  # (T, M, 3) float, NaN where not visible
    visible: np.ndarray  # (T, M) bool
    shifted: np.ndarray  # (T, M) bool, True only where visible and displaced by a random shift


def exempt_mask(exempt: Iterable[str | int], num_markers: int, marker_names: Sequence[str] | None = None,
                path: str | None = None) -> np.ndarray:
    """(M,) bool mask of the exempt markers. Unknown names / out-of-range indices raise :class:`InputError`."""
    mask = np.zeros(num_markers, dtype=bool)
    names = None if marker_names is None else list(marker_names)
    for e in exempt:
        if isinstance(e, str):
            if names is None:
                raise InputError(path, "corruption.exempt", f"marker {e!r} given by name but no marker names known")
            if e not in names:
                raise InputError(path, "corruption.exempt", f"unknown marker {e!r}")
            mask[names.index(e)] = True
        else:
            i = int(e)
            if not -num_markers <= i < num_markers:
                raise InputError(path, "corruption.exempt", f"marker index {i} out of range for {num_markers} markers")
            mask[i] = True
    return mask


def _prepare(markers: np.ndarray, visible: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    markers = np.asarray(markers)
    if markers.ndim != 3 or markers.shape[2] != 3:
        raise ValueError(f"markers must be (T, M, 3), got {markers.shape}")
    if visible is None:
        visible = ~np.isnan(markers).any(axis=2)
    else:
        visible = np.asarray(visible, dtype=bool)
        if visible.shape != markers.shape[:2]:
            raise ValueError(f"visible must be {markers.shape[:2]}, got {visible.shape}")
        visible = visible & ~np.isnan(markers).any(axis=2)
    return markers, visible.copy()


def _holden_probability(rng: np.random.Generator, sigma: float, t: int) -> np.ndarray:
    if sigma <= 0:
        return np.zeros(t)
    return np.minimum(np.abs(rng.normal(0.0, sigma, size=t)), 2.0 * sigma)


def random_occlusion_and_shift(markers: np.ndarray, rng: np.random.Generator, *, visible: np.ndarray | None = None,
                               occlusion_sigma: float = 0.1, shift_sigma: float = 0.1, shift_max: float = 0.3,
                               exempt: np.ndarray | None = None) -> CorruptionResult:
    """Holden-style per-frame random occlusion and shifts. ``exempt`` is an (M,) bool mask."""
    markers, vis = _prepare(markers, visible)
    t, m = vis.shape
    p_occ = _holden_probability(rng, occlusion_sigma, t)
    p_shift = _holden_probability(rng, shift_sigma, t)
    u_occ = rng.random((t, m))
    u_shift = rng.random((t, m))
    offsets = rng.uniform(-shift_max, shift_max, size=(t, m, 3))
    corruptible = np.ones(m, dtype=bool) if exempt is None else ~np.asarray(exempt, dtype=bool)
    occluded = (u_occ < p_occ[:, None]) & corruptible[None] & vis
    vis &= ~occluded
    shifted = (u_shift < p_shift[:, None]) & corruptible[None] & vis
    observed = np.where(vis[..., None], markers, np.nan).astype(markers.dtype if markers.dtype.kind == "f" else float)
    observed[shifted] += offsets[shifted].astype(observed.dtype)
    return CorruptionResult(observed, vis, shifted)


def gap_mask(shape: tuple[int, int], rng: np.random.Generator, *, fps: float, gap_rate: float,
             gap_mean_frames: float = 60.0, gap_min_frames: int = 1, gap_max_frames: int = 200,
             exempt: np.ndarray | None = None) -> np.ndarray:
    """(T, M) bool: True inside a random long gap."""
    t, m = shape
    if gap_rate <= 0 or t == 0:
        return np.zeros((t, m), dtype=bool)
    p_start = min(1.0, gap_rate / fps)
    starts = rng.random((t, m)) < p_start
    lengths = rng.exponential(gap_mean_frames, size=(t, m)) if gap_mean_frames > 0 else np.zeros((t, m))
    lengths = np.clip(np.rint(lengths), gap_min_frames, gap_max_frames).astype(np.int64)
    if exempt is not None:
        starts &= ~np.asarray(exempt, dtype=bool)[None]
    ti, mi = np.nonzero(starts)
    # +1 at the first frame of each gap, -1 one past its end; a running sum > 0 marks frames inside any gap.
    delta = np.zeros((t + 1, m), dtype=np.int64)
    np.add.at(delta, (ti, mi), 1)
    np.add.at(delta, (np.minimum(ti + lengths[ti, mi], t), mi), -1)
    return np.cumsum(delta[:t], axis=0) > 0


def flicker_mask(seen: np.ndarray, rng: np.random.Generator, *, fps: float, rate: float, median_s: float,
                 sigma: float, max_s: float, counts: np.ndarray | None = None, min_cameras: int = 2,
                 marginal_boost: float = 1.0) -> np.ndarray:
    """(T, M) bool: True inside a short tracking drop-out.

    Every marker is its own process: in a frame where it is ``seen`` a drop-out starts with probability
    ``rate / fps`` (per marker per second of being seen), times ``marginal_boost`` where ``counts`` says exactly
    ``min_cameras`` cameras see it (one lost blob is enough to lose the marker then); it lasts
    ``max(1, round(d * fps))`` frames, ``d`` log-normal with median ``median_s`` and log-sd ``sigma``, at most
    ``max_s`` seconds. Always two draws of shape (T, M) from ``rng`` (uniforms, then normals), so the generator
    moves the same way whatever the inputs."""
    seen = np.asarray(seen, dtype=bool)
    t, m = seen.shape
    u = rng.random((t, m))
    z = rng.standard_normal((t, m))
    if rate <= 0 or t == 0:
        return np.zeros((t, m), dtype=bool)
    p = np.full((t, m), min(1.0, rate / fps))
    if counts is not None and marginal_boost != 1.0:
        p = np.where(np.asarray(counts) == min_cameras, np.minimum(1.0, p * marginal_boost), p)
    starts = seen & (u < p)
    ti, mi = np.nonzero(starts)
    dur = median_s * np.exp(sigma * z[ti, mi])
    lengths = np.clip(np.rint(np.minimum(dur, max_s) * fps), 1, max(1, int(round(max_s * fps)))).astype(np.int64)
    delta = np.zeros((t + 1, m), dtype=np.int64)
    np.add.at(delta, (ti, mi), 1)
    np.add.at(delta, (np.minimum(ti + lengths, t), mi), -1)
    return np.cumsum(delta[:t], axis=0) > 0


def long_gaps(markers: np.ndarray, rng: np.random.Generator, *, visible: np.ndarray | None = None, fps: float,
              gap_rate: float, gap_mean_frames: float = 60.0, gap_min_frames: int = 1, gap_max_frames: int = 200,
              exempt: np.ndarray | None = None) -> CorruptionResult:
    markers, vis = _prepare(markers, visible)
    vis &= ~gap_mask(vis.shape, rng, fps=fps, gap_rate=gap_rate, gap_mean_frames=gap_mean_frames,
                     gap_min_frames=gap_min_frames, gap_max_frames=gap_max_frames, exempt=exempt)
    observed = np.where(vis[..., None], markers, np.nan)
    return CorruptionResult(observed, vis, np.zeros_like(vis))


def jitter(markers: np.ndarray, rng: np.random.Generator, sigma: float, *,
           visible: np.ndarray | None = None) -> CorruptionResult:
    markers, vis = _prepare(markers, visible)
    noise = rng.normal(0.0, sigma, size=markers.shape) if sigma > 0 else 0.0
    observed = np.where(vis[..., None], markers + noise, np.nan)
    return CorruptionResult(observed, vis, np.zeros_like(vis))


def corrupt(markers: np.ndarray, rng: np.random.Generator, config: CorruptionConfig | None = None, *,
            visible: np.ndarray | None = None, fps: float = DEFAULT_FPS, marker_names: Sequence[str] | None = None,
            shifted: np.ndarray | None = None) -> CorruptionResult:
    """Apply the whole random corruption of ``config`` on top of ``visible`` (e.g. the ray-traced mask).

    Order: Holden occlusion + shifts, long gaps, jitter. ``shifted`` (optional, (T, M) bool) carries shifts made
    earlier (e.g. triangulation errors); a marker that becomes invisible is never reported as shifted.
    Returns the observed positions (float32 if the input is float32, else float64), visible and shifted masks.
    """
    config = config or CorruptionConfig()
    markers, vis = _prepare(markers, visible)
    t, m = vis.shape
    ex = exempt_mask(config.exempt, m, marker_names)
    res = random_occlusion_and_shift(markers, rng, visible=vis, occlusion_sigma=config.occlusion_sigma,
                                     shift_sigma=config.shift_sigma, shift_max=config.shift_max, exempt=ex)
    shift = res.shifted if shifted is None else (res.shifted | np.asarray(shifted, dtype=bool))
    vis = res.visible
    if config.gap_rate > 0:
        vis = vis & ~gap_mask((t, m), rng, fps=fps, gap_rate=config.gap_rate,
                              gap_mean_frames=config.gap_mean_frames, gap_min_frames=config.gap_min_frames,
                              gap_max_frames=config.gap_max_frames, exempt=ex)
    observed = res.observed
    if config.jitter_sigma > 0:
        observed = observed + rng.normal(0.0, config.jitter_sigma, size=observed.shape).astype(observed.dtype)
    observed = np.where(vis[..., None], observed, np.nan).astype(observed.dtype)
    return CorruptionResult(observed, vis, shift & vis)
