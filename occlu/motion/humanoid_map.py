"""Automatic humanoid joint mapping: find the canonical joints (``occlu.motion.retarget_maps.CANONICAL``, the CMU BVH
hierarchy) in a skeleton that no built-in map names, from its joint names and the shape of its hierarchy, the way
Blender's and Unity's humanoid mappers do.

1. **Names.** Each name is cut into words: a namespace (``mixamorig:``) or DAG path is dropped, then it is split at
   separators (``_ . - space``), at camelCase humps and at digits, and glued words are segmented against a body-part
   vocabulary (``upperarm`` -> upper arm, ``lhand`` -> l hand, ``lowerback`` -> lower back). A word ``left``/``l``
   or ``right``/``r`` (prefix or suffix: ``LeftArm``, ``l_hip``, ``hand_R``, ``thigh.L``, ``CC_Base_L_Calf``,
   ``lShldr``) gives the side. Joints named as helpers (twist, roll, share, IK, pole, end/nub/site, eyes, jaw,
   tongue, breast ...) are left out of the limb search unless a hand, foot or head hangs below them.
2. **Limb ends.** The five ends -- two feet, two hands, a head -- come from names where the skeleton names them
   (``Foot``/``Ankle``, ``Hand``/``Wrist``, ``Head``; the one closest to the root wins, so ``left_ankle`` is the foot
   of an SMPL skeleton and its ``left_foot`` the toe), otherwise from the hierarchy: the leaves of the tree once
   branches shorter than a tenth of the skeleton's span (fingers, toes, eyes) are dropped, grouped at their common
   ancestor into one group of three (the arms and the head: the head is the shortest of them) and the legs.
3. **Chains.** The hips are the common ancestor of the legs and the upper body, the chest (``Spine1``) the joint
   where the arms and the head meet. Along each leg from the hips: the foot, then upwards the knee (``Leg``), the
   thigh (``UpLeg``) and a pelvis bone (``LHipJoint``) if one is left; along each arm from the chest: the hand, the
   forearm, the upper arm and a clavicle (``LeftShoulder``) if one is left. Each step takes the nearest joint above
   whose name fits the slot (Thigh/UpLeg/UpperLeg/Femur/Hip, Shin/Calf/Knee/Leg/LowerLeg, ForeArm/LowerArm/Elbow,
   Arm/UpperArm/Shldr, Clavicle/Collar/Shoulder ...), else the nearest joint (helpers skipped). Unnamed limbs are
   split geometrically: from the tip, past the short bones of hand or foot, the first bone at least half as long as
   the limb's longest is the forearm or shin, the bone before it the upper arm or thigh; an unnamed head is where
   its chain branches (eyes, jaw), else its top. The spine between hips and chest gives ``LowerBack``, ``Spine`` (the middle one) and ``Spine1``; the joints between chest and head give
   ``Neck`` and ``Neck1``. Toes are the foot's toe-named (else main) child; the hand's middle (else only or longest)
   finger is ``LeftHandIndex1``, behind a ``LeftFingerBase`` where the hand has a single finger-base child, and its
   thumb-named child ``LThumb`` (unnamed: the finger pointing furthest from the main one).
4. **Sides** from the names along each chain; without them from the rest pose: the limb further along
   ``up x forward`` (up: hips to head; forward: the toes, else the BVH convention -Y) is the left one.

:func:`map_humanoid` returns a :class:`HumanoidMap`: the map, how each joint was found (``name``: its name fits
where it sits; ``topology``: found by its place in the hierarchy alone), the canonical joints it could not place and
why. :meth:`HumanoidMap.require` raises the one-line :class:`~occlu.core.errors.InputError`.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from occlu.core.errors import InputError
from occlu.motion.retarget_maps import CANONICAL, REQUIRED

#: the fraction of the skeleton's span below which a side branch (finger, toe, eye) is not a limb
MINOR_BRANCH = 0.1

# ------------------------------------------------------------------------------------------------ names
_HELPER = frozenset({
    "twist", "roll", "share", "sharebone", "helper", "ik", "pole", "target", "nub", "end", "site", "corrective",
    "adjust", "ctrl", "control", "mch", "eye", "eyes", "eyeball", "eyelid", "lid", "jaw", "tongue", "teeth", "tooth",
    "lip", "lips", "brow", "cheek", "nose", "ear", "mouth", "facial", "face", "breast", "chestbreast", "prop",
    "weapon", "dummy", "null", "attach", "socket", "cloth", "skirt", "hair", "heel", "forehead", "top", "tip",
    "bend", "offset", "aux", "ribs",
})
_FINGER = frozenset({"thumb", "index", "middle", "mid", "ring", "pinky", "little", "finger", "fingers", "pollex",
                     "digit", "fing"})
_TOE = frozenset({"toe", "toes", "ball", "toebase"})
_SPINE = frozenset({"spine", "chest", "back", "waist", "abdomen", "abs", "torso", "thorax", "belly", "lumbar",
                    "thoracic", "stomach", "trunk"})
_VOCAB = frozenset(_HELPER | _FINGER | _TOE | _SPINE | {
    "left", "right", "upper", "lower", "up", "low", "fore", "arm", "leg", "hand", "foot", "feet", "base", "hip",
    "hips", "pelvis", "root", "neck", "head", "shoulder", "shldr", "clavicle", "clav", "collar", "scapula", "thigh",
    "shin", "calf", "knee", "ankle", "elbow", "wrist", "femur", "tibia", "humerus", "radius", "ulna", "joint", "bone",
    "buttock", "palm", "metacarpal", "crus", "upleg", "forearm", "def", "bip", "proximal", "intermediate", "distal",
})
_SIDE_WORDS = {"left": "Left", "l": "Left", "right": "Right", "r": "Right"}
_WORD_RE = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+")


@lru_cache(maxsize=4096)
def _segment(word: str) -> tuple[str, ...]:
    """A lowercase word as vocabulary words (``upperarm`` -> upper, arm; ``lhand`` -> l, hand); a single-letter
    side only first or last. Unsegmentable words stay whole."""
    if word in _VOCAB or word.isdigit() or len(word) < 2:
        return (word,)
    n = len(word)
    best: list[tuple[str, ...] | None] = [None] * (n + 1)
    best[0] = ()
    for i in range(n):
        if best[i] is None:
            continue
        for j in range(i + 1, n + 1):
            piece = word[i:j]
            ok = piece in _VOCAB or (piece in ("l", "r") and (i == 0 or j == n))
            if ok and (best[j] is None or len(best[i]) + 1 < len(best[j])):
                best[j] = best[i] + (piece,)
    return best[n] if best[n] is not None else (word,)


@lru_cache(maxsize=4096)
def name_words(name: str) -> tuple[str, ...]:
    """The lowercase words of a joint name (namespace dropped, split at separators, camelCase, digits and glued
    vocabulary words): ``mixamorig:LeftUpLeg`` -> left, up, leg; ``CC_Base_L_Thigh`` -> cc, base, l, thigh."""
    base = re.split(r"[:|]", name)[-1]
    out: list[str] = []
    for part in re.split(r"[\s_.\-]+", base):
        for w in _WORD_RE.findall(part):
            out += _segment(w.lower())
    return tuple(out)


def name_side(name: str) -> str | None:
    """'Left', 'Right' or None, from a side word in the name."""
    sides = {_SIDE_WORDS[w] for w in name_words(name) if w in _SIDE_WORDS}
    return sides.pop() if len(sides) == 1 else None


def _body_words(name: str) -> frozenset[str]:
    return frozenset(w for w in name_words(name) if w not in _SIDE_WORDS and not w.isdigit())


def is_helper(name: str) -> bool:
    """Named as a non-limb joint: twist/roll/share bones, IK and pole targets, end joints, face, props ..."""
    return bool(_body_words(name) & _HELPER)


def _has(w: frozenset, *alternatives) -> bool:
    """True when ``w`` holds every word of any alternative (a word or a tuple of words)."""
    return any(all(x in w for x in ((a,) if isinstance(a, str) else a)) for a in alternatives)


def _is_head(w):
    return "head" in w and not (w & _HELPER)


def _is_hand(w):
    return _has(w, "hand", "wrist") and not (w & _FINGER) and not (w & _HELPER)


def _is_foot(w):
    return _has(w, "foot", "feet", "ankle") and not (w & _TOE) and not (w & _HELPER)


# name patterns that confirm a joint in a slot (side words removed)
_SLOT_WORDS = {
    "Hips": lambda w: _has(w, "hips", "pelvis", "root", "hip") and not _has(w, "joint"),
    "HipJoint": lambda w: _has(w, ("hip", "joint"), "buttock", "pelvis", "hip"),
    "UpLeg": lambda w: _has(w, "thigh", "femur", "upleg", ("up", "leg"), ("upper", "leg"))
    or ("hip" in w and "joint" not in w),
    "Leg": lambda w: _has(w, "shin", "calf", "knee", "tibia", "crus", ("lower", "leg"), ("low", "leg"))
    or ("leg" in w and not _has(w, "up", "upper")),
    "Foot": _is_foot,
    "ToeBase": lambda w: bool(w & _TOE),
    "Spine": lambda w: bool(w & _SPINE),
    "Neck": lambda w: "neck" in w,
    "Head": _is_head,
    "Shoulder": lambda w: _has(w, "clavicle", "clav", "collar", "shoulder", "scapula"),
    "Arm": lambda w: _has(w, "humerus", "shldr", ("upper", "arm"), ("up", "arm"))
    or ("arm" in w and not _has(w, "fore", "lower", "low")),
    "ForeArm": lambda w: _has(w, "forearm", "elbow", "radius", "ulna", ("fore", "arm"), ("lower", "arm"),
                              ("low", "arm")),
    "Hand": _is_hand,
    "FingerBase": lambda w: _has(w, ("finger", "base"), "hand", "palm", "metacarpal"),
    "HandIndex1": lambda w: bool(w & _FINGER) and not _has(w, "thumb", "pollex"),
    "Thumb": lambda w: _has(w, "thumb", "pollex"),
}


def _slot(canon: str) -> str:
    """The slot pattern key of a canonical joint name (LeftUpLeg -> UpLeg, RThumb -> Thumb ...)."""
    for prefix in ("Left", "Right"):
        if canon.startswith(prefix):
            canon = canon[len(prefix):]
    canon = {"LHipJoint": "HipJoint", "RHipJoint": "HipJoint", "LThumb": "Thumb", "RThumb": "Thumb",
             "LowerBack": "Spine", "Spine1": "Spine", "Neck1": "Neck"}.get(canon, canon)
    return canon


def _side_canon(side: str, part: str) -> str:
    """Canonical name of a sided part: ('Left', 'UpLeg') -> LeftUpLeg, ('Right', 'HipJoint') -> RHipJoint."""
    if part in ("HipJoint", "Thumb"):
        return side[0] + part
    return side + part


# ------------------------------------------------------------------------------------------------ result
@dataclass(frozen=True)
class JointMatch:
    target: str  # canonical joint
    source: str  # the skeleton's joint
    how: str  # "name": its name fits the place it was found in; "topology": found by its place alone


@dataclass
class HumanoidMap:
    """What :func:`map_humanoid` found. ``joints``: canonical name -> source joint name (what the retargeting
    uses); ``matches``: the same with how each was found; ``missing``: canonical joints not placed (required
    ones make the skeleton unusable); ``notes``: how the limbs and sides were found, or why they were not."""

    joints: dict[str, str]
    matches: list[JointMatch]
    missing: list[str]
    notes: list[str] = field(default_factory=list)
    problem: str = ""  # why required joints are missing (empty when none is)

    @property
    def ok(self) -> bool:
        return not self.missing_required

    @property
    def missing_required(self) -> list[str]:
        return [c for c in REQUIRED if c not in self.joints]

    def report(self) -> str:
        """A readable table: target joint, source joint, how it was found; then notes and what is not placed."""
        width = max([len(m.target) for m in self.matches] + [6])
        swidth = max([len(m.source) for m in self.matches] + [6])
        lines = [f"{'target':<{width}}  {'source':<{swidth}}  how"]
        lines += [f"{m.target:<{width}}  {m.source:<{swidth}}  {m.how}" for m in self.matches]
        if self.missing:
            lines.append("not placed: " + ", ".join(self.missing))
        lines += [f"note: {n}" for n in self.notes]
        if self.problem:
            lines.append(f"problem: {self.problem}")
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {"joints": dict(self.joints), "how": {m.target: m.how for m in self.matches},
                "missing": list(self.missing), "missing_required": self.missing_required, "notes": list(self.notes),
                "problem": self.problem}

    def require(self, path=None, builtin_tried: bool = True) -> "HumanoidMap":
        """``self`` when every required joint was placed, else a one-line InputError (``path: skeleton: ...``)
        naming the ones that were not and why."""
        if not self.ok:
            why = self.problem
            raise InputError(path, "skeleton", "cannot retarget: "
                             + ("no built-in joint map names this skeleton and " if builtin_tried else "")
                             + f"the automatic humanoid mapping could not place {', '.join(self.missing_required)}"
                             + (f" ({why})" if why else "")
                             + "; pass a YAML joint map (--retarget-map) for this skeleton")
        return self


# ------------------------------------------------------------------------------------------------ the tree
class _Tree:
    """The skeleton as a tree: children, depths, rest positions, name words, and which joints are helpers left out
    of the limb search (a helper and everything below it, unless a named hand, foot or head hangs below it)."""

    def __init__(self, names, parents, pos, ends):
        self.names = list(names)
        self.parents = [int(p) for p in parents]
        self.pos = pos
        self.ends = ends  # joint -> list of End Site points (world)
        n = len(self.names)
        self.children: list[list[int]] = [[] for _ in range(n)]
        self.depth = [0] * n
        for j, p in enumerate(self.parents):
            if p >= 0:
                self.children[p].append(j)
                self.depth[j] = self.depth[p] + 1
        self.words = [_body_words(nm) for nm in self.names]
        self.helper = [bool(w & _HELPER) for w in self.words]
        self.anchor = [_is_head(w) or _is_hand(w) or _is_foot(w) for w in self.words]
        below = list(self.anchor)
        for j in range(n - 1, 0, -1):
            below[self.parents[j]] = below[self.parents[j]] or below[j]
        self.anchor_below = below
        self.excluded = [False] * n
        for j in range(n):  # a helper (and all below it) is left out, unless a hand, foot or head hangs below it
            p = self.parents[j]
            if p >= 0 and (self.excluded[p] or (self.helper[j] and not below[j])):
                self.excluded[j] = True

    def bone(self, j: int) -> float:
        p = self.parents[j]
        return 0.0 if p < 0 else float(np.linalg.norm(self.pos[j] - self.pos[p]))

    def heights(self, removed=frozenset()) -> list[float]:
        """Longest path (metres) from each joint down to a descendant point (joints and End Sites)."""
        n = len(self.names)
        h = [0.0] * n
        for j in range(n - 1, -1, -1):
            best = max([float(np.linalg.norm(e - self.pos[j])) for e in self.ends.get(j, [])] + [0.0])
            for c in self.live_children(j, removed):
                best = max(best, self.bone(c) + h[c])
            h[j] = best
        return h

    def live_children(self, j: int, removed=frozenset()) -> list[int]:
        return [c for c in self.children[j] if not self.excluded[c] and c not in removed]

    def span(self, h) -> float:
        best = 0.0
        for j in range(len(self.names)):
            legs = sorted([self.bone(c) + h[c] for c in self.live_children(j)] +
                          [float(np.linalg.norm(e - self.pos[j])) for e in self.ends.get(j, [])], reverse=True)
            best = max(best, sum(legs[:2]))
        return best

    def main_child(self, j: int, h, removed=frozenset()) -> int | None:
        kids = self.live_children(j, removed)
        return max(kids, key=lambda c: self.bone(c) + h[c]) if kids else None

    def leaf_below(self, j: int, h) -> int:
        while (c := self.main_child(j, h)) is not None:
            j = c
        return j

    def ancestors(self, j: int) -> list[int]:
        out = []
        while j >= 0:
            out.append(j)
            j = self.parents[j]
        return out[::-1]  # root first

    def lca(self, joints) -> int:
        paths = [self.ancestors(j) for j in joints]
        k = 0
        while all(len(p) > k for p in paths) and len({p[k] for p in paths}) == 1:
            k += 1
        return paths[0][k - 1]

    def path(self, top: int, j: int) -> list[int]:
        """Joints below ``top`` down to ``j`` (``top`` excluded, ``j`` included)."""
        anc = self.ancestors(j)
        return anc[anc.index(top) + 1:]

    def is_ancestor(self, a: int, b: int) -> bool:
        return a in self.ancestors(b)


# ------------------------------------------------------------------------------------------------ limb ends
def _limb_leaves_from_names(t: _Tree, h) -> tuple[dict, list[str]]:
    """{'head': leaf, ('hand', side): leaf, ('foot', side): leaf} for the ends the names give; notes."""
    found: dict = {}
    kinds = {"head": _is_head, "hand": _is_hand, "foot": _is_foot}
    anchors = {}
    for kind, test in kinds.items():
        cands = [j for j in range(len(t.names)) if test(t.words[j]) and not t.excluded[j]]
        if kind == "head":
            if cands:
                anchors["head"] = min(cands, key=lambda j: t.depth[j])
            continue
        for side in ("Left", "Right"):
            sided = [j for j in cands if name_side(t.names[j]) == side]
            if sided:
                anchors[(kind, side)] = min(sided, key=lambda j: t.depth[j])
    # named ends must be five separate limbs: none above another
    for a, ja in anchors.items():
        for b, jb in anchors.items():
            if a != b and t.is_ancestor(ja, jb):
                return {}, [f"named limb ends nest ({t.names[ja]} above {t.names[jb]}): names ignored"]
    for k, j in anchors.items():
        found[k] = (j, t.leaf_below(j, h))
    return found, []


def _limb_leaves_from_topology(t: _Tree, named: dict) -> tuple[list[int], list[str], list[int]]:
    """The five limb-end leaves from the hierarchy: leaves once minor branches are dropped (shortest unnamed
    branches pruned beyond five). Returns (leaves, notes, heights)."""
    keep = {leaf for _, leaf in named.values()}
    removed: set[int] = set()
    while True:
        h = t.heights(frozenset(removed))
        tau = MINOR_BRANCH * t.span(h)
        leaves, branch_of = [], {}
        stack = [(0, 0)]  # (joint, the first joint of the branch it is on)
        while stack:
            j, branch_root = stack.pop()
            kids = t.live_children(j, removed)
            main = t.main_child(j, h, removed)
            major = [c for c in kids if c == main or t.bone(c) + h[c] >= tau or t.anchor_below[c]]
            if not major:
                leaves.append(j)
                branch_of[j] = branch_root
            stack += [(c, branch_root if len(major) == 1 else c) for c in reversed(major)]
        if len(leaves) <= 5:
            n = len(leaves)
            note = (f"the hierarchy has {n} limb end{'s' * (n != 1)}"
                    + (", a humanoid 5: two feet, two hands, a head" if n < 5 else ""))
            return leaves, [note] if n < 5 else [], h
        # drop the shortest branch that holds no named limb end
        cands = [lf for lf in leaves if lf not in keep and not t.anchor_below[branch_of[lf]] and branch_of[lf] != 0]
        if not cands:
            return leaves, [f"the hierarchy has {len(leaves)} limb ends, more than a humanoid's 5"], h

        def branch_len(lf):
            root = branch_of[lf]
            return t.bone(root) + h[root]

        removed.add(branch_of[min(cands, key=branch_len)])


def _classify(t: _Tree, leaves: list[int]) -> tuple[dict | None, str]:
    """Topology: {'head': leaf, 'arms': [a, b], 'legs': [a, b]} from five leaves, or (None, why)."""
    hub = t.lca(leaves)
    groups: dict[int, list[int]] = {}
    for lf in leaves:
        child = t.path(hub, lf)[0] if lf != hub else lf
        groups.setdefault(child, []).append(lf)
    sizes = sorted(len(g) for g in groups.values())
    if sizes not in ([1, 1, 3], [2, 3]):
        return None, (f"the 5 limb ends split {sizes} at {t.names[hub]}; a humanoid splits into legs and an upper "
                      "body of arms and head")
    upper = next(g for g in groups.values() if len(g) == 3)
    legs = [lf for lf in leaves if lf not in upper]
    top = t.lca(upper)
    dist = {lf: sum(t.bone(j) for j in t.path(top, lf)) for lf in upper}
    head = min(upper, key=dist.get)
    return {"head": head, "arms": [lf for lf in upper if lf != head], "legs": legs}, ""


# ------------------------------------------------------------------------------------------------ chains
def _nearest(t: _Tree, chain: list[int], below: int, slot: str, stop: int = 0) -> tuple[int | None, str]:
    """The joint of ``chain[stop:below]`` for ``slot``: the nearest (from ``below`` upwards) whose name fits, else
    the nearest non-helper joint. Returns (index in chain or None, how)."""
    cand = [i for i in range(below - 1, stop - 1, -1) if not t.helper[chain[i]]]
    for i in cand:
        if _SLOT_WORDS[slot](t.words[chain[i]]):
            # a bone split into a run of same-named joints (rigify DEF-shin.L, DEF-shin.L.001): its first joint
            while i - 1 >= stop and t.words[chain[i - 1]] == t.words[chain[i]]:
                i -= 1
            return i, "name"
    return (cand[0], "topology") if cand else (None, "")


def _segments(t: _Tree, start: int, chain: list[int]) -> list[tuple[int, int | None, float]]:
    """Bones of ``start`` + ``chain`` (+ the last joint's End Site) with zero-length ones merged:
    (index in chain of the joint owning the bone (-1 = start), index of the joint at its end or None, length)."""
    pts = [t.pos[start]] + [t.pos[j] for j in chain]
    ends = t.ends.get(chain[-1], []) if chain else []
    if ends:
        pts.append(max(ends, key=lambda e: float(np.linalg.norm(e - t.pos[chain[-1]]))))
    scale = max(1e-9, sum(float(np.linalg.norm(b - a)) for a, b in zip(pts, pts[1:])))
    segs, owner = [], -1
    for k in range(1, len(pts)):
        d = float(np.linalg.norm(pts[k] - pts[k - 1]))
        if d < 1e-4 * scale:
            owner = k - 1  # the last joint at a point owns the bone leaving it
            continue
        segs.append((owner, k - 1 if k - 1 < len(chain) else None, d))
        owner = k - 1
    return segs


def _split_limb(t: _Tree, start: int, chain: list[int]) -> tuple[int, int, int] | None:
    """Geometry: (upper, lower, end) chain indices of an unnamed limb. From the tip upwards, past the short bones of
    the hand or foot, the first bone at least half as long as the chain's longest is the forearm or shin; the bone
    before it is the upper arm or thigh."""
    segs = _segments(t, start, chain)
    if len(segs) < 2:
        return None
    longest = max(s[2] for s in segs)
    k = next(i for i in range(len(segs) - 1, -1, -1) if segs[i][2] >= 0.5 * longest)
    if k < 1 or segs[k - 1][0] < 0 or segs[k][1] is None:
        return None
    return segs[k - 1][0], segs[k][0], segs[k][1]


def _same_point(t: _Tree, a: int, b: int) -> bool:
    return float(np.linalg.norm(t.pos[a] - t.pos[b])) < 1e-6


class _Placer:
    def __init__(self, t: _Tree):
        self.t = t
        self.joints: dict[str, str] = {}
        self.how: dict[str, str] = {}
        self.notes: list[str] = []

    def put(self, canon: str, j: int | None, how: str | None = None) -> None:
        if j is None or canon in self.joints:
            return
        t = self.t
        if how is None:
            how = "name" if _SLOT_WORDS[_slot(canon)](t.words[j]) else "topology"
        self.joints[canon] = t.names[j]
        self.how[canon] = how

    def _limb(self, side: str, top: int, leaf: int, is_end, mid: str, upper: str, what: str):
        """The (upper, middle, end) joints of a limb chain from ``top`` to ``leaf`` (indices into the chain),
        by the end joint's name (foot/hand) and the nearest named joints above it, else by splitting the chain;
        None (with a note) when they cannot be placed."""
        t = self.t
        chain = t.path(top, leaf)
        end = next((i for i, j in enumerate(chain) if is_end(t.words[j])), None)
        if end is not None:
            middle, _ = _nearest(t, chain, end, mid)
            up = _nearest(t, chain, middle, upper)[0] if middle is not None else None
        else:
            split = _split_limb(t, top, chain)
            up, middle, end = split if split else (None, None, None)
        if end is None or middle is None or up is None:
            self.notes.append(f"{side.lower()} {what} along {' > '.join(t.names[j] for j in chain)}")
            return None
        return chain, up, middle, end

    def leg(self, side: str, hips: int, leaf: int, h) -> None:
        found = self._limb(side, hips, leaf, _is_foot, "Leg", "UpLeg", "leg: no thigh, knee and foot")
        if found is None:
            return
        chain, thigh, knee, foot = found
        t = self.t
        self.put(side + "UpLeg", chain[thigh])
        self.put(side + "Leg", chain[knee])
        self.put(side + "Foot", chain[foot])
        pelvis = _nearest(t, chain, thigh, "HipJoint")[0]
        if pelvis is not None:
            self.put(_side_canon(side, "HipJoint"), chain[pelvis])
        kids = t.live_children(chain[foot])
        toe = [c for c in kids if t.words[c] & _TOE] or ([chain[foot + 1]] if foot + 1 < len(chain) else [])
        if toe:
            self.put(side + "ToeBase", toe[0])

    def arm(self, side: str, top: int, leaf: int, h) -> None:
        found = self._limb(side, top, leaf, _is_hand, "ForeArm", "Arm", "arm: no upper arm, forearm and hand")
        if found is None:
            return
        chain, upper, elbow, hand = found
        self.put(side + "Arm", chain[upper])
        self.put(side + "ForeArm", chain[elbow])
        self.put(side + "Hand", chain[hand])
        clav = _nearest(self.t, chain, upper, "Shoulder")[0]
        if clav is not None:
            self.put(side + "Shoulder", chain[clav])
        self.fingers(side, chain[hand], h)

    def fingers(self, side: str, hand: int, h) -> None:
        t = self.t
        kids = [c for c in t.children[hand] if not t.excluded[c]]
        thumbs = [c for c in kids if _SLOT_WORDS["Thumb"](t.words[c])]
        others = [c for c in kids if c not in thumbs]
        unnamed = not any(t.words[c] & _FINGER for c in kids)
        base = None
        if len(others) == 1 and not (t.words[others[0]] & (_FINGER - {"finger", "fingers"})):
            sub = [c for c in t.children[others[0]] if not t.excluded[c]]
            if sub:  # a finger-base (palm) joint: the fingers hang below it
                base = others[0]
                thumbs = thumbs or [c for c in sub if _SLOT_WORDS["Thumb"](t.words[c])]
                others = [c for c in sub if c not in thumbs]
        finger = None
        if others:
            middle = [c for c in others if t.words[c] & {"middle", "mid"}]
            finger = middle[0] if middle else max(others, key=lambda c: t.bone(c) + h[c])
            if base is None and unnamed and _same_point(t, finger, hand) and t.live_children(finger):
                base, finger = finger, t.main_child(finger, h)  # a zero-length finger base
        if not thumbs and unnamed and finger is not None:
            thumbs = self._thumb_by_angle(hand, finger, [c for c in kids if c not in (base, finger)], h)
        if base is not None:
            self.put(side + "FingerBase", base)
        if finger is not None:
            self.put(side + "HandIndex1", finger)
        if thumbs:
            self.put(_side_canon(side, "Thumb"), thumbs[0])

    def _thumb_by_angle(self, hand: int, finger: int, rest: list[int], h) -> list[int]:
        """Unnamed fingers: the thumb is the one pointing furthest (over 25 degrees) from the main finger."""
        t = self.t

        def tip(j):
            leaf = t.leaf_below(j, h)
            ends = t.ends.get(leaf, [])
            return ends[0] if ends else t.pos[leaf]

        ref = tip(finger) - t.pos[hand]
        best, angle = [], 25.0
        for c in rest:
            v = tip(c) - t.pos[hand]
            if np.linalg.norm(v) > 1e-9 and np.linalg.norm(ref) > 1e-9:
                a = float(np.degrees(np.arccos(np.clip(v @ ref / np.linalg.norm(v) / np.linalg.norm(ref), -1, 1))))
                if a > angle:
                    best, angle = [c], a
        return best

    def spine(self, hips: int, top: int) -> list[int]:
        """LowerBack, Spine, Spine1 between the hips and ``top`` (where the arms and head branch); returns the
        neck-named joints at its top (3ds Max Biped hangs the clavicles off ``Bip01 Neck``), which are neck."""
        t = self.t
        chain = t.path(hips, top) if top != hips else []
        necks = []
        while chain and "neck" in t.words[chain[-1]] and not (t.words[chain[-1]] & _SPINE):
            necks.insert(0, chain.pop())
        slots = {1: ["Spine1"], 2: ["LowerBack", "Spine1"]}.get(len(chain), ["LowerBack", "Spine", "Spine1"])
        picks = {1: [0], 2: [0, 1]}.get(len(chain), [0, (len(chain) - 1) // 2 if len(chain) > 3 else 1,
                                                     len(chain) - 1])
        for canon, i in zip(slots, picks if chain else []):
            self.put(canon, chain[i])
        return necks

    def neck_head(self, top: int, leaf: int, necks_below: list[int]) -> None:
        t = self.t
        chain = t.path(top, leaf)
        head = next((i for i, j in enumerate(chain) if _is_head(t.words[j])), None)
        if head is None:  # unnamed: where the head branches (eyes, jaw), else the top, not an end joint
            head = next((i for i, j in enumerate(chain) if len(t.live_children(j)) >= 2), len(chain) - 1)
            last = chain[head]
            if head >= 1 and head == len(chain) - 1 and not t.children[last] and last not in t.ends:
                head -= 1
            while head >= 1 and _same_point(t, chain[head - 1], chain[head]):
                head -= 1
        self.put("Head", chain[head])
        necks = necks_below + chain[:head]
        named = [j for j in necks if "neck" in t.words[j]]
        necks = named or necks
        if necks:
            self.put("Neck", necks[0])
        if len(necks) >= 2:
            self.put("Neck1", necks[-1])


def _up(t: _Tree, hips: int, head: int) -> np.ndarray:
    up = t.pos[head] - t.pos[hips]
    return up / np.linalg.norm(up) if np.linalg.norm(up) > 1e-9 else np.array([0.0, 0.0, 1.0])


def _sides(t: _Tree, pair: list[int], up: np.ndarray, forward: np.ndarray | None,
           kind: str) -> tuple[list[tuple[str, int]], str]:
    """[('Left', leaf), ('Right', leaf)] for two limbs, from the side words along them, else the rest pose: the
    left limb lies further along up x forward (forward: the toes' direction, else -Y, the BVH facing)."""
    top = t.lca(pair)
    votes = []
    for lf in pair:
        v = 0
        for j in t.path(top, lf):
            s = name_side(t.names[j])
            v += (s == "Left") - (s == "Right")
        votes.append(v)
    if votes[0] * votes[1] < 0:
        left = pair[0] if votes[0] > 0 else pair[1]
        return [("Left", left), ("Right", pair[1] if left == pair[0] else pair[0])], "names"
    fwd = np.array([0.0, -1.0, 0.0]) if forward is None else forward
    lat = np.cross(up, fwd - up * float(fwd @ up))
    if np.linalg.norm(lat) < 1e-6:
        lat = np.array([1.0, 0.0, 0.0])
    x = [float(np.mean([t.pos[j] for j in t.path(top, lf)], axis=0) @ lat) for lf in pair]
    left = pair[0] if x[0] > x[1] else pair[1]
    how = f"rest-pose offsets ({kind}, facing {'the toes' if forward is not None else '-Y'})"
    return [("Left", left), ("Right", pair[1] if left == pair[0] else pair[0])], how


def _forward(t: _Tree, legs: list[int], hips: int, up: np.ndarray) -> np.ndarray | None:
    """The facing direction from the toes (foot -> toe, averaged, across the up axis), when the legs have toes
    that point mostly across it."""
    vs = []
    for lf in legs:
        chain = t.path(hips, lf)
        split = _split_limb(t, hips, chain)
        if split is None or split[2] + 1 >= len(chain):
            return None
        vs.append(t.pos[chain[split[2] + 1]] - t.pos[chain[split[2]]])
    v = np.mean(vs, axis=0)
    across = v - up * float(v @ up)
    if np.linalg.norm(across) < 0.5 * max(np.linalg.norm(v), 1e-12):
        return None
    return across / np.linalg.norm(across)


# ------------------------------------------------------------------------------------------------ entry point
def map_humanoid(names, parents, offsets, *, end_sites: dict | None = None,
                 rest_rotations: np.ndarray | None = None) -> HumanoidMap:
    """Map the canonical joints onto a humanoid skeleton given as ``names``, ``parents`` (-1 for the root, parents
    before children) and rest ``offsets`` (J, 3) in the parent's frame (``rest_rotations`` (J, 3, 3) local rest
    rotations if any, ``end_sites`` joint index -> End Site offset). Never raises for a non-humanoid skeleton:
    check :attr:`HumanoidMap.ok` or call :meth:`HumanoidMap.require`."""
    names = list(names)
    parents = np.asarray(parents, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    n = len(names)
    if n == 0 or parents.shape != (n,) or offsets.shape != (n, 3) or parents[0] != -1 or \
            any(not 0 <= parents[j] < j for j in range(1, n)):
        raise ValueError("map_humanoid needs one root at index 0, parents before children, one offset per joint")
    rot = np.broadcast_to(np.eye(3), (n, 3, 3)) if rest_rotations is None else np.asarray(rest_rotations)
    glob_r = np.zeros((n, 3, 3))
    pos = np.zeros((n, 3))
    for j in range(n):
        p = int(parents[j])
        if p < 0:
            glob_r[j], pos[j] = rot[j], offsets[j]
        else:
            glob_r[j] = glob_r[p] @ rot[j]
            pos[j] = pos[p] + glob_r[p] @ offsets[j]
    ends = {int(j): [pos[int(j)] + glob_r[int(j)] @ np.asarray(e, float)] for j, e in (end_sites or {}).items()}
    t = _Tree(names, parents, pos, ends)
    h = t.heights()
    notes: list[str] = []

    named, why = _limb_leaves_from_names(t, h)
    notes += why
    # limbs: the head's leaf and (side, leaf) per leg and arm, with where the sides came from
    limbs, partial, topology_note = None, "", ""
    if len(named) == 5 and len({leaf for _, leaf in named.values()}) == 5:
        limbs = _named_limbs(named)
        notes.append("limb ends from names (Foot/Ankle, Hand/Wrist, Head)")
    if limbs is None:
        leaves, why, h_top = _limb_leaves_from_topology(t, named)
        notes += why
        topology_note = why[-1] if why else ""
        if len(leaves) == 5:
            groups, why = _classify(t, leaves)
            if groups:
                h = h_top
                limbs = _sided_limbs(t, groups)
                notes.append("limb ends from the hierarchy (two legs, two arms, a head)")
            else:
                notes.append(why)
                topology_note = why
    if limbs is None and named:  # what the names give, so that the error names only the limbs not found
        limbs = _named_limbs(named)
        found = [f"{k[1].lower()} {k[0]}" if isinstance(k, tuple) else k for k in named]
        partial = f"the names give only {', '.join(found)}" + (f"; {topology_note}" if topology_note else "")
        notes.append(partial)
    order = {c: i for i, c in enumerate(CANONICAL)}
    place = _Placer(t)
    uppers = []
    if limbs is not None:
        uppers = [leaf for _, leaf in limbs["arms"]] + ([limbs["head"]] if limbs["head"] is not None else [])
    if limbs is None or len(uppers) < 2 or not limbs["legs"]:
        return HumanoidMap({}, [], list(CANONICAL), notes, notes[-1] if notes else "no limbs found")
    top = t.lca(uppers)
    hips = t.lca([leaf for _, leaf in limbs["legs"]] + [top])
    if top == hips or t.is_ancestor(top, hips):
        notes.append(f"the arms and the head do not branch off above the legs' branch point {t.names[hips]}")
        return HumanoidMap({}, [], list(CANONICAL), notes, notes[-1])
    place.put("Hips", hips)
    for side, leaf in limbs["legs"]:
        place.leg(side, hips, leaf, h)
    for side, leaf in limbs["arms"]:
        place.arm(side, top, leaf, h)
    necks = place.spine(hips, top)
    if limbs["head"] is not None:
        place.neck_head(top, limbs["head"], necks)
    notes.append(limbs["sides"])
    notes += place.notes

    joints = dict(sorted(place.joints.items(), key=lambda kv: order[kv[0]]))
    matches = [JointMatch(c, src, place.how[c]) for c, src in joints.items()]
    missing = [c for c in CANONICAL if c not in joints]
    problem = ""
    if any(c not in joints for c in REQUIRED):
        problem = place.notes[-1] if place.notes else (partial or topology_note or "")
    return HumanoidMap(joints, matches, missing, notes, problem)


def _named_limbs(named: dict) -> dict:
    return {"head": named["head"][1] if "head" in named else None,
            "legs": [(k[1], leaf) for k, (_, leaf) in named.items() if k[0:1] == ("foot",)],
            "arms": [(k[1], leaf) for k, (_, leaf) in named.items() if k[0:1] == ("hand",)],
            "sides": "sides from names"}


def _sided_limbs(t: _Tree, groups: dict) -> dict:
    """Topology groups ({'head', 'arms', 'legs'} leaves) with sides: from names, else from the rest pose."""
    hips = t.lca(groups["legs"] + groups["arms"])
    up = _up(t, hips, groups["head"])
    legs, how_legs = _sides(t, groups["legs"], up, None, "legs")
    forward = _forward(t, groups["legs"], hips, up) if how_legs != "names" else None
    if forward is not None:
        legs, how_legs = _sides(t, groups["legs"], up, forward, "legs")
    arms, how_arms = _sides(t, groups["arms"], up, forward, "arms")
    return {"head": groups["head"], "legs": legs, "arms": arms,
            "sides": f"sides of the legs from {how_legs}, of the arms from {how_arms}"}


def map_skeleton(skeleton) -> HumanoidMap:
    """:func:`map_humanoid` on a :class:`~occlu.core.skeleton.Skeleton`."""
    return map_humanoid(skeleton.names, skeleton.parents, skeleton.offsets, end_sites=skeleton.end_sites,
                        rest_rotations=skeleton.rest_rotations)
