"""The embedded default motion library: short keyframed motions on the CMU BVH skeleton, written by this project.

Used by ``cmu-occlu generate`` when no ``--motions`` are given, so the generator runs on a fresh machine without
any data. Every motion is a handful of keyframes of a few anatomical angles (degrees), interpolated smoothly
(shape-preserving cubic, or a periodic cubic spline for cycles), turned into local rotations, and put on the floor:
the root height is chosen per frame so that the lowest body contact (ankle, toe, knee, pelvis or hand joint, each
with its own clearance above the skin-floor contact) rests on z = 0. Walking moves the root so that the stance foot
does not slide.

Skeleton: the 31-joint CMU hierarchy (MotionBuilder-friendly names as in the cgspeed BVH conversion, with
``LeftHandIndex1`` / ``RightHandIndex1``), rest offsets taken from the CMU subject-01 BVH (T-pose, legs splayed about
20 degrees), converted to metres (1 CMU unit = 0.0254 / 0.45 m) and to Z-up (BVH (x, y, z) -> (x, -z, y)): the
subject faces -Y with the left side at +X, rest rotations identity, so each joint's local frame is world-aligned
in the rest pose.

API: :func:`list_builtin`, :func:`builtin_motion`, :func:`cmu_skeleton`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator
from scipy.spatial.transform import Rotation

from occlu.core.errors import InputError
from occlu.core.skeleton import Motion, Skeleton
from occlu.core.units import DEFAULT_FPS

CMU_UNIT = 0.0254 / 0.45  # metres per CMU ASF/BVH length unit

# name, parent, rest offset in BVH axes (Y-up, subject facing +Z, left at +X), CMU units
_CMU_TABLE: list[tuple[str, str | None, tuple[float, float, float]]] = [
    ("Hips", None, (0.0, 0.0, 0.0)),
    ("LHipJoint", "Hips", (0.0, 0.0, 0.0)),
    ("LeftUpLeg", "LHipJoint", (1.363, -1.795, 0.839)),
    ("LeftLeg", "LeftUpLeg", (2.448, -6.726, 0.0)),
    ("LeftFoot", "LeftLeg", (2.562, -7.040, 0.0)),
    ("LeftToeBase", "LeftFoot", (0.158, -0.433, 2.323)),
    ("RHipJoint", "Hips", (0.0, 0.0, 0.0)),
    ("RightUpLeg", "RHipJoint", (-1.306, -1.795, 0.839)),
    ("RightLeg", "RightUpLeg", (-2.543, -6.986, 0.0)),
    ("RightFoot", "RightLeg", (-2.568, -7.056, 0.0)),
    ("RightToeBase", "RightFoot", (-0.165, -0.453, 2.363)),
    ("LowerBack", "Hips", (0.0, 0.0, 0.0)),
    ("Spine", "LowerBack", (0.028, 2.036, -0.193)),
    ("Spine1", "Spine", (0.057, 2.049, -0.043)),
    ("Neck", "Spine1", (0.0, 0.0, 0.0)),
    ("Neck1", "Neck", (-0.054, 1.746, 0.172)),
    ("Head", "Neck1", (0.104, 1.761, -0.124)),
    ("LeftShoulder", "Spine1", (0.0, 0.0, 0.0)),
    ("LeftArm", "LeftShoulder", (3.362, 1.201, -0.311)),
    ("LeftForeArm", "LeftArm", (4.983, 0.0, 0.0)),
    ("LeftHand", "LeftForeArm", (3.484, 0.0, 0.0)),
    ("LeftFingerBase", "LeftHand", (0.0, 0.0, 0.0)),
    ("LeftHandIndex1", "LeftFingerBase", (0.715, 0.0, 0.0)),
    ("LThumb", "LeftHand", (0.0, 0.0, 0.0)),
    ("RightShoulder", "Spine1", (0.0, 0.0, 0.0)),
    ("RightArm", "RightShoulder", (-3.137, 1.374, -0.405)),
    ("RightForeArm", "RightArm", (-5.242, 0.0, 0.0)),
    ("RightHand", "RightForeArm", (-3.444, 0.0, 0.0)),
    ("RightFingerBase", "RightHand", (0.0, 0.0, 0.0)),
    ("RightHandIndex1", "RightFingerBase", (-0.623, 0.0, 0.0)),
    ("RThumb", "RightHand", (0.0, 0.0, 0.0)),
]
_END_SITES = {  # joint -> End Site offset, BVH axes, CMU units
    "LeftToeBase": (0.0, 0.0, 1.190), "RightToeBase": (0.0, 0.0, 1.211), "Head": (0.037, 1.770, -0.062),
    "LeftHandIndex1": (0.577, 0.0, 0.0), "LThumb": (0.585, 0.0, 0.585),
    "RightHandIndex1": (-0.502, 0.0, 0.0), "RThumb": (-0.510, 0.0, 0.510),
}

# Height of each joint above the floor when the body part around it rests on the floor (metres).
_CLEARANCE = {"LeftFoot": 0.075, "RightFoot": 0.075, "LeftToeBase": 0.025, "RightToeBase": 0.025,
              "LeftLeg": 0.055, "RightLeg": 0.055, "Hips": 0.11, "LeftUpLeg": 0.10, "RightUpLeg": 0.10,
              "LeftHand": 0.03, "RightHand": 0.03, "LeftHandIndex1": 0.015, "RightHandIndex1": 0.015}
_DEFAULT_CLEARANCE = 0.06  # any other joint (head, elbows, ...)


def _bvh_to_zup(v) -> np.ndarray:
    x, y, z = v
    return np.array([x, -z, y]) * CMU_UNIT


def cmu_skeleton() -> Skeleton:
    """The 31-joint CMU skeleton in metres, Z-up, facing -Y, rest = T-pose (identity rest rotations)."""
    names = [n for n, _, _ in _CMU_TABLE]
    parents = [-1 if p is None else names.index(p) for _, p, _ in _CMU_TABLE]
    offsets = np.stack([_bvh_to_zup(o) for _, _, o in _CMU_TABLE])
    ends = {names.index(j): _bvh_to_zup(o) for j, o in _END_SITES.items()}
    return Skeleton(names, np.array(parents), offsets, None, ends)


# ------------------------------------------------------------------------------------------ pose -> rotations
_MIRROR = np.diag([-1.0, 1.0, 1.0])


def _rx(deg):
    return Rotation.from_euler("x", np.asarray(deg, float).reshape(-1, 1), degrees=True).as_matrix()


def _ry(deg):
    return Rotation.from_euler("y", np.asarray(deg, float).reshape(-1, 1), degrees=True).as_matrix()


def _rz(deg):
    return Rotation.from_euler("z", np.asarray(deg, float).reshape(-1, 1), degrees=True).as_matrix()


def _axis_angle(axis: np.ndarray, deg: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(np.radians(deg)[:, None] * axis[None]).as_matrix()


class _PoseBuilder:
    """Turns per-frame anatomical angles (degrees, arrays of length T) into local rotations (T, J, 3, 3).

    Angles (``_L`` / ``_R`` for sides; right is the mirror image of left):
      root_yaw (turn left +), root_pitch (pelvis tips forward +), root_roll (left side up +),
      hip_flex (thigh forward +), hip_abd (thigh outward + from vertical), hip_rot (toes inward +),
      knee (flexion +), ankle (toes up +), spine_flex (forward +), spine_side (lean left +), spine_twist (left +),
      neck_flex (forward +), neck_twist, clav (shoulder raise +), arm_elev (0 = hanging, 90 = T, 180 = overhead),
      arm_flex (arm swings forward +), arm_horiz (horizontal adduction towards the front +), elbow (flexion +).
    """

    def __init__(self, skeleton: Skeleton):
        self.sk = skeleton
        off = skeleton.offsets
        i = skeleton.index
        # leg splay of the rest pose in the frontal plane, and the knee/ankle hinge perpendicular to the splayed leg
        thigh = off[i("LeftLeg")]
        self.splay = float(np.degrees(np.arctan2(thigh[0], -thigh[2])))
        s = np.radians(self.splay)
        self.knee_axis = np.array([np.cos(s), 0.0, np.sin(s)])

    def rotations(self, a: dict[str, np.ndarray], t: int) -> np.ndarray:
        sk = self.sk
        out = np.broadcast_to(np.eye(3), (t, sk.num_joints, 3, 3)).copy()
        z = np.zeros(t)

        def g(name):
            return np.asarray(a.get(name, z), dtype=float) * np.ones(t)

        def put(joint, mats):
            out[:, sk.index(joint)] = mats

        put("Hips", _rz(g("root_yaw")) @ _rx(g("root_pitch")) @ _ry(-g("root_roll")))
        for seg in ("LowerBack", "Spine", "Spine1"):
            put(seg, _rz(g("spine_twist") / 3) @ _rx(g("spine_flex") / 3) @ _ry(-g("spine_side") / 3))
        for seg in ("Neck1", "Head"):
            put(seg, _rz(g("neck_twist") / 2) @ _rx(g("neck_flex") / 2))
        for side, mirror in (("L", False), ("R", True)):
            leg = {
                "UpLeg": _rx(-g(f"hip_flex_{side}")) @ _rz(g(f"hip_rot_{side}")) @ _ry(self.splay - g(f"hip_abd_{side}")),
                "Leg": _axis_angle(self.knee_axis, g(f"knee_{side}")),
                "Foot": _axis_angle(self.knee_axis, -g(f"ankle_{side}")),
            }
            arm = {
                "Shoulder": _ry(-g(f"clav_{side}")),
                "Arm": _rx(-g(f"arm_flex_{side}")) @ _rz(-g(f"arm_horiz_{side}")) @ _ry(90.0 - g(f"arm_elev_{side}", )),
                "ForeArm": _rz(-g(f"elbow_{side}")),
            }
            prefix = "Left" if side == "L" else "Right"
            for part, mats in list(leg.items()) + list(arm.items()):
                if mirror:
                    mats = _MIRROR @ mats @ _MIRROR
                put(prefix + part, mats)
        return out


def _g(a: dict, name: str, default: float = 0.0):
    return a.get(name, default)


# ------------------------------------------------------------------------------------------- keyframed motions
@dataclass(frozen=True)
class _Spec:
    duration: float  # seconds
    keys: list[tuple[float, dict[str, float]]]  # (time s, angles); angles absent from a key hold the base value
    periodic: bool = False  # periodic spline (cycle: last key == first key)
    walk_speed: bool = False  # move the root so the stance foot does not slide
    hop: Callable[[np.ndarray], np.ndarray] | None = None  # extra root height (m) as a function of time


# relaxed standing: arms hanging a little away from the body, elbows slightly bent
_BASE = {"arm_elev_L": 12.0, "arm_elev_R": 12.0, "elbow_L": 12.0, "elbow_R": 12.0, "arm_flex_L": 3.0,
         "arm_flex_R": 3.0, "hip_abd_L": 4.0, "hip_abd_R": 4.0, "knee_L": 3.0, "knee_R": 3.0}


def _both(**kw) -> dict[str, float]:
    """Symmetric angles: ``knee=40`` -> ``knee_L=40, knee_R=40``."""
    out = {}
    for k, v in kw.items():
        out[f"{k}_L"] = v
        out[f"{k}_R"] = v
    return out


def _walk_keys(period: float = 1.1) -> list[tuple[float, dict[str, float]]]:
    # one gait cycle of the left leg (heel strike at 0), right leg half a cycle later
    phase = [  # fraction, hip_flex, knee, ankle
        (0.00, 25.0, 5.0, 0.0), (0.15, 18.0, 15.0, -5.0), (0.30, 5.0, 5.0, 5.0), (0.50, -12.0, 8.0, 8.0),
        (0.62, -8.0, 38.0, -12.0), (0.75, 15.0, 62.0, -5.0), (0.88, 28.0, 30.0, 3.0), (1.00, 25.0, 5.0, 0.0),
    ]

    def at(frac):
        frac %= 1.0
        xs = [p[0] for p in phase]
        return [float(np.interp(frac, xs, [p[k] for p in phase])) for k in (1, 2, 3)]

    keys = []
    for step in np.linspace(0.0, 1.0, 17):
        hl, kl, al = at(step)
        hr, kr, ar = at(step + 0.5)
        swing = np.sin(2 * np.pi * step)  # arms opposite to legs
        keys.append((step * period, {
            "hip_flex_L": hl, "knee_L": kl, "ankle_L": al, "hip_flex_R": hr, "knee_R": kr, "ankle_R": ar,
            "arm_flex_L": -20.0 * swing, "arm_flex_R": 20.0 * swing, "elbow_L": 20.0 - 8.0 * swing,
            "elbow_R": 20.0 + 8.0 * swing, "root_yaw": 4.0 * swing, "spine_twist": -6.0 * swing,
            "root_roll": 3.0 * np.sin(4 * np.pi * step), "hip_abd_L": 2.0, "hip_abd_R": 2.0,
        }))
    return keys


def _specs() -> dict[str, _Spec]:
    # deep squat: thigh 75 deg from vertical, shin 40 deg forward, ankle dorsiflexed so the foot stays flat
    sq = {**_both(hip_flex=110.0, knee=115.0, ankle=40.0, arm_elev=8.0, arm_flex=85.0, elbow=10.0, hip_abd=12.0),
          "root_pitch": 35.0, "spine_flex": 5.0}
    bend = {**_both(hip_flex=70.0, knee=8.0, arm_elev=10.0, arm_flex=70.0, elbow=5.0), "root_pitch": 65.0,
            "spine_flex": 30.0, "neck_flex": -10.0}
    overhead = _both(arm_elev=170.0, elbow=5.0, clav=12.0, arm_flex=8.0)
    kneel = {**_both(hip_flex=0.0, knee=100.0, ankle=-30.0), "arm_elev_L": 15.0, "arm_elev_R": 15.0}
    # sitting on the floor, knees up, feet flat in front: thighs 125 deg from vertical, shins 50 deg forward
    sit = {**_both(hip_flex=110.0, knee=75.0, hip_abd=15.0, ankle=-40.0, arm_elev=15.0, arm_flex=45.0,
                   elbow=30.0), "root_pitch": -15.0, "spine_flex": 25.0, "neck_flex": 5.0}
    half_kneel = {**kneel, "knee_R": 90.0, "hip_flex_R": 80.0, "ankle_R": 0.0, "ankle_L": -30.0, "root_pitch": 5.0}
    return {
        "stand": _Spec(4.0, [
            (0.0, {}), (1.3, {"root_roll": 2.0, "spine_side": -1.5, "neck_twist": 10.0, "arm_flex_L": 6.0}),
            (2.6, {"root_roll": -2.0, "spine_side": 1.5, "neck_twist": -8.0, "arm_flex_R": 6.0}), (4.0, {}),
        ], periodic=True),
        "walk": _Spec(4.4, [(t + k * 1.1, a) for k in range(4) for t, a in _walk_keys(1.1)[: (16 if k < 3 else 17)]],
                      walk_speed=True),
        "squat": _Spec(4.0, [(0.0, {}), (1.4, sq), (2.2, sq), (3.6, {}), (4.0, {})]),
        "bend_forward": _Spec(4.0, [(0.0, {}), (1.5, bend), (2.3, bend), (3.7, {}), (4.0, {})]),
        "twist": _Spec(4.0, [
            (0.0, {}), (1.0, {"spine_twist": 55.0, "root_yaw": 15.0, "neck_twist": 20.0, **_both(arm_elev=50.0, elbow=70.0, arm_flex=30.0)}),
            (2.0, {**_both(arm_elev=50.0, elbow=70.0, arm_flex=30.0)}),
            (3.0, {"spine_twist": -55.0, "root_yaw": -15.0, "neck_twist": -20.0, **_both(arm_elev=50.0, elbow=70.0, arm_flex=30.0)}),
            (4.0, {}),
        ]),
        "arms_overhead": _Spec(3.5, [(0.0, {}), (1.2, overhead), (2.0, {**overhead, "spine_flex": -8.0}),
                                     (3.2, {}), (3.5, {})]),
        "reach_across": _Spec(4.0, [
            (0.0, {}),
            (1.3, {"arm_elev_R": 95.0, "arm_horiz_R": 125.0, "elbow_R": 10.0, "spine_twist": 35.0, "spine_flex": 15.0,
                   "root_pitch": 10.0, "hip_flex_L": 10.0, "hip_flex_R": 10.0, "neck_twist": 25.0}),
            (2.0, {"arm_elev_R": 95.0, "arm_horiz_R": 125.0, "elbow_R": 10.0, "spine_twist": 35.0, "spine_flex": 15.0,
                   "root_pitch": 10.0, "hip_flex_L": 10.0, "hip_flex_R": 10.0, "neck_twist": 25.0}),
            (3.4, {}), (4.0, {}),
        ]),
        "kneel": _Spec(5.0, [(0.0, {}), (1.3, {**_both(hip_flex=60.0, knee=80.0, ankle=10.0), "root_pitch": 15.0,
                                               "hip_flex_R": 85.0, "knee_R": 100.0}),
                             (2.2, half_kneel), (2.9, kneel), (3.6, kneel), (4.4, half_kneel), (5.0, half_kneel)]),
        "sit_on_floor": _Spec(6.0, [
            (0.0, {}), (1.4, {**_both(hip_flex=90.0, knee=110.0, ankle=20.0, arm_elev=40.0, arm_flex=60.0),
                              "root_pitch": 35.0}),
            (2.6, {**_both(hip_flex=85.0, knee=105.0, hip_abd=20.0, arm_elev=30.0, arm_flex=-20.0, elbow=10.0),
                   "root_pitch": 5.0, "spine_flex": 20.0}),
            (3.4, sit), (5.0, sit), (6.0, {**sit, "spine_twist": 15.0, "neck_twist": 20.0}),
        ]),
        "jumping_jacks": _Spec(3.4, [
            (0.0, {}),
            *[(0.5 + 1.0 * k + d, a) for k in range(3) for d, a in (
                (0.0, _both(hip_abd=14.0, arm_elev=165.0, elbow=10.0, knee=8.0)),
                (0.5, _both(knee=10.0, ankle=5.0)))],
            (3.4, {}),
        ], hop=lambda t: 0.05 * np.sin(np.pi * (t % 0.5) / 0.5) ** 2 * (t < 3.0)),
        "turn_in_place": _Spec(4.0, [
            (0.5 * k, {"root_yaw": 22.5 * k,
                       "hip_flex_L": 25.0 if k % 2 else 0.0, "knee_L": 45.0 if k % 2 else 3.0,
                       "hip_flex_R": 0.0 if k % 2 else (25.0 if 0 < k < 8 else 0.0),
                       "knee_R": 3.0 if k % 2 else (45.0 if 0 < k < 8 else 3.0),
                       "arm_flex_L": 8.0 * (1 if k % 2 else -1) if 0 < k < 8 else 3.0,
                       "arm_flex_R": -8.0 * (1 if k % 2 else -1) if 0 < k < 8 else 3.0})
            for k in range(9)
        ]),
    }


_SPECS = _specs()


def list_builtin() -> list[str]:
    """Names of the embedded motions, in a fixed order."""
    return list(_SPECS)


def _interpolate(spec: _Spec, times: np.ndarray) -> dict[str, np.ndarray]:
    names = sorted({k for _, a in spec.keys for k in a} | set(_BASE))
    kt = np.array([t for t, _ in spec.keys])
    out = {}
    for n in names:
        base = _BASE.get(n, 0.0)
        vals = np.array([a.get(n, base) for _, a in spec.keys])
        if spec.periodic:
            vals[-1] = vals[0]
            f = CubicSpline(kt, vals, bc_type="periodic")
        else:
            f = PchipInterpolator(kt, vals)
        out[n] = f(np.clip(times, kt[0], kt[-1]))
    return out


def builtin_motion(name: str, fps: float = DEFAULT_FPS) -> Motion:
    """The built-in motion ``name`` (see :func:`list_builtin`) sampled at ``fps``: metres, Z-up, feet on the floor."""
    if name not in _SPECS:
        raise InputError(None, "motion", f"unknown built-in motion {name!r} (known: {', '.join(_SPECS)})")
    if not fps > 0:
        raise InputError(None, "fps", f"must be positive, got {fps}")
    spec = _SPECS[name]
    sk = cmu_skeleton()
    t = int(round(spec.duration * fps)) + 1
    times = np.arange(t) / fps
    angles = _interpolate(spec, times)
    rot = _PoseBuilder(sk).rotations(angles, t)
    root = np.zeros((t, 3))
    pos = Motion(sk, rot, root, fps).joint_positions()
    if spec.walk_speed:
        # stance foot = the lower ankle; move the root by minus its horizontal motion relative to the root
        feet = [sk.index("LeftFoot"), sk.index("RightFoot")]
        fz = pos[:, feet, 2]
        stance = np.argmin(fz, axis=1)
        fxy = pos[:, feet, :2][np.arange(t), stance]
        d = np.zeros((t, 2))
        same = stance[1:] == stance[:-1]
        step = fxy[1:] - np.where(same[:, None], fxy[:-1], pos[:-1, feet, :2][np.arange(t - 1), stance[1:]])
        d[1:] = -step
        root[:, :2] = np.cumsum(d, axis=0)
    clearance = np.array([_CLEARANCE.get(n, _DEFAULT_CLEARANCE) for n in sk.names])
    root[:, 2] = -np.min(pos[..., 2] - clearance[None], axis=1)
    if spec.hop is not None:
        root[:, 2] += spec.hop(times)
    return Motion(sk, rot, root, fps, name=name, source=f"builtin:{name}")
