"""Ring rigs and randomised candidate rigs for layout search (written as rig YAML, look_at form).

``ring_rig`` builds the regular presets of camera_layouts/; ``sample_rig``/``write_candidate_rigs`` draw
N random rigs (camera count, ring radius, heights, tilt via the look-at height, azimuth jitter, FOV) from a
seeded numpy Generator, so the same seed writes the same files.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from occlu.cameras.rig import rig_from_dict, save_rig_dict


def _r(x, nd=4):
    return [round(float(v), nd) for v in np.ravel(x)]


def ring_rig(n: int, radius: float = 4.0, heights=(2.2, 2.9), target=(0.0, 0.0, 1.0), hfov_deg: float = 70.0,
             resolution=(2048, 1536), azimuth0_deg: float = 0.0, near: float = 0.3, far: float = 12.0,
             min_marker_px: float = 2.0, min_cameras: int = 2, marker_diameter: float = 0.014,
             obstacles: list | None = None) -> dict:
    """A rig dict: ``n`` cameras evenly on a circle of ``radius`` around the origin, heights alternating over
    ``heights``, all looking at ``target``."""
    cams = []
    heights = list(np.atleast_1d(heights))
    for i in range(n):
        a = np.radians(azimuth0_deg) + 2 * np.pi * i / n
        h = heights[i % len(heights)]
        cams.append(_camera(f"cam{i + 1:02d}", [radius * np.cos(a), radius * np.sin(a), h], target, hfov_deg,
                            resolution, near, far, min_marker_px))
    return _rig(cams, min_cameras, marker_diameter, obstacles)


def _camera(name, pos, target, hfov, resolution, near, far, min_px):
    return {"name": name, "position": _r(pos), "look_at": _r(target), "up": [0, 0, 1],
            "resolution": [int(resolution[0]), int(resolution[1])], "fov_deg": {"horizontal": round(float(hfov), 3)},
            "range": {"near": float(near), "far": float(far)}, "min_marker_px": float(min_px)}


def _rig(cams, min_cameras, marker_diameter, obstacles):
    return {"version": 1, "units": "m", "up_axis": "Z",
            "visibility": {"min_cameras": int(min_cameras), "marker_diameter": float(marker_diameter)},
            "cameras": cams, "obstacles": list(obstacles or [])}


@dataclass
class RigRanges:
    """Ranges the candidate rigs are drawn from (inclusive)."""
    count: tuple[int, int] = (6, 16)
    radius: tuple[float, float] = (3.0, 5.0)  # m, ring radius
    height: tuple[float, float] = (1.8, 3.2)  # m, per camera
    target_height: tuple[float, float] = (0.6, 1.4)  # m, look-at height (sets the tilt)
    target_jitter: float = 0.5  # m, horizontal offset of each camera's look-at point
    azimuth_jitter_deg: float = 10.0  # deviation from even spacing
    hfov_deg: tuple[float, float] = (50.0, 80.0)
    resolution: tuple[int, int] = (2048, 1536)

    def validate(self) -> None:
        for name in ("count", "radius", "height", "target_height", "hfov_deg"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: low end {lo} is above high end {hi}")
        if self.count[0] < 1 or self.radius[0] <= 0 or not (0 < self.hfov_deg[0] and self.hfov_deg[1] < 180):
            raise ValueError("count >= 1, radius > 0 and 0 < hfov < 180 are required")


def sample_rig(rng: np.random.Generator, ranges: RigRanges = RigRanges()) -> dict:
    """One random ring-like rig (a rig dict) drawn from ``rng``."""
    ranges.validate()
    n = int(rng.integers(ranges.count[0], ranges.count[1] + 1))
    radius = rng.uniform(*ranges.radius)
    hfov = rng.uniform(*ranges.hfov_deg)
    a0 = rng.uniform(0, 2 * np.pi)
    cams = []
    for i in range(n):
        a = a0 + 2 * np.pi * i / n + np.radians(rng.uniform(-1, 1) * ranges.azimuth_jitter_deg)
        r = radius * rng.uniform(0.9, 1.1)
        pos = [r * np.cos(a), r * np.sin(a), rng.uniform(*ranges.height)]
        tgt = np.array([*rng.uniform(-1, 1, 2) * ranges.target_jitter, rng.uniform(*ranges.target_height)])
        cams.append(_camera(f"cam{i + 1:02d}", pos, tgt, hfov, ranges.resolution, 0.3, 15.0, 2.0))
    return _rig(cams, 2, 0.014, [])


def write_candidate_rigs(out_dir: str | os.PathLike, n: int, rng: np.random.Generator,
                         ranges: RigRanges = RigRanges(), prefix: str = "candidate") -> list[Path]:
    """Write ``n`` random rigs as ``<out_dir>/<prefix>_NNN.yaml``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        d = sample_rig(rng, ranges)
        rig_from_dict(d, f"{prefix}_{i:03d}")  # validate before writing
        p = out / f"{prefix}_{i:03d}.yaml"
        save_rig_dict(d, p, header=f"random candidate rig {i} ({len(d['cameras'])} cameras)")
        paths.append(p)
    return paths


def write_presets(out_dir: str | os.PathLike) -> list[Path]:
    """(Re)write the packaged presets of camera_layouts/ (a 6 x 6 m volume centred on the origin)."""
    out = Path(out_dir)
    specs = {}
    for n in (4, 6, 8, 12, 16):
        specs[f"rig{n}"] = (ring_rig(n, azimuth0_deg=45.0 if n == 4 else 0.0),
                            f"{n} cameras on a 4 m ring at 2.2/2.9 m, looking at (0, 0, 1); 6 x 6 m volume")
    specs["floor8"] = (ring_rig(8, radius=3.5, heights=(0.35, 0.5), target=(0.0, 0.0, 0.9), azimuth0_deg=22.5),
                       "8 low cameras (0.35/0.5 m) on a 3.5 m ring tilted up at (0, 0, 0.9)")
    table = {"type": "box", "center": [1.0, 0.6, 0.375], "size": [1.2, 0.8, 0.75]}
    specs["rig8_table"] = (ring_rig(8, obstacles=[table]),
                           "rig8 with a 1.2 x 0.8 x 0.75 m table (solid box) beside the centre as an obstacle")
    paths = []
    for name, (d, header) in specs.items():
        p = out / f"{name}.yaml"
        save_rig_dict(d, p, header=header + "\n(written by occlu.analysis.rig_sampling.write_presets)")
        paths.append(p)
    return paths
