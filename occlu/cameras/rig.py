"""Camera rigs: the Camera / Obstacle / Rig model, rig YAML loading and validation, projection.

Camera frame is OpenCV's: x right, y down, z forward. A world point ``X`` maps to camera coordinates
``x_cam = R @ X + t`` (``R`` world->camera). Intrinsics are pinhole ``fx, fy, cx, cy`` in pixels with
optional OpenCV distortion ``(k1, k2, p1, p2[, k3])`` (used by :meth:`Camera.project`; the visibility test
uses the undistorted pinhole, which is what decides whether a marker is in view to well under a pixel for
the small distortions of mocap lenses).

Rig YAML (``version: 1``; see docs/visibility.md)::

    version: 1
    units: m
    up_axis: Z
    visibility: {min_cameras: 2, marker_diameter: 0.014}
    cameras:
      - name: cam01
        position: [4.0, 0.0, 2.5]
        look_at: [0, 0, 1.0]
        up: [0, 0, 1]             # or rotation: {rvec|quat_xyzw|matrix: ..., convention: world_to_camera}
        resolution: [2048, 1088]
        fov_deg: {horizontal: 56} # or intrinsics: {fx, fy, cx, cy}
        range: {near: 0.3, far: 12.0}
        min_marker_px: 2.0
    obstacles:
      - {type: box, center: [0, 0, 0.4], size: [1.2, 0.8, 0.8]}
      - {type: cylinder, center: [1, 1, 1], radius: 0.1, height: 2.0, axis: [0, 0, 1]}
      - {type: mesh, file: prop.obj, scale: 1.0, translation: [0, 0, 0]}

``near``/``far`` bound the depth ``z_cam`` (the frustum's planes). Every user mistake raises
:class:`~occlu.core.errors.InputError` naming the file and the field, e.g.
``rig.yaml: cameras[3].look_at: zero-length look direction``.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from occlu.core.errors import InputError

RIG_PRESET_DIR = Path(__file__).resolve().parents[2] / "camera_layouts"

DEFAULT_MIN_CAMERAS = 2
DEFAULT_MARKER_DIAMETER = 0.014
DEFAULT_NEAR = 0.1
DEFAULT_FAR = 20.0
DEFAULT_MIN_MARKER_PX = 2.0


# ----------------------------------------------------------------------------------------------- geometry

def look_at_rotation(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World->camera rotation (OpenCV axes) of a camera at ``position`` looking at ``target``.

    Camera z is the look direction, x = z x up (right), y = z x x (down in the image). Raises ValueError
    for a zero-length look direction or an up vector parallel to it.
    """
    position = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - position
    n = np.linalg.norm(z)
    if not n > 1e-12:
        raise ValueError("zero-length look direction")
    z = z / n
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    nx = np.linalg.norm(x)
    if not nx > 1e-9:
        raise ValueError("up vector is parallel to the look direction")
    x = x / nx
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: camera axes in world coordinates


def fx_from_fov(width: float, hfov_deg: float) -> float:
    """Focal length in pixels: fx = (W/2) / tan(hfov/2)."""
    return (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


@dataclass
class Camera:
    name: str
    R: np.ndarray  # (3, 3) world -> camera
    t: np.ndarray  # (3,)  x_cam = R @ X + t
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    near: float = DEFAULT_NEAR
    far: float = DEFAULT_FAR
    min_marker_px: float = DEFAULT_MIN_MARKER_PX
    distortion: np.ndarray | None = None  # OpenCV (k1, k2, p1, p2[, k3])

    def __post_init__(self) -> None:
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        if self.distortion is not None:
            self.distortion = np.asarray(self.distortion, dtype=np.float64).ravel()

    @classmethod
    def look_at(cls, name: str, position, target, up=(0, 0, 1), resolution=(2048, 1088), hfov_deg=56.0,
                **kw) -> "Camera":
        R = look_at_rotation(position, target, up)
        w, h = resolution
        f = fx_from_fov(w, hfov_deg)
        return cls(name, R, -R @ np.asarray(position, float), f, f, w / 2.0, h / 2.0, int(w), int(h), **kw)

    @property
    def position(self) -> np.ndarray:
        return -self.R.T @ self.t

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.width / 2.0 / self.fx))

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.height / 2.0 / self.fy))

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> camera coordinates (..., 3)."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def project(self, points: np.ndarray, distort: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """World points (..., 3) -> (pixels (..., 2), depth z_cam (...,)). Points behind the camera give NaN."""
        pc = self.to_camera(points)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(z > 0, pc[..., 0] / z, np.nan)
            y = np.where(z > 0, pc[..., 1] / z, np.nan)
        if distort and self.distortion is not None and np.any(self.distortion):
            d = np.zeros(5)
            d[: min(5, self.distortion.size)] = self.distortion[:5]
            k1, k2, p1, p2, k3 = d
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
            x, y = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                    y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
        uv = np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=-1)
        return uv, z

    def in_view(self, points: np.ndarray, marker_diameter: float) -> np.ndarray:
        """Frustum, depth range and projected-size test (no occlusion): boolean (...,)."""
        uv, z = self.project(points, distort=False)
        with np.errstate(invalid="ignore", divide="ignore"):
            ok = (z >= self.near) & (z <= self.far)
            ok &= (uv[..., 0] >= 0) & (uv[..., 0] < self.width) & (uv[..., 1] >= 0) & (uv[..., 1] < self.height)
            ok &= self.fx * marker_diameter / z >= self.min_marker_px
        return ok & np.isfinite(z)


@dataclass
class Obstacle:
    """A static object that blocks rays: ``kind`` is box, cylinder or mesh; ``vertices``/``faces`` its triangles."""
    kind: str
    vertices: np.ndarray  # (N, 3) float64, metres, world
    faces: np.ndarray  # (F, 3) int32
    spec: dict = field(default_factory=dict)  # the YAML entry it came from (for writing back)


class RigArrays(NamedTuple):
    """A rig's cameras packed for the visibility kernels (:meth:`Rig.packed`): float64, one row per camera."""

    R: np.ndarray  # (C, 3, 3) world -> camera
    t: np.ndarray  # (C, 3) x_cam = R @ X + t
    position: np.ndarray  # (C, 3) camera centre, world
    intrinsics: np.ndarray  # (C, 4) fx, fy, cx, cy (pixels)
    size: np.ndarray  # (C, 2) width, height (pixels)
    near: np.ndarray  # (C,) nearest depth z_cam seen (m)
    far: np.ndarray  # (C,) farthest depth z_cam seen (m)
    min_marker_px: np.ndarray  # (C,) smallest projected marker diameter seen (pixels)


@dataclass
class Rig:
    cameras: list[Camera]
    min_cameras: int = DEFAULT_MIN_CAMERAS
    marker_diameter: float = DEFAULT_MARKER_DIAMETER
    obstacles: list[Obstacle] = field(default_factory=list)
    name: str = ""
    source_text: str = ""  # the YAML text it was read from (recorded in datasets)

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    def obstacle_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """All obstacles as one triangle soup: vertices (N, 3) float64, faces (F, 3) int32."""
        verts, faces, base = [], [], 0
        for ob in self.obstacles:
            verts.append(np.asarray(ob.vertices, np.float64))
            faces.append(np.asarray(ob.faces, np.int64) + base)
            base += len(ob.vertices)
        if not verts:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
        return np.concatenate(verts), np.concatenate(faces).astype(np.int32)

    def packed(self) -> RigArrays:
        """The cameras as the flat, C-contiguous float64 arrays the visibility kernels read."""
        c = self.cameras

        def arr(rows) -> np.ndarray:
            return np.ascontiguousarray(np.array(rows, np.float64))

        return RigArrays(
            R=arr([k.R for k in c]), t=arr([k.t for k in c]), position=arr([k.position for k in c]),
            intrinsics=arr([[k.fx, k.fy, k.cx, k.cy] for k in c]), size=arr([[k.width, k.height] for k in c]),
            near=arr([k.near for k in c]), far=arr([k.far for k in c]),
            min_marker_px=arr([k.min_marker_px for k in c]))

    def to_dict(self) -> dict:
        cams = []
        for k in self.cameras:
            d = {"name": k.name, "position": [round(float(v), 6) for v in k.position],
                 "rotation": {"matrix": [[round(float(v), 9) for v in row] for row in k.R],
                              "convention": "world_to_camera"},
                 "resolution": [int(k.width), int(k.height)],
                 "intrinsics": {"fx": float(k.fx), "fy": float(k.fy), "cx": float(k.cx), "cy": float(k.cy)},
                 "range": {"near": float(k.near), "far": float(k.far)},
                 "min_marker_px": float(k.min_marker_px)}
            if k.distortion is not None:
                d["distortion"] = [float(v) for v in k.distortion]
            cams.append(d)
        return {"version": 1, "units": "m", "up_axis": "Z",
                "visibility": {"min_cameras": int(self.min_cameras), "marker_diameter": float(self.marker_diameter)},
                "cameras": cams, "obstacles": [dict(o.spec) for o in self.obstacles]}


def save_rig(rig: Rig, path: str | os.PathLike, header: str = "") -> None:
    """Write ``rig`` as rig YAML (cameras with explicit rotation matrix and intrinsics)."""
    save_rig_dict(rig.to_dict(), path, header)


def save_rig_dict(d: dict, path: str | os.PathLike, header: str = "") -> None:
    """Write a rig document (the YAML schema as a dict) atomically, with ``header`` as leading comment lines."""
    from occlu.core.atomic import atomic_write

    text = yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=120)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    with atomic_write(path) as fh:
        fh.write(text)


# ----------------------------------------------------------------------------------------------- parsing

class _Fields:
    """Small helper that reads typed fields out of a YAML mapping and raises InputError naming the field."""

    def __init__(self, path, prefix: str, data: Any):
        self.path, self.prefix = path, prefix
        if not isinstance(data, dict):
            raise InputError(path, prefix or None, f"expected a mapping, got {type(data).__name__}")
        self.data = data

    def name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def err(self, key: str, msg: str) -> InputError:
        return InputError(self.path, self.name(key), msg)

    def has(self, key: str) -> bool:
        return key in self.data and self.data[key] is not None

    def number(self, key: str, default=None, *, positive=False, nonneg=False) -> float:
        if not self.has(key):
            if default is None:
                raise self.err(key, "missing field")
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.err(key, f"expected a finite number, got {v!r}")
        if positive and not v > 0:
            raise self.err(key, f"must be positive, got {v}")
        if nonneg and v < 0:
            raise self.err(key, f"must not be negative, got {v}")
        return float(v)

    def vector(self, key: str, n: int = 3, default=None) -> np.ndarray:
        if not self.has(key):
            if default is None:
                raise self.err(key, "missing field")
            return np.asarray(default, dtype=np.float64)
        v = self.data[key]
        try:
            arr = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise self.err(key, f"expected {n} numbers, got {v!r}") from None
        if arr.shape != (n,) or not np.all(np.isfinite(arr)):
            raise self.err(key, f"expected {n} finite numbers, got {v!r}")
        return arr

    def sub(self, key: str) -> "_Fields":
        return _Fields(self.path, self.name(key), self.data[key])


def _parse_rotation(f: _Fields, key: str) -> np.ndarray:
    r = f.sub(key)
    conv = r.data.get("convention", "world_to_camera")
    if conv not in ("world_to_camera", "camera_to_world"):
        raise r.err("convention", f"must be world_to_camera or camera_to_world, got {conv!r}")
    given = [k for k in ("rvec", "quat_xyzw", "matrix") if r.has(k)]
    if len(given) != 1:
        raise InputError(f.path, r.prefix, "give exactly one of rvec, quat_xyzw, matrix")
    kind = given[0]
    if kind == "rvec":
        R = Rotation.from_rotvec(r.vector("rvec")).as_matrix()
    elif kind == "quat_xyzw":
        q = r.vector("quat_xyzw", 4)
        if not np.linalg.norm(q) > 1e-9:
            raise r.err("quat_xyzw", "zero-length quaternion")
        R = Rotation.from_quat(q).as_matrix()
    else:
        try:
            R = np.asarray(r.data["matrix"], dtype=np.float64)
        except (TypeError, ValueError):
            raise r.err("matrix", "expected a 3x3 matrix of numbers") from None
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise r.err("matrix", f"expected a 3x3 matrix, got shape {R.shape}")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or not np.linalg.det(R) > 0:
            raise r.err("matrix", "not a rotation matrix (must be orthonormal with determinant +1)")
    return R if conv == "world_to_camera" else R.T


def _parse_camera(path, i: int, data: Any) -> Camera:
    f = _Fields(path, f"cameras[{i}]", data)
    name = str(f.data.get("name", f"cam{i + 1:02d}"))
    pos = f.vector("position")
    if f.has("rotation") and f.has("look_at"):
        raise InputError(path, f.prefix, "give either look_at (+ up) or rotation, not both")
    if f.has("rotation"):
        R = _parse_rotation(f, "rotation")
    elif f.has("look_at"):
        target = f.vector("look_at")
        up = f.vector("up", default=(0.0, 0.0, 1.0))
        try:
            R = look_at_rotation(pos, target, up)
        except ValueError as e:
            key = "look_at" if "zero-length" in str(e) else "up"
            raise f.err(key, str(e)) from None
    else:
        raise f.err("look_at", "missing field (give look_at or rotation)")
    res = f.vector("resolution", 2)
    if np.any(res <= 0) or np.any(res != np.round(res)):
        raise f.err("resolution", f"expected two positive integers, got {f.data['resolution']!r}")
    w, h = int(res[0]), int(res[1])
    if f.has("intrinsics") and f.has("fov_deg"):
        raise InputError(path, f.prefix, "give either fov_deg or intrinsics, not both")
    if f.has("intrinsics"):
        k = f.sub("intrinsics")
        fx = k.number("fx", positive=True)
        fy = k.number("fy", default=fx, positive=True)
        cx = k.number("cx", default=w / 2.0)
        cy = k.number("cy", default=h / 2.0)
    elif f.has("fov_deg"):
        fv = f.data["fov_deg"]
        fd = f.sub("fov_deg") if isinstance(fv, dict) else _Fields(path, f.name("fov_deg"), {"horizontal": fv})
        if fd.has("horizontal"):
            hf = fd.number("horizontal", positive=True)
            if not hf < 180:
                raise fd.err("horizontal", f"must be below 180 degrees, got {hf}")
            fx = fx_from_fov(w, hf)
            fy = fx_from_fov(h, fd.number("vertical")) if fd.has("vertical") else fx
        elif fd.has("vertical"):
            vf = fd.number("vertical", positive=True)
            if not vf < 180:
                raise fd.err("vertical", f"must be below 180 degrees, got {vf}")
            fy = fx_from_fov(h, vf)
            fx = fy
        else:
            raise fd.err("horizontal", "missing field")
        cx, cy = w / 2.0, h / 2.0
    else:
        raise f.err("fov_deg", "missing field (give fov_deg or intrinsics)")
    near, far = DEFAULT_NEAR, DEFAULT_FAR
    if f.has("range"):
        r = f.sub("range")
        near = r.number("near", DEFAULT_NEAR, nonneg=True)
        far = r.number("far", DEFAULT_FAR, positive=True)
        if not far > near:
            raise r.err("far", f"must be greater than near ({near}), got {far}")
    mpx = f.number("min_marker_px", DEFAULT_MIN_MARKER_PX, nonneg=True)
    dist = None
    if f.has("distortion"):
        try:
            dist = np.asarray(f.data["distortion"], dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise f.err("distortion", "expected a list of numbers (k1, k2, p1, p2[, k3])") from None
        if dist.size not in (4, 5, 8) or not np.all(np.isfinite(dist)):
            raise f.err("distortion", f"expected 4, 5 or 8 numbers, got {dist.size}")
    return Camera(name, R, -R @ pos, fx, fy, cx, cy, w, h, near, far, mpx, dist)


def _parse_obstacle(path, i: int, data: Any, base_dir: Path) -> Obstacle:
    import trimesh

    f = _Fields(path, f"obstacles[{i}]", data)
    kind = f.data.get("type")
    spec = dict(f.data)
    if kind == "box":
        size = f.vector("size")
        if np.any(size <= 0):
            raise f.err("size", f"box sides must be positive, got {size.tolist()}")
        T = np.eye(4)
        T[:3, 3] = f.vector("center")
        if f.has("rotation_deg"):
            T[:3, :3] = Rotation.from_euler("xyz", f.vector("rotation_deg"), degrees=True).as_matrix()
        mesh = trimesh.creation.box(extents=size, transform=T)
    elif kind == "cylinder":
        radius = f.number("radius", positive=True)
        height = f.number("height", positive=True)
        axis = f.vector("axis", default=(0.0, 0.0, 1.0))
        if not np.linalg.norm(axis) > 1e-9:
            raise f.err("axis", "zero-length axis")
        T = np.eye(4)
        T[:3, :3] = trimesh.geometry.align_vectors([0, 0, 1], axis / np.linalg.norm(axis))[:3, :3]
        T[:3, 3] = f.vector("center")
        mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=24, transform=T)
    elif kind == "mesh":
        if not f.has("file"):
            raise f.err("file", "missing field")
        mpath = Path(str(f.data["file"]))
        if not mpath.is_absolute():
            mpath = base_dir / mpath
        if not mpath.is_file():
            raise f.err("file", f"no such mesh file: {mpath}")
        try:
            mesh = trimesh.load(mpath, force="mesh")
        except Exception as e:  # trimesh raises many types for unreadable files
            raise f.err("file", f"cannot read mesh: {e}") from None
        scale = f.number("scale", 1.0, positive=True)
        mesh = mesh.copy()
        mesh.apply_scale(scale)
        mesh.apply_translation(f.vector("translation", default=(0.0, 0.0, 0.0)))
    else:
        raise f.err("type", f"must be box, cylinder or mesh, got {kind!r}")
    return Obstacle(kind, np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32), spec)


def rig_from_dict(data: Any, path: str | os.PathLike | None = "<rig>", base_dir: str | os.PathLike = ".") -> Rig:
    """Validate a parsed rig YAML mapping and build the Rig (InputError on any bad field)."""
    f = _Fields(path, "", data)
    version = f.data.get("version", 1)
    if version != 1:
        raise f.err("version", f"unsupported rig version {version!r} (this program reads version 1)")
    units = f.data.get("units", "m")
    scale = {"m": 1.0, "mm": 0.001, "cm": 0.01}.get(units)
    if scale is None:
        raise f.err("units", f"must be m, cm or mm, got {units!r}")
    if scale != 1.0:
        raise f.err("units", "only metres (units: m) are supported in rig files; convert positions to metres")
    up = f.data.get("up_axis", "Z")
    if up != "Z":
        raise f.err("up_axis", f"only Z-up rigs are supported, got {up!r}")
    min_cams, diam = DEFAULT_MIN_CAMERAS, DEFAULT_MARKER_DIAMETER
    if f.has("visibility"):
        v = f.sub("visibility")
        mc = v.number("min_cameras", DEFAULT_MIN_CAMERAS, positive=True)
        if mc != int(mc):
            raise v.err("min_cameras", f"must be a whole number, got {mc}")
        min_cams = int(mc)
        diam = v.number("marker_diameter", DEFAULT_MARKER_DIAMETER, positive=True)
    if not f.has("cameras"):
        raise f.err("cameras", "missing field")
    cams_data = f.data["cameras"]
    if not isinstance(cams_data, list) or not cams_data:
        raise f.err("cameras", "expected a non-empty list of cameras")
    cams = [_parse_camera(path, i, c) for i, c in enumerate(cams_data)]
    names = [c.name for c in cams]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise InputError(path, f"cameras[{i}].name", f"duplicate camera name {n!r}")
    obs_data = f.data.get("obstacles") or []
    if not isinstance(obs_data, list):
        raise f.err("obstacles", "expected a list")
    obstacles = [_parse_obstacle(path, i, o, Path(base_dir)) for i, o in enumerate(obs_data)]
    return Rig(cams, min_cams, diam, obstacles)


def load_rig(path: str | os.PathLike) -> Rig:
    """Read and validate a rig YAML file (a path, or a preset name: see :func:`resolve_layout`)."""
    p = resolve_layout(path)
    try:
        text = p.read_text()
    except UnicodeDecodeError:
        raise InputError(p, None, "not a text file") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        raise InputError(p, where, f"invalid YAML: {getattr(e, 'problem', e)}") from None
    rig = rig_from_dict(data, p.name if p.parent == RIG_PRESET_DIR else str(p), base_dir=p.parent)
    rig.name = p.stem
    rig.source_text = text
    return rig


def list_rig_presets() -> list[str]:
    """Names of the packaged presets in camera_layouts/."""
    return sorted(p.stem for p in RIG_PRESET_DIR.glob("*.yaml"))


def resolve_layout(name_or_path: str | os.PathLike) -> Path:
    """A rig file path, or a packaged preset by name (``rig8`` or ``rig8.yaml``).

    A file that exists (relative to the working directory) wins; otherwise the name is looked up in the
    packaged camera_layouts/. Raises InputError listing the presets when neither exists.
    """
    p = Path(name_or_path)
    if p.is_file():
        return p
    stem = p.name[:-5] if p.name.endswith(".yaml") else p.name[:-4] if p.name.endswith(".yml") else p.name
    if p.parent in (Path("."), Path("camera_layouts")):
        cand = RIG_PRESET_DIR / f"{stem}.yaml"
        if cand.is_file():
            return cand
    raise InputError(str(name_or_path), None,
                     f"no such rig file or preset (presets: {', '.join(list_rig_presets())})")
