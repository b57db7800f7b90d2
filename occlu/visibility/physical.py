"""The physical model of what a camera sees of a marker (issue 14), and the one YAML that holds all its parameters.

Two parts, kept apart because they are different things:

* :class:`MarkerModel` -- geometry, handed to a visibility backend (both backends read the same fields):

  - the marker is a sphere of ``radius`` (default: half the rig's ``marker_diameter``, 7 mm): ``rays`` rays go to
    the camera from points of the sphere's camera-facing side -- the centre of its disc and ``rays - 1`` points on a
    ring at ``ring`` x radius -- and the camera sees the marker when at least ``min_fraction`` of them get through
    (``rays = 1`` is one ray, from the centre);
  - the base and the skin hide the back of the sphere: a camera whose direction makes more than
    ``max_normal_angle_deg`` with the skin normal at the marker does not see it (180 = off);
  - the floor (the plane ``z = floor_height``, Z-up) blocks a ray that starts below it (markers on the feet pressed
    into the ground); rig obstacles are occluders in every model.

  With ``rays = 1``, no angle limit and no floor the model is the one ray of the original tracer, start offset
  included (:attr:`MarkerModel.is_centre_ray`), and the backends run their original kernels.

* flicker -- short tracking drop-outs, a per-marker random process on top of the geometry
  (:func:`occlu.corruption.flicker_mask`); its parameters are in :class:`FlickerModel`.

:class:`SimParams` is both plus the image-space settings (``merge_px``, ``min_marker_px``) and optionally the rig
family, read from / written to one YAML (``cmu-occlu generate --sim-params``, ``cmu-occlu calibrate``)::

    version: 1
    marker: {radius: 0.007, rays: 1, ring: 0.7, min_fraction: 0.6, max_normal_angle_deg: 100}
    floor: {enabled: true, height: 0.0}
    image: {merge_px: 4.0, min_marker_px: null}
    flicker: {rate: 0.278, median_s: 0.0036, sigma: 0.49, max_s: 0.25, marginal_boost: 2.8}
    layouts: [rig4, rig6]          # optional: the rig family the parameters were fitted with

A bad file gives one :class:`~occlu.core.errors.InputError` naming the file and the field.
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from occlu.core.errors import InputError

SIM_PARAMS_VERSION = 1
SIM_PARAMS_KIND = "cmu-occlu sim-params"
#: how far past the sphere's surface a sample ray starts (metres): not on the surface itself
SURFACE_EPS = 1e-4


# --------------------------------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class MarkerModel:
    """What decides whether one camera sees one marker (module docstring)."""

    radius: float | None = None  # metres; None = rig.marker_diameter / 2
    rays: int = 1  # rays per camera-marker pair: the disc centre + rays-1 on a ring
    ring: float = 0.7  # ring radius as a fraction of the sphere radius
    min_fraction: float = 0.5  # share of the rays that must reach the camera
    max_normal_angle_deg: float = 180.0  # 180 = no limit
    floor: bool = False
    floor_height: float = 0.0

    @property
    def is_centre_ray(self) -> bool:
        """True for the original model (one ray from 2 mm off the centre, no angle limit, no floor)."""
        return self.rays == 1 and self.max_normal_angle_deg >= 180.0 and not self.floor

    @property
    def needs_normals(self) -> bool:
        return self.max_normal_angle_deg < 180.0 or self.rays > 1

    @property
    def need(self) -> int:
        """Rays that must get through (at least 1)."""
        return max(1, min(self.rays, int(math.ceil(self.min_fraction * self.rays - 1e-9))))

    @property
    def cos_max(self) -> float:
        return -2.0 if self.max_normal_angle_deg >= 180.0 else math.cos(math.radians(self.max_normal_angle_deg))

    def sphere_radius(self, rig) -> float:
        return float(self.radius) if self.radius is not None else 0.5 * float(rig.marker_diameter)

    def disc_samples(self) -> np.ndarray:
        """(rays, 2) points of the unit disc: the centre first, then the ring (angle 0 = towards the skin)."""
        k = self.rays - 1
        out = np.zeros((self.rays, 2))
        if k > 0:
            a = 2.0 * np.pi * np.arange(k) / k + np.pi  # the first ring point is on the skin's side
            out[1:, 0] = self.ring * np.cos(a)
            out[1:, 1] = self.ring * np.sin(a)
        return out


# --------------------------------------------------------------------------------------------------- flicker
@dataclass(frozen=True)
class FlickerModel:
    """Short drop-outs of a tracked marker (:func:`occlu.corruption.flicker_mask`): drop-outs start at
    ``rate`` per marker per second of being seen (times ``marginal_boost`` in frames where the marker is seen by
    exactly the minimum number of cameras), last a log-normal time (median ``median_s``, log-sd ``sigma``)
    rounded to whole frames (at least one) and cut at ``max_s``. ``rate = 0`` turns it off."""

    rate: float = 0.0
    median_s: float = 0.0125
    sigma: float = 0.9
    max_s: float = 0.25
    marginal_boost: float = 1.0

    @property
    def enabled(self) -> bool:
        return self.rate > 0


# --------------------------------------------------------------------------------------------------- all of it
@dataclass(frozen=True)
class SimParams:
    marker: MarkerModel = field(default_factory=MarkerModel)
    flicker: FlickerModel = field(default_factory=FlickerModel)
    merge_px: float | None = None  # 2D blob merge distance (pixels), None = off
    min_marker_px: float | None = None  # overrides every camera's min_marker_px; None = the rig's
    layouts: tuple = ()  # the rig family (names or paths) the parameters go with; empty = none

    # ------------------------------------------------------------------ presets
    @classmethod
    def centre_ray(cls) -> "SimParams":
        """The model before issue 14: one centre ray, no angle limit, no floor, no flicker."""
        return cls()

    @classmethod
    def physical(cls) -> "SimParams":
        """The physical model with its measured defaults (docs/visibility.md, "Physical model")."""
        return cls(marker=MarkerModel(**DEFAULT_MARKER), flicker=FlickerModel(**DEFAULT_FLICKER),
                   merge_px=DEFAULT_MERGE_PX)

    # ------------------------------------------------------------------ dict / YAML
    def to_dict(self) -> dict:
        return {"version": SIM_PARAMS_VERSION,
                "marker": {k: v for k, v in asdict(self.marker).items() if k not in ("floor", "floor_height")},
                "floor": {"enabled": bool(self.marker.floor), "height": float(self.marker.floor_height)},
                "image": {"merge_px": self.merge_px, "min_marker_px": self.min_marker_px},
                "flicker": asdict(self.flicker),
                "layouts": list(self.layouts)}

    @classmethod
    def from_dict(cls, data: Any, path: str | os.PathLike | None = None) -> "SimParams":
        """Validate a mapping (the YAML's top level). Unknown sections or fields are errors; missing ones take
        the defaults of :meth:`centre_ray`."""
        if not isinstance(data, dict):
            raise InputError(path, None, f"expected a mapping at the top level, got {type(data).__name__}")
        known = {"version", "kind", "marker", "floor", "image", "flicker", "layouts", "provenance", "fit"}
        for k in data:
            if k not in known:
                raise InputError(path, str(k), f"unknown section (known: {', '.join(sorted(known))})")
        if "version" in data and data["version"] != SIM_PARAMS_VERSION:
            raise InputError(path, "version", f"must be {SIM_PARAMS_VERSION}, got {data['version']!r}")

        def section(name: str) -> dict:
            s = data.get(name) or {}
            if not isinstance(s, dict):
                raise InputError(path, name, f"expected a mapping, got {type(s).__name__}")
            return s

        def num(sec: dict, name: str, key: str, default, lo=None, hi=None, none_ok=False, integer=False,
                lo_open=False):
            where = f"{name}.{key}"
            v = sec.get(key, default)
            if v is None:
                if none_ok:
                    return None
                raise InputError(path, where, "must be a number, got null")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(path, where, f"must be a finite number, got {v!r}")
            if integer and (not isinstance(v, int) and not float(v).is_integer()):
                raise InputError(path, where, f"must be an integer, got {v!r}")
            if lo is not None and (v <= lo if lo_open else v < lo):
                raise InputError(path, where, f"must be {'>' if lo_open else '>='} {lo}, got {v}")
            if hi is not None and v > hi:
                raise InputError(path, where, f"must be <= {hi}, got {v}")
            return int(v) if integer else float(v)

        def check_keys(sec: dict, name: str, allowed):
            for k in sec:
                if k not in allowed:
                    raise InputError(path, f"{name}.{k}", f"unknown field (known: {', '.join(allowed)})")

        d = MarkerModel()
        m = section("marker")
        check_keys(m, "marker", ("radius", "rays", "ring", "min_fraction", "max_normal_angle_deg"))
        fl = section("floor")
        check_keys(fl, "floor", ("enabled", "height"))
        enabled = fl.get("enabled", d.floor)
        if not isinstance(enabled, bool):
            raise InputError(path, "floor.enabled", f"must be true or false, got {enabled!r}")
        marker = MarkerModel(
            radius=num(m, "marker", "radius", d.radius, lo=0.0, hi=0.05, none_ok=True, lo_open=True),
            rays=num(m, "marker", "rays", d.rays, lo=1, hi=64, integer=True),
            ring=num(m, "marker", "ring", d.ring, lo=0.0, hi=1.0),
            min_fraction=num(m, "marker", "min_fraction", d.min_fraction, lo=0.0, hi=1.0),
            max_normal_angle_deg=num(m, "marker", "max_normal_angle_deg", d.max_normal_angle_deg, lo=0.0, hi=180.0,
                                     lo_open=True),
            floor=enabled, floor_height=num(fl, "floor", "height", d.floor_height, lo=-10.0, hi=10.0))
        f0 = FlickerModel()
        f = section("flicker")
        check_keys(f, "flicker", tuple(x.name for x in fields(FlickerModel)))
        flicker = FlickerModel(
            rate=num(f, "flicker", "rate", f0.rate, lo=0.0, hi=100.0),
            median_s=num(f, "flicker", "median_s", f0.median_s, lo=0.0, hi=10.0, lo_open=True),
            sigma=num(f, "flicker", "sigma", f0.sigma, lo=0.0, hi=5.0),
            max_s=num(f, "flicker", "max_s", f0.max_s, lo=0.0, hi=60.0, lo_open=True),
            marginal_boost=num(f, "flicker", "marginal_boost", f0.marginal_boost, lo=0.0, hi=1000.0))
        im = section("image")
        check_keys(im, "image", ("merge_px", "min_marker_px"))
        merge = num(im, "image", "merge_px", None, lo=0.0, hi=1000.0, none_ok=True)
        min_px = num(im, "image", "min_marker_px", None, lo=0.0, hi=1000.0, none_ok=True)
        lay = data.get("layouts") or []
        if isinstance(lay, str):
            lay = [lay]
        if not isinstance(lay, list) or not all(isinstance(x, str) and x for x in lay):
            raise InputError(path, "layouts", "must be a list of rig names or paths")
        return cls(marker=marker, flicker=flicker, merge_px=merge or None, min_marker_px=min_px, layouts=tuple(lay))

    def with_marker(self, **kw) -> "SimParams":
        return replace(self, marker=replace(self.marker, **kw))

    def with_flicker(self, **kw) -> "SimParams":
        return replace(self, flicker=replace(self.flicker, **kw))


def load_sim_params(spec: str | os.PathLike) -> SimParams:
    """``physical`` (the measured defaults), ``centre-ray`` (the original model) or a YAML file."""
    import yaml

    text = os.fspath(spec)
    if text == "physical":
        return SimParams.physical()
    if text in ("centre-ray", "center-ray"):
        return SimParams.centre_ray()
    p = Path(text)
    if not p.is_file():
        raise InputError(p, "--sim-params", "file not found (or give 'physical' / 'centre-ray')")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, yaml.YAMLError) as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(p, None, f"not valid YAML{where}") from None
    return SimParams.from_dict(data, p)


def save_sim_params(params: SimParams, path: str | os.PathLike, extra: dict | None = None,
                    header: str = "") -> Path:
    """Write ``params`` (plus ``extra`` top-level sections such as ``fit`` / ``provenance``) atomically."""
    import yaml

    from occlu.core.atomic import atomic_write

    d = params.to_dict()
    d.update(extra or {})
    text = (header if header.endswith("\n") or not header else header + "\n") + yaml.safe_dump(d, sort_keys=False)
    with atomic_write(path) as fh:
        fh.write(text)
    return Path(path)


# --------------------------------------------------------------------------------------------------- fitting
def fit_flicker(references: list[dict], max_s: float = 0.25) -> FlickerModel:
    """A :class:`FlickerModel` from real captures' statistics (``cmu-occlu stats`` dicts): the interior gaps up to
    ``max_s`` are taken as drop-outs; their rate per marker-second and a log-normal fitted to their histogram
    (log-bin centres, moments of the log). A starting point: part of the short gaps is geometric, so
    ``cmu-occlu calibrate`` refines rate and shape against the KL."""
    logs, weights, starts, seconds = [], [], 0.0, 0.0
    for ref in references:
        e = np.asarray(ref["gap_duration"]["bin_edges"], np.float64)
        c = np.asarray(ref["gap_duration"]["interior"]["counts"], np.float64)
        fps = max([float(i.get("fps", 0)) for i in ref.get("inputs", [])] or [120.0])
        centre = np.sqrt(e[:-1] * e[1:])
        # the log-bin centre of a bin that holds only whole-frame durations: the frames in it
        frames = np.maximum(1.0, np.round(centre * fps))
        keep = (e[1:] <= max_s * 1.0001) & (c > 0)
        logs.append(np.log(frames[keep] / fps))
        weights.append(c[keep])
        starts += float(c[keep].sum())
        samples = float(ref["totals"]["marker_samples"])
        seen = samples * (1.0 - float(ref["totals"]["missing_frac"]))
        seconds += seen / fps
    lg, w = np.concatenate(logs), np.concatenate(weights)
    if w.sum() == 0 or seconds == 0:
        return FlickerModel()
    mu = float((lg * w).sum() / w.sum())
    sd = float(np.sqrt(max(0.0, ((lg - mu) ** 2 * w).sum() / w.sum())))
    return FlickerModel(rate=round(starts / seconds, 4), median_s=round(math.exp(mu), 5), sigma=round(sd, 3),
                        max_s=max_s)


#: the physical model's defaults, measured: the best of ``cmu-occlu calibrate`` fitted on the six shipped references
#: (docs/visibility.md, "Physical model"). One ray: the sphere's several rays scored no better on the KL (best
#: 3-ray candidate 2.027 against 2.007) and cost 1.5-2x the tracing; the option stays (``marker.rays``).
DEFAULT_MARKER = dict(radius=None, rays=1, ring=0.7, min_fraction=0.6, max_normal_angle_deg=100.0, floor=True,
                      floor_height=0.0)
DEFAULT_FLICKER = dict(rate=0.278, median_s=0.0036, sigma=0.49, max_s=0.25, marginal_boost=2.8)
DEFAULT_MERGE_PX = 4.0

__all__ = ["MarkerModel", "FlickerModel", "SimParams", "load_sim_params", "save_sim_params", "fit_flicker",
           "DEFAULT_MARKER", "DEFAULT_FLICKER"]
