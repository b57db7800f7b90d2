"""Joint-name maps from known skeleton families onto canonical joint names.

The canonical names are those of the CMU BVH (cgspeed "MotionBuilder-friendly") hierarchy, which is also the embedded
body's rig (anny ``cmu_mb``). A map sends canonical name -> the family's joint name; canonical joints a family does
not have are left out (they inherit their parent's motion when retargeting).
"""
from __future__ import annotations

from pathlib import Path

import yaml

from occlu.core.errors import InputError

CANONICAL = [
    "Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
    "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase", "RightHandIndex1", "RThumb",
]

# canonical joint -> the next canonical joint along its limb; the bone direction used for rest-pose correction
CHAIN_CHILD = {
    "LHipJoint": "LeftUpLeg", "LeftUpLeg": "LeftLeg", "LeftLeg": "LeftFoot", "LeftFoot": "LeftToeBase",
    "RHipJoint": "RightUpLeg", "RightUpLeg": "RightLeg", "RightLeg": "RightFoot", "RightFoot": "RightToeBase",
    "LowerBack": "Spine", "Spine": "Spine1", "Spine1": "Neck", "Neck": "Neck1", "Neck1": "Head",
    "LeftShoulder": "LeftArm", "LeftArm": "LeftForeArm", "LeftForeArm": "LeftHand", "LeftHand": "LeftFingerBase",
    "LeftFingerBase": "LeftHandIndex1",
    "RightShoulder": "RightArm", "RightArm": "RightForeArm", "RightForeArm": "RightHand", "RightHand": "RightFingerBase",
    "RightFingerBase": "RightHandIndex1",
}

# joints a source must provide for a usable retarget (the rest may be missing)
REQUIRED = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot",
            "Head", "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand"]


def _sided(table: dict[str, str]) -> dict[str, str]:
    """Expand entries written for the left side ('Left'/'L' in canonical, '{s}'/'{S}' in the family name)."""
    out = {}
    for canon, name in table.items():
        if not (canon.startswith("Left") or canon in ("LHipJoint", "LThumb")):
            out[canon] = name
            continue
        for side, s, S, full, Full in (("Left", "l", "L", "left", "Left"), ("Right", "r", "R", "right", "Right")):
            c = canon.replace("Left", side).replace("LHip", S + "Hip").replace("LThumb", S + "Thumb")
            out[c] = name.format(s=s, S=S, side=full, Side=Full)
    return out


FAMILIES: dict[str, dict] = {
    "cmu_mb": {  # cgspeed MotionBuilder-friendly CMU BVH, anny cmu_mb
        "joints": _sided({
            "Hips": "Hips", "LHipJoint": "{S}HipJoint", "LeftUpLeg": "{Side}UpLeg", "LeftLeg": "{Side}Leg",
            "LeftFoot": "{Side}Foot", "LeftToeBase": "{Side}ToeBase", "LowerBack": "LowerBack", "Spine": "Spine",
            "Spine1": "Spine1", "Neck": "Neck", "Neck1": "Neck1", "Head": "Head", "LeftShoulder": "{Side}Shoulder",
            "LeftArm": "{Side}Arm", "LeftForeArm": "{Side}ForeArm", "LeftHand": "{Side}Hand",
            "LeftFingerBase": "{Side}FingerBase", "LeftHandIndex1": "{Side}HandIndex1", "LThumb": "{S}Thumb"}),
        "aliases": {"LeftHandIndex1": ["LFingers", "LeftHandFinger1"], "RightHandIndex1": ["RFingers", "RightHandFinger1"]},
        "reference": "auto",
    },
    "cmu_3dsmax": {  # cgspeed 3dsMax-friendly CMU BVH
        "joints": _sided({
            "Hips": "Hips", "LHipJoint": "{S}HipJoint", "LeftUpLeg": "{Side}Hip", "LeftLeg": "{Side}Knee",
            "LeftFoot": "{Side}Ankle", "LeftToeBase": "{Side}Toe", "LowerBack": "lowerback", "Spine": "Chest",
            "Spine1": "Chest2", "Neck": "lowerneck", "Neck1": "Neck", "Head": "Head", "LeftShoulder": "{Side}Collar",
            "LeftArm": "{Side}Shoulder", "LeftForeArm": "{Side}Elbow", "LeftHand": "{Side}Wrist",
            "LeftFingerBase": "{s}hand", "LeftHandIndex1": "{S}Fingers", "LThumb": "{S}Thumb"}),
        "reference": "auto",
    },
    "asf": {  # CMU / HDM05 ASF-AMC bone names (joint = bone start)
        "joints": _sided({
            "Hips": "root", "LHipJoint": "{s}hipjoint", "LeftUpLeg": "{s}femur", "LeftLeg": "{s}tibia",
            "LeftFoot": "{s}foot", "LeftToeBase": "{s}toes", "LowerBack": "lowerback", "Spine": "upperback",
            "Spine1": "thorax", "Neck": "lowerneck", "Neck1": "upperneck", "Head": "head",
            "LeftShoulder": "{s}clavicle", "LeftArm": "{s}humerus", "LeftForeArm": "{s}radius",
            "LeftHand": "{s}wrist", "LeftFingerBase": "{s}hand", "LeftHandIndex1": "{s}fingers", "LThumb": "{s}thumb"}),
        "reference": "auto",
    },
    "cc_base": {  # Reallusion Character Creator / iClone (CC_Base_*)
        "joints": _sided({
            "Hips": "CC_Base_Hip", "LHipJoint": "CC_Base_Pelvis", "LeftUpLeg": "CC_Base_{S}_Thigh",
            "LeftLeg": "CC_Base_{S}_Calf", "LeftFoot": "CC_Base_{S}_Foot", "LeftToeBase": "CC_Base_{S}_ToeBase",
            "LowerBack": "CC_Base_Waist", "Spine": "CC_Base_Spine01", "Spine1": "CC_Base_Spine02",
            "Neck": "CC_Base_NeckTwist01", "Neck1": "CC_Base_NeckTwist02", "Head": "CC_Base_Head",
            "LeftShoulder": "CC_Base_{S}_Clavicle", "LeftArm": "CC_Base_{S}_Upperarm",
            "LeftForeArm": "CC_Base_{S}_Forearm", "LeftHand": "CC_Base_{S}_Hand",
            "LeftHandIndex1": "CC_Base_{S}_Mid1", "LThumb": "CC_Base_{S}_Thumb1"}),
        "reference": "auto",  # rest offsets are not a T-pose; some files start with one
    },
    "daz": {  # DAZ Genesis-style BVH (hip, abdomen, chest, lCollar, lShldr ...)
        "joints": _sided({
            "Hips": "hip", "LHipJoint": "{s}Buttock", "LeftUpLeg": "{s}Thigh", "LeftLeg": "{s}Shin",
            "LeftFoot": "{s}Foot", "LowerBack": "abdomen", "Spine1": "chest", "Neck": "neck", "Head": "head",
            "LeftShoulder": "{s}Collar", "LeftArm": "{s}Shldr", "LeftForeArm": "{s}ForeArm", "LeftHand": "{s}Hand",
            "LeftHandIndex1": "{s}Mid1", "LThumb": "{s}Thumb1"}),
        "reference": "auto",
    },
    "mixamo": {  # Mixamo (the "mixamorig:" prefix is stripped before matching)
        "joints": _sided({
            "Hips": "Hips", "LeftUpLeg": "{Side}UpLeg", "LeftLeg": "{Side}Leg", "LeftFoot": "{Side}Foot",
            "LeftToeBase": "{Side}ToeBase", "LowerBack": "Spine", "Spine": "Spine1", "Spine1": "Spine2",
            "Neck": "Neck", "Head": "Head", "LeftShoulder": "{Side}Shoulder", "LeftArm": "{Side}Arm",
            "LeftForeArm": "{Side}ForeArm", "LeftHand": "{Side}Hand", "LeftHandIndex1": "{Side}HandMiddle1",
            "LThumb": "{Side}HandThumb1"}),
        "reference": "auto",
        "requires": ["Spine2"],  # tells Mixamo apart from cmu_mb, which shares many names
    },
    "smpl": {  # SMPL / SMPL-H / AMASS body joints
        "joints": _sided({
            "Hips": "pelvis", "LeftUpLeg": "{side}_hip", "LeftLeg": "{side}_knee", "LeftFoot": "{side}_ankle",
            "LeftToeBase": "{side}_foot", "LowerBack": "spine1", "Spine": "spine2", "Spine1": "spine3",
            "Neck": "neck", "Head": "head", "LeftShoulder": "{side}_collar", "LeftArm": "{side}_shoulder",
            "LeftForeArm": "{side}_elbow", "LeftHand": "{side}_wrist", "LeftHandIndex1": "{side}_hand"}),
        "reference": "auto",
    },
}


def _strip(name: str) -> str:
    return name.split(":")[-1]


def match_family(names: list[str], family: str | None = None,
                 path: str | None = None) -> tuple[str, dict[str, str], str, list[str]]:
    """The built-in map that names most of ``names`` (or ``family``'s): ``(family, {canonical: source name},
    reference, required canonical joints it does not name)``. Raises only for an unknown ``family``."""
    by_plain = {_strip(n): n for n in names}
    candidates = [family] if family else list(FAMILIES)
    best = None
    for fam in candidates:
        if fam not in FAMILIES:
            raise InputError(path, "family", f"unknown skeleton family {fam!r}; known: {', '.join(FAMILIES)}")
        spec = FAMILIES[fam]
        if any(r not in by_plain for r in spec.get("requires", [])) and not family:
            continue
        mapping = {}
        for canon, src in spec["joints"].items():
            for option in [src] + spec.get("aliases", {}).get(canon, []):
                if option in by_plain:
                    mapping[canon] = by_plain[option]
                    break
        score = sum(c in mapping for c in REQUIRED) + 0.01 * len(mapping)
        if best is None or score > best[0]:
            best = (score, fam, mapping, spec["reference"])
    _, fam, mapping, reference = best
    return fam, mapping, reference, [c for c in REQUIRED if c not in mapping]


def resolve_map(names: list[str], family: str | None = None, path: str | None = None) -> tuple[str, dict[str, str], str]:
    """Map canonical joint names onto ``names`` (a skeleton's joints) with a built-in map.

    Returns ``(family, {canonical: index-able source name}, reference)``. With ``family`` given, that map is used;
    otherwise the family covering most of the skeleton's joints wins. Unknown skeletons raise InputError listing the
    required joints that could not be mapped (the automatic mapping for any humanoid is
    ``occlu.motion.humanoid_map``; ``occlu.motion.retarget.source_joint_map`` tries it after these maps).
    """
    fam, mapping, reference, missing = match_family(names, family, path)
    if missing:
        wanted = ", ".join(f"{c} ({FAMILIES[fam]['joints'].get(c, '?')})" for c in missing)
        raise InputError(path, "skeleton", f"cannot retarget: best match {fam!r} lacks {wanted}; "
                         f"pass a YAML joint map (--retarget-map) for this skeleton")
    return fam, mapping, reference


def load_map_yaml(path: str | Path) -> dict:
    """A custom map: ``joints: {CanonicalName: source_name, ...}``, optional ``reference: auto|rest|first-frame``."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise InputError(path, "yaml", f"not valid YAML ({err.__class__.__name__})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("joints"), dict):
        raise InputError(path, "joints", "expected a mapping 'joints: {CanonicalName: source_joint}'")
    unknown = [k for k in doc["joints"] if k not in CANONICAL]
    if unknown:
        raise InputError(path, "joints", f"unknown canonical joint(s) {', '.join(unknown)}; "
                         f"canonical names are the CMU BVH ones: {', '.join(CANONICAL)}")
    reference = doc.get("reference", "auto")
    if reference not in ("auto", "rest", "first-frame"):
        raise InputError(path, "reference", f"must be 'auto', 'rest' or 'first-frame', got {reference!r}")
    return {"joints": {str(k): str(v) for k, v in doc["joints"].items()}, "reference": reference}
