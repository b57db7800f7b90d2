"""Import real camera calibrations as a :class:`~occlu.cameras.rig.Rig`.

* Anipose / Pose2Sim TOML: one table per camera (``[cam_0]`` ...) with ``name``, ``size = [w, h]``,
  ``matrix`` (3x3 K), ``distortions``, ``rotation`` (Rodrigues vector, world->camera) and ``translation``
  (world->camera); a ``[metadata]`` table is ignored. Units: Pose2Sim writes metres; Anipose uses whatever
  the calibration board was measured in (often mm): pass ``scale`` (e.g. 0.001) to convert to metres.
* EasyMocap ``intri.yml`` / ``extri.yml`` (OpenCV FileStorage YAML): ``names`` list, ``K_<name>``, ``dist_<name>``
  in intri; ``R_<name>`` (Rodrigues) or ``Rot_<name>`` (matrix) and ``T_<name>`` in extri (world->camera, metres).
  The image size is not stored there: pass ``resolution`` (default: twice the principal point).

Calibrations are usually Y-down or Y-up worlds; ``world_to_zup`` (3x3) maps their world axes into ours
(Z-up) when needed, e.g. ``[[1,0,0],[0,0,-1],[0,1,0]]`` for a Y-up calibration.
"""
from __future__ import annotations

import os
import tomllib
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from occlu.cameras.rig import DEFAULT_FAR, DEFAULT_NEAR, Camera, Rig
from occlu.core.errors import InputError


def _camera(path, field, name, K, dist, R, t, size, world_to_zup, scale, near, far, min_px) -> Camera:
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(path, f"{field}.matrix", f"expected a 3x3 camera matrix with positive fx, fy, got {K.tolist()}")
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64).ravel() * scale
    if t.shape != (3,):
        raise InputError(path, f"{field}.translation", "expected 3 numbers")
    if world_to_zup is not None:
        # x_cam = R X_old + t, X_new = A X_old  ->  x_cam = (R A^T) X_new + t
        R = R @ np.asarray(world_to_zup, np.float64).T
    w, h = (int(round(v)) for v in size)
    if w <= 0 or h <= 0:
        raise InputError(path, f"{field}.size", f"expected a positive image size, got {size}")
    d = None if dist is None else np.asarray(dist, np.float64).ravel()
    return Camera(str(name), R, t, K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h, near, far, min_px, d)


def load_anipose_toml(path: str | os.PathLike, scale: float = 1.0, world_to_zup=None, near: float = DEFAULT_NEAR,
                      far: float = DEFAULT_FAR, min_marker_px: float = 2.0, min_cameras: int = 2,
                      marker_diameter: float = 0.014) -> Rig:
    """Anipose / Pose2Sim calibration TOML -> Rig (see module docstring)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise InputError(p, None, f"invalid TOML: {e}") from None
    cams = []
    for key, tab in data.items():
        if key == "metadata" or not isinstance(tab, dict):
            continue
        for need in ("size", "matrix", "rotation", "translation"):
            if need not in tab:
                raise InputError(p, f"{key}.{need}", "missing field")
        try:
            rvec = np.asarray(tab["rotation"], np.float64).ravel()
            R = Rotation.from_rotvec(rvec).as_matrix() if rvec.size == 3 else rvec.reshape(3, 3)
        except (ValueError, TypeError):
            raise InputError(p, f"{key}.rotation", "expected a Rodrigues vector (3 numbers) or a 3x3 matrix") from None
        cams.append(_camera(p, key, tab.get("name", key), tab["matrix"], tab.get("distortions"), R,
                            tab["translation"], tab["size"], world_to_zup, scale, near, far, min_marker_px))
    if not cams:
        raise InputError(p, None, "no camera tables found")
    rig = Rig(cams, min_cameras, marker_diameter, name=p.stem)
    return rig




def _read_opencv_yaml(path: Path) -> dict:
    text = path.read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith("%YAML")]

    class _Loader(yaml.SafeLoader):
        pass

    def _matrix(loader, node):
        m = loader.construct_mapping(node, deep=True)
        return np.asarray(m["data"], np.float64).reshape(int(m["rows"]), int(m["cols"]))

    _Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", _matrix)
    try:
        data = yaml.load("\n".join(lines), Loader=_Loader)
    except yaml.YAMLError as e:
        raise InputError(path, None, f"invalid OpenCV YAML: {e}") from None
    if not isinstance(data, dict):
        raise InputError(path, None, "expected an OpenCV FileStorage mapping")
    return data


def load_easymocap(intri: str | os.PathLike, extri: str | os.PathLike, resolution=None, world_to_zup=None,
                   scale: float = 1.0, near: float = DEFAULT_NEAR, far: float = DEFAULT_FAR,
                   min_marker_px: float = 2.0, min_cameras: int = 2, marker_diameter: float = 0.014) -> Rig:
    """EasyMocap intri.yml + extri.yml -> Rig. ``resolution``: (w, h) for all cameras, or a dict name -> (w, h)."""
    pi, pe = Path(intri), Path(extri)
    di, de = _read_opencv_yaml(pi), _read_opencv_yaml(pe)
    names = di.get("names") or de.get("names")
    if not isinstance(names, list) or not names:
        raise InputError(pi, "names", "missing list of camera names")
    cams = []
    for n in names:
        n = str(n)
        if f"K_{n}" not in di:
            raise InputError(pi, f"K_{n}", "missing field")
        K = di[f"K_{n}"]
        if f"Rot_{n}" in de:
            R = np.asarray(de[f"Rot_{n}"], np.float64).reshape(3, 3)
        elif f"R_{n}" in de:
            R = Rotation.from_rotvec(np.asarray(de[f"R_{n}"], np.float64).ravel()).as_matrix()
        else:
            raise InputError(pe, f"R_{n}", "missing field (R_ or Rot_)")
        if f"T_{n}" not in de:
            raise InputError(pe, f"T_{n}", "missing field")
        if resolution is None:
            size = (2 * K[0, 2], 2 * K[1, 2])
        elif isinstance(resolution, dict):
            size = resolution[n]
        else:
            size = resolution
        cams.append(_camera(pi, f"K_{n}", n, K, di.get(f"dist_{n}"), R, de[f"T_{n}"], size, world_to_zup, scale,
                            near, far, min_marker_px))
    return Rig(cams, min_cameras, marker_diameter, name=pi.parent.name)


def load_calibration(path: str | os.PathLike, **kw) -> Rig:
    """Dispatch on the file: ``.toml`` (Anipose/Pose2Sim), ``intri.yml`` (EasyMocap, extri.yml beside it)."""
    p = Path(path)
    if p.suffix == ".toml":
        return load_anipose_toml(p, **kw)
    if p.name.startswith("intri") and p.suffix in (".yml", ".yaml"):
        return load_easymocap(p, p.with_name(p.name.replace("intri", "extri")), **kw)
    if p.name.startswith("extri") and p.suffix in (".yml", ".yaml"):
        return load_easymocap(p.with_name(p.name.replace("extri", "intri")), p, **kw)
    raise InputError(p, None, "unknown calibration format (expected Anipose/Pose2Sim .toml or EasyMocap intri/extri.yml)")
