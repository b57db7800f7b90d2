"""Subject augmentation: other bodies and other hands placing the markers (issue 12, item 3).

The generator places every marker by the layout's landmark rules on a bank body, with a small per-subject jitter.
Real subjects differ more: a marker sits 1-3 cm from where our rule puts it (along the skin, a few mm off it), some
markers of the set are not worn, and bodies are taller, shorter and otherwise proportioned. :class:`SubjectAugment`
draws such a *subject* per sequence and applies it to every frame of that sequence in a batch (the batch carries
each frame's sequence key, :data:`SEQUENCE_KEY`):

* **placement**: per marker a displacement fixed to the bone the marker rides on: ``u·a + v·(a×n) + w·n`` with
  ``a`` the bone's axis, ``n`` the outward direction from that axis to the marker (the skin normal, approximated by
  the marker's radial direction: the solver's data has no mesh), ``(u, v)`` of length U(placement_min,
  placement_max) in a uniformly random direction of the tangent plane, ``w`` ~ N(0, placement_normal). The three
  coefficients are constant over the sequence, so the marker moves with the bone like a misplaced real marker.
* **dropped markers**: up to ``drop_max`` markers of the set are missing in the whole sequence (a marker-set
  variant); the targets still hold them, the network has to predict them.
* **scale and proportions**: the whole body scaled about the root joint by ``exp(N(0, scale_sigma))``, and each limb
  chain's bones by a further ``exp(N(0, proportion_sigma))`` (joints re-chained from the root, every marker moved
  with its joint). Global rotations are unchanged: lengthening a bone does not turn it.

Markers, observed points and joints are changed together (an observed point keeps its measurement offset, shifted
markers stay shifted); the outputs the network learns are the subject's markers and the true skeleton. Everything is
drawn from ``numpy.random.default_rng([*key, sequence])``: the same key and sequence give the same subject, in any
batch and on any rank, and other keys (the training seed and epoch) give other subjects.

Which joint a marker rides on is :func:`assign_markers`: the joint in whose frame it moves least over sample
frames (data only; no names needed). Which bone axis a joint has is :func:`joint_axes`.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from occlu.core.errors import InputError

#: the per-frame key of a batch with each frame's sequence (the frame index where its sequence starts)
SEQUENCE_KEY = "sequence"


def assign_markers(markers: np.ndarray, joints: np.ndarray, rotations: np.ndarray | None = None) -> np.ndarray:
    """(M,) index of the joint each marker rides on.

    markers (T, M, 3), joints (T, J, 3); rotations (T, J, 3, 3) global: the joint in whose frame the marker moves
    least (the spread of ``R_j^T (m - p_j)`` over the frames, plus 1 % of the median distance to break ties between
    joints that turn together). Without rotations: the nearest joint by median distance."""
    d = np.linalg.norm(markers[:, :, None] - joints[:, None], axis=-1)  # (T, M, J)
    score = np.nanmedian(d, axis=0)
    if rotations is not None:
        local = np.einsum("tjba,tmjb->tmja", rotations, markers[:, :, None] - joints[:, None])  # R^T (m - p)
        spread = np.sqrt(np.nanvar(local, axis=0).sum(-1))  # (M, J)
        score = spread + 0.01 * score
    return np.argmin(np.where(np.isfinite(score), score, np.inf), axis=1).astype(np.int64)


def joint_axes(parents) -> np.ndarray:
    """(J, 2) per joint ``(from, to)`` joint indices whose difference is the joint's bone axis: to its child with the
    largest subtree (the first in order on ties), or, for a leaf, from its parent (turned into the leaf's own frame
    by the caller). The root without children: (0, 0)."""
    parents = np.asarray(parents, dtype=np.int64)
    n = len(parents)
    size = np.ones(n, np.int64)
    for j in range(n - 1, -1, -1):  # parents come before children in the hierarchy order
        if parents[j] >= 0:
            size[parents[j]] += size[j]
    out = np.zeros((n, 2), np.int64)
    for j in range(n):
        kids = [k for k in range(n) if parents[k] == j]
        if kids:
            out[j] = (j, max(kids, key=lambda k: (size[k], -k)))
        elif parents[j] >= 0:
            out[j] = (parents[j], j)
        else:
            out[j] = (j, j)
    return out


def limb_chains(parents) -> np.ndarray:
    """(J,) chain id per joint: a new chain starts at the root's children and after every branching joint, and a
    joint of a non-branching parent continues its parent's chain. The root is chain 0 (never scaled alone)."""
    parents = np.asarray(parents, dtype=np.int64)
    n = len(parents)
    n_kids = np.bincount(parents[parents >= 0], minlength=n)
    chain = np.zeros(n, np.int64)
    nxt = 1
    for j in range(n):
        p = parents[j]
        if p < 0:
            chain[j] = 0
        elif parents[p] < 0 or n_kids[p] > 1:
            chain[j] = nxt
            nxt += 1
        else:
            chain[j] = chain[p]
    return chain


def _unit(v: np.ndarray, eps: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps), n[..., 0] > eps


@dataclass
class SubjectAugment:
    """Per-sequence subject variation (see the module docstring). Lengths in metres; 0 turns a part off."""

    placement_min: float = 0.01
    placement_max: float = 0.03
    placement_normal: float = 0.003
    placement_p: float = 1.0  # share of the markers displaced in a sequence
    drop_max: int = 4
    drop_p: float = 0.5  # share of the sequences with dropped markers
    scale_sigma: float = 0.05
    proportion_sigma: float = 0.04
    min_visible: int = 4

    def __post_init__(self):
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise InputError(None, "--subject-aug-param", f"{f.name} must not be negative")
        if self.placement_min > self.placement_max:
            raise InputError(None, "--subject-aug-param", "placement_min is larger than placement_max")
        if self.placement_p > 1 or self.drop_p > 1:
            raise InputError(None, "--subject-aug-param", "placement_p and drop_p are shares (0-1)")

    @classmethod
    def from_settings(cls, settings) -> "SubjectAugment":
        """The defaults with ``KEY=VALUE`` settings applied (``mocap-solve train --subject-aug-param``)."""
        out = cls()
        kinds = {f.name: type(getattr(out, f.name)) for f in fields(cls)}
        changes = {}
        for item in settings:
            key, sep, value = str(item).partition("=")
            key = key.strip()
            if not sep or key not in kinds:
                raise InputError(None, "--subject-aug-param", f"{item!r}: use KEY=VALUE with KEY one of "
                                                             f"{', '.join(kinds)}")
            try:
                changes[key] = kinds[key](value) if kinds[key] is not int else int(value)
            except ValueError:
                raise InputError(None, "--subject-aug-param", f"{item!r}: {key} takes a {kinds[key].__name__}") \
                    from None
        return replace(out, **changes)

    def subject(self, key, sequence: int, n_markers: int, n_chains: int) -> dict[str, np.ndarray]:
        """The subject of one sequence: ``tangent`` (M, 2) and ``normal`` (M,) displacement coefficients, ``dropped``
        (M,) bool, ``scale`` () and ``chain_scale`` (n_chains,)."""
        rng = np.random.default_rng([*[int(k) for k in key], int(sequence)])
        m = n_markers
        length = rng.uniform(self.placement_min, self.placement_max, m)
        ang = rng.uniform(-np.pi, np.pi, m)
        on = rng.random(m) < self.placement_p
        tangent = np.stack([np.cos(ang), np.sin(ang)], -1) * (length * on)[:, None]
        normal = rng.normal(0.0, 1.0, m) * self.placement_normal * on
        if self.placement_max <= 0:
            tangent[:] = 0.0
            normal[:] = 0.0
        dropped = np.zeros(m, bool)
        k = int(rng.integers(1, self.drop_max + 1)) if self.drop_max > 0 else 0
        if rng.random() < self.drop_p and k:
            dropped[rng.choice(m, size=min(k, m), replace=False)] = True
        scale = float(np.exp(rng.normal(0.0, self.scale_sigma))) if self.scale_sigma > 0 else 1.0
        chain_scale = (np.exp(rng.normal(0.0, self.proportion_sigma, n_chains)) if self.proportion_sigma > 0
                       else np.ones(n_chains))
        chain_scale[0] = 1.0
        return {"tangent": tangent, "normal": normal, "dropped": dropped, "scale": scale, "chain_scale": chain_scale}

    def __call__(self, batch: dict[str, np.ndarray], key, marker_joint: np.ndarray, parents) -> dict[str, np.ndarray]:
        """Apply each frame's subject to ``batch`` (numpy; needs :data:`SEQUENCE_KEY`); returns a new dict."""
        parents = np.asarray(parents, dtype=np.int64)
        marker_joint = np.asarray(marker_joint, dtype=np.int64)
        axes = joint_axes(parents)
        chains = limb_chains(parents)
        n_chains = int(chains.max()) + 1
        seq = np.asarray(batch[SEQUENCE_KEY], dtype=np.int64)
        b, m = batch["visible"].shape
        mk = batch["markers"].astype(np.float64)
        ob = batch["observed"].astype(np.float64)
        jt = batch["joints"].astype(np.float64)
        vis = batch["visible"].copy()
        tangent = np.zeros((b, m, 2))
        normal = np.zeros((b, m))
        dropped = np.zeros((b, m), bool)
        scale = np.ones(b)
        chain_scale = np.ones((b, n_chains))
        for s in np.unique(seq):
            rows = seq == s
            sub = self.subject(key, int(s), m, n_chains)
            tangent[rows], normal[rows], dropped[rows] = sub["tangent"], sub["normal"], sub["dropped"]
            scale[rows], chain_scale[rows] = sub["scale"], sub["chain_scale"]

        # placement: a displacement fixed to the bone each marker rides on
        rot = batch["joint_rotations"].astype(np.float64)
        src, dst = axes[marker_joint, 0], axes[marker_joint, 1]
        # the axis in the marker's own bone frame: R_j R_from^T (p_to - p_from) (for a leaf, from = the parent)
        a = np.einsum("bmij,bmkj,bmk->bmi", rot[:, marker_joint], rot[:, src], jt[:, dst] - jt[:, src])
        a, _ = _unit(a)  # (B, M, 3)
        r = mk - jt[:, marker_joint]
        radial = r - (r * a).sum(-1, keepdims=True) * a
        n, ok = _unit(radial)
        # a marker on the bone axis (or a bone of zero length): any direction perpendicular to the axis
        alt, _ = _unit(np.cross(a, np.array([0.0, 0.0, 1.0])) + np.cross(a, np.array([1.0, 0.0, 0.0])) * 1e-3)
        n = np.where(ok[..., None], n, alt)
        t2 = np.cross(a, n)
        disp = tangent[..., :1] * a + tangent[..., 1:] * t2 + normal[..., None] * n
        mk = mk + disp
        ob = ob + disp

        # proportions and scale: bones re-chained from the root with per-chain and whole-body factors
        root = jt[:, :1]
        f = chain_scale[:, chains] * scale[:, None]  # (B, J)
        new_j = jt.copy()
        for j in range(len(parents)):
            p = parents[j]
            if p < 0:
                new_j[:, j] = jt[:, j] + (jt[:, j] - root[:, 0]) * (scale - 1.0)[:, None]
            else:
                new_j[:, j] = new_j[:, p] + f[:, j, None] * (jt[:, j] - jt[:, p])
        # a marker moves with its joint; its offset from the joint scales with the whole body
        off_mk = mk - jt[:, marker_joint]
        off_ob = ob - jt[:, marker_joint]
        mk = new_j[:, marker_joint] + off_mk * scale[:, None, None]
        ob = new_j[:, marker_joint] + off_ob * scale[:, None, None]

        # dropped markers: missing for the whole sequence, unless the frame would keep too few
        drop = dropped & vis
        keep = (vis & ~drop).sum(1) >= self.min_visible
        drop &= keep[:, None]
        vis &= ~drop
        out = dict(batch)
        out["markers"] = mk.astype(np.float32)
        out["joints"] = new_j.astype(np.float32)
        out["observed"] = np.where(vis[..., None], ob, np.nan).astype(np.float32)
        out["visible"] = vis
        out["shifted"] = batch["shifted"] & vis
        return out


# --------------------------------------------------------------------------------------------------- mirroring
#: a marker or joint without an other-side counterpart must sit this close to the body's mirror plane (metres,
#: median over sample frames) for the set to be mirrored: a lateral marker like Plug-in Gait's RBAK has no
#: counterpart, and a mirrored frame would put it on the wrong side under its own name
MIDLINE_TOLERANCE = 0.03
#: the rest pose must be this symmetric (metres: the largest difference between a bone and its counterpart's mirror)
SYMMETRY_TOLERANCE = 0.01


def other_side(name: str, names) -> str:
    """The name of ``name``'s counterpart on the other side of the body among ``names``, or ``name`` itself.

    Tried in order: ``Left`` <-> ``Right`` (any case), a leading ``L`` / ``R`` before an upper-case letter or a
    digit (``LFHD``, ``LHipJoint``), ``l_`` / ``r_`` prefixes and ``_L`` / ``.L`` / ``_l`` / ``.l`` suffixes. A
    candidate counts only when it is in ``names`` (``L4``, the fourth lumbar vertebra, stays ``L4``)."""
    pool = set(names)
    cands = []
    for a, b in (("Left", "Right"), ("left", "right"), ("LEFT", "RIGHT")):
        for x, y in ((a, b), (b, a)):
            if x in name:
                cands.append(name.replace(x, y, 1))
    if len(name) > 1 and name[0] in "LR" and (name[1].isupper() or name[1].isdigit()):
        cands.append({"L": "R", "R": "L"}[name[0]] + name[1:])
    for x, y in (("l_", "r_"), ("r_", "l_"), ("L_", "R_"), ("R_", "L_")):
        if name.startswith(x):
            cands.append(y + name[len(x):])
    for x, y in (("_L", "_R"), ("_R", "_L"), (".L", ".R"), (".R", ".L"), ("_l", "_r"), ("_r", "_l"),
                 (".l", ".r"), (".r", ".l")):
        if name.endswith(x):
            cands.append(name[:-len(x)] + y)
    for c in cands:
        if c != name and c in pool:
            return c
    return name


def side_permutation(names) -> np.ndarray:
    """(N,) index of every name's counterpart (:func:`other_side`); an involution (pairs swap, the rest stay)."""
    names = list(names)
    index = {n: i for i, n in enumerate(names)}
    perm = np.array([index[other_side(n, names)] for n in names], np.int64)
    bad = [names[i] for i in range(len(names)) if perm[perm[i]] != i]
    if bad:
        raise InputError(None, "names", f"left/right counterparts are not pairs: {', '.join(bad)}")
    return perm


@dataclass
class Mirror:
    """Left-right mirroring of whole frames (issue 12, item 2): with probability ``p`` per frame, every position is
    reflected through the world plane x = 0, markers and joints swap with their other-side counterparts, and the
    global joint rotations (relative to the rest pose) become ``S R_j' S_rest``: ``S`` the world reflection,
    ``S_rest`` the body's own mirror plane in rest-pose coordinates (measured from the data by
    :meth:`from_frames`). The result is a frame of a mirrored subject moving the mirrored motion, seen by a
    mirrored rig -- as valid a capture as the original. Random heading makes the choice of world plane immaterial.
    """

    p: float
    marker_perm: np.ndarray  # (M,) counterpart of each marker
    joint_perm: np.ndarray  # (J,) counterpart of each joint
    rest_reflection: np.ndarray  # (3, 3) S_rest, a reflection (det -1)

    @classmethod
    def from_frames(cls, p: float, marker_names, joint_names, parents, frames: dict[str, np.ndarray]) -> "Mirror":
        """The mirror of a dataset from its names and sample ``frames`` (``markers``, ``joints``,
        ``joint_rotations``): the rest-pose mirror plane is fitted to the paired bones' rest vectors
        ``R_parent^T (p_child - p_parent)``; :class:`InputError` when the rest pose is not mirror-symmetric or a
        marker / joint without a counterpart lies off the plane (by more than :data:`MIDLINE_TOLERANCE`, in the rest
        pose: each marker at its median offset from the joint it rides on, :func:`assign_markers`)."""
        if not 0.0 <= p <= 1.0:
            raise InputError(None, "--mirror", f"is a probability (0-1), got {p}")
        mperm, jperm = side_permutation(marker_names), side_permutation(joint_names)
        parents = np.asarray(parents, np.int64)
        jt = np.asarray(frames["joints"], np.float64)
        rot = np.asarray(frames["joint_rotations"], np.float64)
        mk = np.asarray(frames["markers"], np.float64)
        kids = np.nonzero(parents >= 0)[0]
        rest = np.einsum("tjba,tjb->tja", rot[:, parents[kids]], jt[:, kids] - jt[:, parents[kids]])  # R^T d
        rest = np.nanmedian(rest, axis=0)  # (K, 3) per bone, one body or several of one shape family
        pos = {int(k): i for i, k in enumerate(kids)}
        pairs = [(pos[k], pos[int(jperm[k])]) for k in kids if jperm[k] > k and int(jperm[k]) in pos]
        if not pairs:
            raise InputError(None, "--mirror", "the skeleton has no left/right joint pairs to mirror")
        diff = np.array([rest[a] - rest[b] for a, b in pairs])  # = 2 n (n . a) for a reflection S = I - 2 n n^T
        n = np.linalg.svd(diff, full_matrices=False)[2][0]
        s_rest = np.eye(3) - 2.0 * np.outer(n, n)
        err = max(float(np.linalg.norm(s_rest @ rest[a] - rest[b])) for a, b in pairs)
        if err > SYMMETRY_TOLERANCE:
            raise InputError(None, "--mirror", f"the rest pose is not left/right symmetric (a bone differs from "
                                               f"its counterpart's mirror by {err * 100:.1f} cm)")
        # unpaired joints and markers must lie on the mirror plane of the *rest pose*: joints chained from their
        # rest bones, each marker at its median offset in the frame of the joint it rides on. Measured in a
        # moving frame (the root's), a head marker would leave the plane whenever a take turns the head
        rest_pos = np.zeros((len(parents), 3))
        for j in range(len(parents)):
            if parents[j] >= 0:
                rest_pos[j] = rest_pos[parents[j]] + rest[pos[j]]
        paired = [(a, int(jperm[a])) for a in range(len(jperm)) if jperm[a] != a]
        plane = float(np.mean([(rest_pos[a] + rest_pos[b]) @ n / 2 for a, b in paired])) if paired else 0.0
        rides = assign_markers(mk, jt, rot)
        local = np.nanmedian(np.einsum("tmba,tmb->tma", rot[:, rides], mk - jt[:, rides]), axis=0)
        marker_rest = rest_pos[rides] + local
        off = []
        for idx, pts, names in ((np.nonzero(jperm == np.arange(len(jperm)))[0], rest_pos, joint_names),
                                (np.nonzero(mperm == np.arange(len(mperm)))[0], marker_rest, marker_names)):
            d = np.abs(pts[idx] @ n - plane)
            off += [f"{names[i]} ({d[k] * 100:.0f} cm)" for k, i in enumerate(idx) if d[k] > MIDLINE_TOLERANCE]
        if off:
            raise InputError(None, "--mirror", f"no other-side counterpart for {', '.join(off)} off the body's "
                                               f"midline: a mirrored frame would put it on the wrong side")
        return cls(float(p), mperm, jperm, s_rest)

    def __call__(self, batch: dict[str, np.ndarray], rng: np.random.Generator,
                 groups: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Mirror a random ``p`` share of the frames of ``batch`` (numpy); returns a new dict. No draw when
        ``p`` is 0, so the rest of the augmentation's random stream is as without mirroring. ``groups`` (B,)
        int: frames of one group (a frame and its temporal context) are mirrored together, one draw per group."""
        if self.p <= 0:
            return batch
        b = len(batch["visible"])
        if groups is None:
            flip = rng.random(b) < self.p
        else:
            groups = np.asarray(groups, dtype=np.int64)
            flip = (rng.random(int(groups.max()) + 1) < self.p)[groups]
        if not flip.any():
            return batch
        out = dict(batch)
        s = np.diag([-1.0, 1.0, 1.0]).astype(np.float32)
        mp, jp = self.marker_perm, self.joint_perm
        for key, perm in (("markers", mp), ("observed", mp), ("joints", jp)):
            v = batch[key].copy()
            v[flip] = batch[key][flip][:, perm] @ s
            out[key] = v
        for key in ("visible", "shifted"):
            v = batch[key].copy()
            v[flip] = batch[key][flip][:, mp]
            out[key] = v
        r = batch["joint_rotations"].copy()
        r[flip] = s @ batch["joint_rotations"][flip][:, jp] @ self.rest_reflection.astype(np.float32)
        out["joint_rotations"] = r
        return out
