"""The automatic humanoid joint mapping (occlu.motion.humanoid_map): on every skeleton family in ../shared/data it
agrees with the built-in map, with names and with the names erased; on synthetic skeletons in the conventions of
Unity, Blender (rigify), Maya HumanIK, Mixamo, Unreal and 3ds Max Biped (extra twist, roll, IK and end joints, a
missing toe) it finds the right joints; a renamed BVH retargets and generates exactly as the original; a skeleton
that is not humanoid gives one line naming the joints it could not place."""
from __future__ import annotations

import gzip
import re

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from cli.occlu_cli import main
from occlu.core.errors import InputError
from occlu.core.skeleton import Motion, Skeleton
from occlu.formats.bvh import read_bvh, write_bvh
from occlu.motion.builtin import builtin_motion
from occlu.motion.humanoid_map import map_humanoid, map_skeleton, name_side, name_words
from occlu.motion.retarget import retarget, source_joint_map
from occlu.motion.retarget_maps import REQUIRED, resolve_map

# ------------------------------------------------------------------------------------------------ synthetic rigs
# canonical role -> (parent role, world position in a T-pose: metres, Z-up, facing -Y, left = +X)
_L = {
    "Hips": (None, (0, 0, 0.95)),
    "LHipJoint": ("Hips", (0.03, 0, 0.93)), "LeftUpLeg": ("LHipJoint", (0.09, 0, 0.90)),
    "LeftLeg": ("LeftUpLeg", (0.09, 0.01, 0.48)), "LeftFoot": ("LeftLeg", (0.09, 0, 0.08)),
    "LeftToeBase": ("LeftFoot", (0.09, -0.13, 0.02)),
    "LowerBack": ("Hips", (0, 0, 1.02)), "Spine": ("LowerBack", (0, 0, 1.15)), "Spine1": ("Spine", (0, 0, 1.30)),
    "Neck": ("Spine1", (0, 0, 1.45)), "Neck1": ("Neck", (0, 0, 1.52)), "Head": ("Neck1", (0, 0, 1.60)),
    "LeftShoulder": ("Spine1", (0.03, 0, 1.42)), "LeftArm": ("LeftShoulder", (0.17, 0, 1.42)),
    "LeftForeArm": ("LeftArm", (0.45, 0.01, 1.42)), "LeftHand": ("LeftForeArm", (0.70, 0, 1.42)),
    "LeftFingerBase": ("LeftHand", (0.72, 0, 1.42)), "LeftHandIndex1": ("LeftFingerBase", (0.78, 0, 1.42)),
    "LThumb": ("LeftHand", (0.72, -0.03, 1.42)),
}
END = {"LeftToeBase": (0, -0.05, 0), "Head": (0, 0, 0.15), "LeftHandIndex1": (0.04, 0, 0), "LThumb": (0.03, -0.03, 0),
       "LeftFoot": (0, -0.15, -0.06), "LeftHand": (0.1, 0, 0)}


def _mirror(role: str) -> str:
    return role.replace("Left", "Right").replace("LHip", "RHip").replace("LThumb", "RThumb")


ROLES = dict(_L)
for _r, (_p, _x) in _L.items():
    if _mirror(_r) != _r:
        ROLES[_mirror(_r)] = (_mirror(_p) if _p else None, (-_x[0], _x[1], _x[2]))
ENDS = {**END, **{_mirror(r): (-e[0], e[1], e[2]) for r, e in END.items()}}


def sided(table: dict[str, str]) -> dict[str, str]:
    """Roles written for the left side, names with {s} {S} {side} {Side} placeholders, for both sides."""
    out = {}
    for role, name in table.items():
        if "{" not in name:
            out[role] = name
            continue
        for side, s, S, full, Full in (("Left", "l", "L", "left", "Left"), ("Right", "r", "R", "right", "Right")):
            r = role if side == "Left" else _mirror(role)
            out[r] = name.format(s=s, S=S, side=full, Side=Full)
    return out


class Rig:
    """A synthetic skeleton: rows of (name, parent name, world position, End Site offset or None)."""

    def __init__(self, names: dict[str, str]):
        self.rows: dict[str, list] = {}
        for role, (parent, pos) in ROLES.items():  # parents come first in ROLES
            if role not in names:
                continue
            while parent is not None and parent not in names:
                parent = ROLES[parent][0]
            has_child = any(ROLES[r][0] == role for r in names if r != role)
            end = ENDS.get(role) if not has_child else None
            self.rows[names[role]] = [names[parent] if parent else None, np.array(pos, float), end]

    def add(self, name, parent, pos, end=None, above=None):
        """A joint under ``parent``; with ``above``, inserted between ``parent`` and that child."""
        row = [parent, np.array(pos, float), end]
        if parent is None:  # a new root
            root = next(n for n, r in self.rows.items() if r[0] is None)
            self.rows = {name: row, **self.rows}
            self.rows[root][0] = name
            return self
        self.rows[name] = row
        if above is not None:
            self.rows[above][0] = name
        return self

    def add_sided(self, name, parent, pos, end=None, above=None):
        for side, s, S, full, Full in (("Left", "l", "L", "left", "Left"), ("Right", "r", "R", "right", "Right")):
            f = dict(s=s, S=S, side=full, Side=Full)
            x = np.array(pos, float) * ([1, 1, 1] if side == "Left" else [-1, 1, 1])
            e = None if end is None else np.array(end, float) * ([1, 1, 1] if side == "Left" else [-1, 1, 1])
            self.add(name.format(**f), parent.format(**f), x, e, above.format(**f) if above else None)
        return self

    def skeleton(self) -> Skeleton:
        order, placed = [], set()
        while len(order) < len(self.rows):  # parents before children
            for n, (p, _, _) in self.rows.items():
                if n not in placed and (p is None or p in placed):
                    order.append(n)
                    placed.add(n)
        idx = {n: i for i, n in enumerate(order)}
        parents = [-1 if self.rows[n][0] is None else idx[self.rows[n][0]] for n in order]
        pos = np.array([self.rows[n][1] for n in order])
        offsets = np.array([pos[i] - (pos[p] if p >= 0 else 0) for i, p in enumerate(parents)])
        ends = {idx[n]: np.array(r[2], float) for n, r in self.rows.items() if r[2] is not None}
        return Skeleton(order, parents, offsets, None, ends)


UNITY = sided({
    "Hips": "Hips", "LeftUpLeg": "{Side}UpperLeg", "LeftLeg": "{Side}LowerLeg", "LeftFoot": "{Side}Foot",
    "LeftToeBase": "{Side}Toes", "LowerBack": "Spine", "Spine": "Chest", "Spine1": "UpperChest", "Neck": "Neck",
    "Head": "Head", "LeftShoulder": "{Side}Shoulder", "LeftArm": "{Side}UpperArm", "LeftForeArm": "{Side}LowerArm",
    "LeftHand": "{Side}Hand", "LeftHandIndex1": "{Side}MiddleProximal", "LThumb": "{Side}ThumbProximal"})
RIGIFY = sided({
    "Hips": "spine", "LeftUpLeg": "thigh.{S}", "LeftLeg": "shin.{S}", "LeftFoot": "foot.{S}", "LeftToeBase": "toe.{S}",
    "LowerBack": "spine.001", "Spine": "spine.002", "Spine1": "spine.003", "Neck": "spine.004", "Neck1": "spine.005",
    "Head": "spine.006", "LeftShoulder": "shoulder.{S}", "LeftArm": "upper_arm.{S}", "LeftForeArm": "forearm.{S}",
    "LeftHand": "hand.{S}", "LeftHandIndex1": "f_middle.01.{S}", "LThumb": "thumb.01.{S}"})
HUMANIK = sided({
    "Hips": "Hips", "LeftUpLeg": "{Side}UpLeg", "LeftLeg": "{Side}Leg", "LeftFoot": "{Side}Foot",
    "LeftToeBase": "{Side}ToeBase", "LowerBack": "Spine", "Spine": "Spine1", "Spine1": "Spine2", "Neck": "Neck",
    "Head": "Head", "LeftShoulder": "{Side}Shoulder", "LeftArm": "{Side}Arm", "LeftForeArm": "{Side}ForeArm",
    "LeftHand": "{Side}Hand", "LeftHandIndex1": "{Side}HandMiddle1", "LThumb": "{Side}HandThumb1"})
ISB = sided({  # l_hip / l_knee style; no toes
    "Hips": "pelvis", "LeftUpLeg": "{s}_hip", "LeftLeg": "{s}_knee", "LeftFoot": "{s}_ankle", "LowerBack": "spine_01",
    "Spine": "spine_02", "Spine1": "chest", "Neck": "neck", "Head": "head", "LeftShoulder": "{s}_clavicle",
    "LeftArm": "{s}_shoulder", "LeftForeArm": "{s}_elbow", "LeftHand": "{s}_wrist"})
UNREAL = sided({
    "Hips": "pelvis", "LeftUpLeg": "thigh_{s}", "LeftLeg": "calf_{s}", "LeftFoot": "foot_{s}",
    "LeftToeBase": "ball_{s}",
    "LowerBack": "spine_01", "Spine": "spine_02", "Spine1": "spine_03", "Neck": "neck_01", "Head": "head",
    "LeftShoulder": "clavicle_{s}", "LeftArm": "upperarm_{s}", "LeftForeArm": "lowerarm_{s}", "LeftHand": "hand_{s}",
    "LeftHandIndex1": "middle_01_{s}", "LThumb": "thumb_01_{s}"})
BIPED = sided({
    "Hips": "Bip01 Pelvis", "LeftUpLeg": "Bip01 {S} Thigh", "LeftLeg": "Bip01 {S} Calf", "LeftFoot": "Bip01 {S} Foot",
    "LeftToeBase": "Bip01 {S} Toe0", "LowerBack": "Bip01 Spine", "Spine": "Bip01 Spine1", "Spine1": "Bip01 Spine2",
    "Neck": "Bip01 Neck", "Head": "Bip01 Head", "LeftShoulder": "Bip01 {S} Clavicle", "LeftArm": "Bip01 {S} UpperArm",
    "LeftForeArm": "Bip01 {S} Forearm", "LeftHand": "Bip01 {S} Hand", "LeftHandIndex1": "Bip01 {S} Finger1"})


def unity():
    r = Rig(UNITY)
    r.add_sided("{Side}IndexProximal", "{Side}Hand", (0.78, -0.02, 1.42), (0.03, 0, 0))
    r.add_sided("{Side}MiddleIntermediate", "{Side}MiddleProximal", (0.81, 0, 1.42), (0.03, 0, 0))
    r.add("LeftEye", "Head", (0.03, -0.08, 1.66), (0, -0.01, 0)).add("RightEye", "Head", (-0.03, -0.08, 1.66))
    return r.add("Jaw", "Head", (0, -0.03, 1.62), (0, -0.08, -0.03)), UNITY


def rigify():
    r = Rig(RIGIFY)
    r.add_sided("heel.02.{S}", "foot.{S}", (0.09, 0.05, 0.0), (0.04, 0, 0))
    r.add_sided("f_index.01.{S}", "hand.{S}", (0.77, -0.02, 1.42), (0.04, 0, 0))
    r.add_sided("f_middle.02.{S}", "f_middle.01.{S}", (0.81, 0, 1.42), (0.03, 0, 0))
    r.add_sided("breast.{S}", "spine.003", (0.1, -0.1, 1.30), (0, -0.08, 0))
    r.add_sided("pelvis.{S}", "spine", (0.02, 0, 0.96), (0.1, -0.05, 0.05))
    return r, RIGIFY


def rigify_deform():
    """Rigify's deform bones: DEF- prefixes and thighs, shins, upper arms and forearms split in two."""
    names = {role: "DEF-" + n for role, n in RIGIFY.items()}
    r = Rig(names)
    for bone, child, mid in (("thigh", "shin", (0.09, 0.005, 0.69)), ("shin", "foot", (0.09, 0.005, 0.28)),
                             ("upper_arm", "forearm", (0.31, 0.005, 1.42)), ("forearm", "hand", (0.57, 0.005, 1.42))):
        r.add_sided(f"DEF-{bone}.{{S}}.001", f"DEF-{bone}.{{S}}", mid, above=f"DEF-{child}.{{S}}")
    return r, names


def humanik():
    r = Rig(HUMANIK).add("Reference", None, (0, 0, 0))
    for bone, mid in (("UpLeg", (0.09, 0, 0.7)), ("Leg", (0.09, 0, 0.3)), ("Arm", (0.3, 0, 1.42)),
                      ("ForeArm", (0.58, 0, 1.42))):
        r.add_sided(f"{{Side}}{bone}Roll", f"{{Side}}{bone}", mid)
    r.add_sided("{Side}HandIndex1", "{Side}Hand", (0.77, -0.02, 1.42), (0.03, 0, 0))
    r.add_sided("{Side}HandMiddle2", "{Side}HandMiddle1", (0.82, 0, 1.42), (0.03, 0, 0))
    r.add_sided("{Side}HandThumb2", "{Side}HandThumb1", (0.74, -0.05, 1.42), (0.02, -0.02, 0))
    return r.add("HeadTop_End", "Head", (0, 0, 1.78)), HUMANIK


def isb_one_toe():
    """l_hip / l_knee names, end joints, and a toe on the left foot only."""
    names = dict(ISB, LeftToeBase="l_toe")
    r = Rig(names)
    r.add("head_end", "head", (0, 0, 1.77))
    r.add_sided("{s}_hand_end", "{s}_wrist", (0.80, 0, 1.42))
    return r, names


def mixamo():
    names = {role: "mixamorig:" + n for role, n in HUMANIK.items()}  # Mixamo's names are HumanIK's
    r = Rig(names)
    r.add("mixamorig:HeadTop_End", "mixamorig:Head", (0, 0, 1.78))
    r.add_sided("mixamorig:{Side}Toe_End", "mixamorig:{Side}ToeBase", (0.09, -0.18, 0.02))
    r.add_sided("mixamorig:{Side}HandIndex1", "mixamorig:{Side}Hand", (0.77, -0.02, 1.42), (0.03, 0, 0))
    r.add_sided("mixamorig:{Side}HandMiddle2", "mixamorig:{Side}HandMiddle1", (0.82, 0, 1.42))
    r.add_sided("mixamorig:{Side}HandMiddle3", "mixamorig:{Side}HandMiddle2", (0.85, 0, 1.42))
    return r, names


def unreal():
    r = Rig(UNREAL).add("root", None, (0, 0, 0))
    for bone, mid in (("thigh", (0.09, 0, 0.7)), ("calf", (0.09, 0, 0.3)), ("upperarm", (0.3, 0, 1.42)),
                      ("lowerarm", (0.58, 0, 1.42))):
        r.add_sided(f"{bone}_twist_01_{{s}}", f"{bone}_{{s}}", mid)
    r.add_sided("index_01_{s}", "hand_{s}", (0.77, -0.02, 1.42), (0.03, 0, 0))
    r.add("ik_foot_root", "root", (0, 0, 0)).add_sided("ik_foot_{s}", "ik_foot_root", (0.09, 0, 0.08))
    r.add("ik_hand_root", "root", (0, 0, 0)).add("ik_hand_gun", "ik_hand_root", (-0.7, 0, 1.42))
    r.add_sided("ik_hand_{s}", "ik_hand_gun", (0.7, 0, 1.42))
    return r, UNREAL


def biped():
    """3ds Max Biped: spaces in names, the clavicles hang off the neck, an in-line calf twist, Nub end joints."""
    r = Rig(BIPED).add("Bip01", None, (0, 0, 0.95))
    for s in "LR":
        r.rows[f"Bip01 {s} Clavicle"][0] = "Bip01 Neck"
    r.add_sided("Bip01 {S} CalfTwist", "Bip01 {S} Calf", (0.09, 0.01, 0.2), above="Bip01 {S} Foot")
    r.add("Bip01 HeadNub", "Bip01 Head", (0, 0, 1.78))
    r.add_sided("Bip01 {S} Toe0Nub", "Bip01 {S} Toe0", (0.09, -0.18, 0.02))
    r.add_sided("Bip01 {S} Finger1Nub", "Bip01 {S} Finger1", (0.82, 0, 1.42))
    return r, BIPED


STYLES = {"unity": unity, "rigify": rigify, "rigify_deform": rigify_deform, "humanik": humanik,
          "isb_one_toe": isb_one_toe, "mixamo": mixamo, "unreal": unreal, "biped": biped}


@pytest.mark.parametrize("style", list(STYLES))
def test_synthetic_rigs_map_to_the_right_joints(style):
    rig, expected = STYLES[style]()
    hm = map_skeleton(rig.skeleton())
    assert hm.ok, hm.report()
    assert hm.joints == expected, hm.report()
    assert {m.target: m.source for m in hm.matches} == hm.joints
    assert set(hm.missing).isdisjoint(hm.joints) and not set(hm.missing) & set(REQUIRED)


def test_mixamo_agrees_with_the_built_in_map():
    rig, _ = mixamo()
    sk = rig.skeleton()
    assert map_skeleton(sk).joints == resolve_map(sk.names)[1]


def test_how_each_joint_was_found_is_reported():
    hm = map_skeleton(rigify()[0].skeleton())
    how = {m.target: m.how for m in hm.matches}
    assert how["LeftUpLeg"] == "name" and how["LeftShoulder"] == "name"
    assert how["Head"] == "topology" and how["Neck"] == "topology"  # spine.006, spine.004: found by place alone
    text = hm.report()
    assert re.search(r"LeftLeg\s+shin\.L\s+name", text) and re.search(r"Head\s+spine\.006\s+topology", text)
    assert "note: limb ends from the hierarchy" in text and "sides of the legs from names" in text
    assert hm.to_json()["how"]["Head"] == "topology"


def test_sides_come_from_the_rest_pose_without_side_names():
    # names that say what each joint is but not its side; the left limbs are at +x in the BVH convention
    names = sided({"Hips": "hips", "LeftUpLeg": "thigh_{side}", "LeftLeg": "shin_{side}", "LeftFoot": "foot_{side}",
                   "LowerBack": "spine", "Spine1": "chest", "Neck": "neck", "Head": "head",
                   "LeftArm": "upperarm_{side}", "LeftForeArm": "forearm_{side}", "LeftHand": "hand_{side}"})
    names = {r: n.replace("_left", "_a").replace("_right", "_b") for r, n in names.items()}
    anon = Rig(names).skeleton()
    assert all(name_side(n) is None for n in anon.names)
    hm = map_skeleton(anon)
    assert hm.joints == names, hm.report()
    assert any("rest-pose" in n for n in hm.notes)
    mirrored = Skeleton(anon.names, anon.parents, anon.offsets * [-1, 1, 1], None,
                        {j: e * [-1, 1, 1] for j, e in anon.end_sites.items()})
    assert map_skeleton(mirrored).joints["LeftFoot"] == "foot_b"


def test_name_words():
    assert name_words("mixamorig:LeftUpLeg") == ("left", "up", "leg")
    assert name_words("CC_Base_L_Thigh") == ("cc", "base", "l", "thigh")
    assert name_words("upperarm_l") == ("upper", "arm", "l")
    assert name_words("lShldr") == ("l", "shldr") and name_words("lhand") == ("l", "hand")
    assert name_words("lowerback") == ("lower", "back") and name_side("lowerback") is None
    assert name_words("DEF-thigh.L.001") == ("def", "thigh", "l", "001")
    assert [name_side(n) for n in ("thigh.R", "RightArm", "r_knee", "Bip01 L Foot", "LHipJoint", "root")] == \
        ["Right", "Right", "Right", "Left", "Left", None]


def test_a_chain_is_not_humanoid():
    sk = Skeleton([f"joint{i}" for i in range(5)], [-1, 0, 1, 2, 3], [[0, 0, 1]] + [[0, 0, 0.2]] * 4)
    hm = map_skeleton(sk)
    assert not hm.ok and hm.missing_required == REQUIRED
    with pytest.raises(InputError) as err:
        hm.require("chain.bvh")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("chain.bvh: skeleton: cannot retarget")
    assert "LeftUpLeg" in msg and "RightHand" in msg and "limb end" in msg


def test_a_missing_arm_is_named():
    arm = {"LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftHandIndex1", "LThumb"}
    hm = map_skeleton(Rig({r: n for r, n in HUMANIK.items() if r not in arm}).skeleton())
    assert hm.missing_required == ["LeftArm", "LeftForeArm", "LeftHand"], hm.report()
    with pytest.raises(InputError, match="could not place LeftArm, LeftForeArm, LeftHand"):
        hm.require("one_arm.bvh")


def test_map_humanoid_takes_names_parents_and_offsets():
    sk = unity()[0].skeleton()
    hm = map_humanoid(sk.names, sk.parents, sk.offsets, end_sites=sk.end_sites)
    assert hm.joints == map_skeleton(sk).joints


# ------------------------------------------------------------------------------------------------ real data
def _bvh_skeleton(path) -> Skeleton:
    """The skeleton of a BVH file without its motion (fast): the HIERARCHY and an empty MOTION block."""
    opener = gzip.open if str(path).endswith(".gz") else open
    head = []
    with opener(path, "rt") as fh:
        for line in fh:
            if line.strip().upper() == "MOTION":
                break
            head.append(line)
    return _read_text("".join(head) + "MOTION\nFrames: 0\nFrame Time: 0.008333\n").skeleton


def _read_text(text: str):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "h.bvh"
        p.write_text(text)
        return read_bvh(p)


def _families(root):
    bvh = sorted(root.glob("bvh/*/*.bvh")) + sorted(root.glob("motion-extra/*/*/*.bvh.gz"))
    asf = sorted(root.glob("motion-extra/**/*.asf"))
    return [(p, _bvh_skeleton(p)) for p in bvh] + [(p, read_asf_skeleton(p)) for p in asf]


def read_asf_skeleton(path):
    from occlu.formats.asf import read_asf
    return read_asf(path).skeleton()


@pytest.fixture(scope="module")
def real_skeletons(shared_data):
    found = _families(shared_data)
    if not found:
        pytest.skip(f"no BVH or ASF files under {shared_data}")
    return found


def test_every_real_family_maps_as_its_built_in_map(real_skeletons):
    families = set()
    for path, sk in real_skeletons:
        family, builtin, _ = resolve_map(sk.names, path=str(path))
        hm = map_skeleton(sk)
        assert hm.joints == builtin, f"{path}: {hm.report()}"
        families.add(family)
    assert families


def test_every_real_family_maps_with_its_names_erased(real_skeletons):
    """Topology alone (names j0, j1 ...): the required joints are the built-in map's."""
    seen = set()
    for path, sk in real_skeletons:
        if tuple(sk.names) in seen:
            continue
        seen.add(tuple(sk.names))
        builtin = resolve_map(sk.names)[1]
        anon = [f"j{i}" for i in range(sk.num_joints)]
        hm = map_humanoid(anon, sk.parents, sk.offsets, end_sites=sk.end_sites)
        got = {c: sk.names[int(s[1:])] for c, s in hm.joints.items()}
        assert {c: got.get(c) for c in REQUIRED} == {c: builtin[c] for c in REQUIRED}, f"{path}: {hm.report()}"


def test_the_bodies_and_smpl_skeletons_map_as_their_built_in_maps(tmp_path):
    """The bank body (anny cmu_mb, A-pose rest rotations) and SMPL / SMPL-H: every joint the built-in map names
    (SMPL-H has fingers the built-in smpl map leaves out; the automatic one finds them too)."""
    import smpl_synth
    from occlu.body.bank import load_body
    from occlu.body.smpl import load_smpl_body

    skeletons = [load_body(0).skeleton]
    for hands in (False, True):
        model = smpl_synth.write_npz(tmp_path / f"smpl{int(hands)}.npz", smpl_synth.make_model(hands=hands))
        skeletons.append(load_smpl_body(model).skeleton)
    for sk in skeletons:
        builtin = resolve_map(sk.names)[1]
        hm = map_skeleton(sk)
        assert {c: hm.joints.get(c) for c in builtin} == builtin, hm.report()
    assert hm.joints["LeftHandIndex1"] == "left_middle1" and hm.joints["LThumb"] == "left_thumb1"


# ------------------------------------------------------------------------------------------------ retargeting
RENAME = {  # the built-in CMU skeleton in names no built-in map knows
    "Hips": "pelvis", "LHipJoint": "hip_joint.L", "LeftUpLeg": "thigh.L", "LeftLeg": "shin.L", "LeftFoot": "foot.L",
    "LeftToeBase": "toe.L", "LowerBack": "spine", "Spine": "spine.001", "Spine1": "chest", "Neck": "neck",
    "Neck1": "neck.001", "Head": "head", "LeftShoulder": "shoulder.L", "LeftArm": "upper_arm.L",
    "LeftForeArm": "forearm.L", "LeftHand": "hand.L", "LeftFingerBase": "palm.L", "LeftHandIndex1": "f_index.01.L",
    "LThumb": "thumb.01.L"}
RENAME.update({_mirror(k): v.replace(".L", ".R") for k, v in RENAME.items() if v.endswith(".L")})


def _renamed(motion: Motion) -> Motion:
    sk = motion.skeleton
    new = Skeleton([RENAME[n] for n in sk.names], sk.parents, sk.offsets, sk.rest_rotations, sk.end_sites)
    return Motion(new, motion.rotations, motion.root_translation, motion.fps, motion.local_translations,
                  name=motion.name)


def test_a_renamed_skeleton_retargets_like_the_original():
    from occlu.body.bank import load_body

    m = builtin_motion("walk").slice(0, 40)
    body = load_body(0).skeleton
    ref, ref_info = retarget(m, body)
    out, info = retarget(_renamed(m), body, path="renamed.bvh")
    assert ref_info.source_family == "cmu_mb" and ref_info.auto_map is None
    assert info.source_family == "auto" and info.auto_map is not None and info.auto_map.ok
    assert info.mapped == {t: RENAME[s] for t, s in ref_info.mapped.items()}
    np.testing.assert_allclose(out.joint_positions(), ref.joint_positions(), atol=1e-9)
    fam, joints, _, auto = source_joint_map(m.skeleton, "auto")
    assert fam == "auto" and joints == resolve_map(m.skeleton.names)[1] and auto.ok


def test_generate_on_a_renamed_bvh_puts_the_markers_where_the_original_does(tmp_path):
    m = builtin_motion("walk").slice(0, 48)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_bvh(tmp_path / "a" / "walk.bvh", m)
    write_bvh(tmp_path / "b" / "walk.bvh", _renamed(m))
    runner = CliRunner()
    markers = []
    for d in ("a", "b"):
        out = tmp_path / f"{d}.h5"
        r = runner.invoke(main, ["generate", "--motions", str(tmp_path / d / "walk.bvh"), "--fps", "30",
                                 "--occlusion", "random", "--out", str(out), "-q"])
        assert r.exit_code == 0, r.output
        with h5py.File(out) as f:
            markers.append(f["markers"][:])
    assert markers[0].shape == markers[1].shape and markers[0].size
    np.testing.assert_allclose(markers[1], markers[0], atol=1e-5)
    r = runner.invoke(main, ["map-joints", str(tmp_path / "b" / "walk.bvh")])
    assert r.exit_code == 0 and "automatic humanoid mapping" in r.output
    assert re.search(r"LeftUpLeg\s+thigh\.L\s+name", r.output), r.output


def test_generate_on_a_non_humanoid_bvh_is_one_line_and_exit_2(tmp_path):
    sk = Skeleton([f"joint{i}" for i in range(5)], [-1, 0, 1, 2, 3], [[0, 0, 1]] + [[0, 0, 0.2]] * 4,
                  None, {4: np.array([0, 0, 0.1])})
    chain = Motion(sk, np.broadcast_to(np.eye(3), (10, 5, 3, 3)).copy(), np.tile([0, 0, 1.0], (10, 1)), 30.0)
    write_bvh(tmp_path / "chain.bvh", chain)
    out = tmp_path / "chain.h5"
    r = CliRunner().invoke(main, ["generate", "--motions", str(tmp_path / "chain.bvh"), "--occlusion", "random",
                                  "--out", str(out), "-q"])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    err = [ln for ln in lines if ln.startswith("error:")]
    assert len(err) == 1 and "chain.bvh: skeleton: cannot retarget" in err[0] and "LeftUpLeg" in err[0], r.output
    assert not out.exists()
    r = CliRunner().invoke(main, ["map-joints", str(tmp_path / "chain.bvh")])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "could not place" in r.output
