#!/usr/bin/env python
"""Export the embedded body bank from anny (run once; needs ``pip install .[assets]``, i.e. anny + torch).

    python scripts/export_body.py            # writes occlu/assets/anny_bank.npz (+ _lowres) and the test fixture

What it writes (see occlu/assets/NOTICE and occlu/body/bank.py for the reader):

* ``occlu/assets/anny_bank.npz`` – topology ``anny-noeyes-notongue`` (13,348 vertices, 26,692 triangles) on the
  ``cmu_mb`` rig (31 bones): faces, skin weights/indices (one set: anny's weights do not depend on the shape; the
  script checks it), bone names/parents, and per body: rest vertices (float32), rest bone frames and tails
  (float64), phenotype sliders, the floor shift, height and mass. Every body is lifted so that its lowest rest
  vertex is at z = 0 (anny's soles are at z ≈ -0.82).
* ``occlu/assets/anny_bank_lowres.npz`` – the same bodies on topology ``notoes_collapse10pc`` (1,229 vertices;
  needs warp-lang), with its own faces and skin weights, as an optional cheap occluder mesh.
* ``tests/data/anny_pose_reference.npz`` – anny's own posed vertices (a fixed vertex subset) and bone poses for 3
  bank bodies × 4 random poses, with the pose parameters, so tests can check our skinning without anny.

The anny model is evaluated in float64 (more exact rest data than float32; arrays are stored as float32 where
that is plenty: vertices, weights). Shapes: a neutral man and woman, ``--adults`` adults drawn from anny's
``SimpleShapeDistribution`` (WHO-calibrated) with morphological age in [18, 80) and a fixed torch seed, and a few
children / teen / elderly drawn from the same distribution at fixed morphological ages, and a
few hand-picked heavy / athletic / tall / short bodies.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RIG = "cmu_mb"
TOPOLOGY = "anny-noeyes-notongue"
LOWRES_TOPOLOGY = "notoes_collapse10pc"
PHENOTYPES = ["gender", "age", "muscle", "weight", "height", "proportions"]
# anny's cmu_mb labels -> CMU BVH names
RENAME = {"LeftHandFinger1": "LeftHandIndex1", "RightHandFinger1": "RightHandIndex1"}

# (name, category, sliders). gender 0 = male, 1 = female; age anchors -1/3 newborn, 0 baby, 1/3 child,
# 2/3 young adult, 1 old.
NAMED = [
    ("neutral_m", "adult", dict(gender=0.0, age=0.8, muscle=0.5, weight=0.5, height=0.37, proportions=0.5)),
    ("neutral_f", "adult", dict(gender=1.0, age=0.8, muscle=0.5, weight=0.5, height=0.38, proportions=0.5)),
]
# extra groups drawn from the calibrated distribution: (name prefix, category, morphological age range, count)
SAMPLED_GROUPS = [
    ("child", "child", (6.0, 9.0), 2),
    ("child", "child", (10.0, 13.0), 1),
    ("teen", "child", (14.0, 17.0), 1),
    ("elderly", "elderly", (75.0, 90.0), 2),
]
# hand-picked sliders (the raw height slider is not calibrated: 0.5 is a 1.90 m man, 1.76 m woman)
SPECIAL = [
    ("heavy_m", "heavy", dict(gender=0.0, age=0.8, muscle=0.1, weight=1.0, height=0.35, proportions=0.5)),
    ("heavy_f", "heavy", dict(gender=1.0, age=0.8, muscle=0.05, weight=1.0, height=0.36, proportions=0.5)),
    ("athletic_m", "athletic", dict(gender=0.0, age=0.7, muscle=1.0, weight=0.7, height=0.42, proportions=0.3)),
    ("tall_m", "adult", dict(gender=0.1, age=0.75, muscle=0.5, weight=0.4, height=0.5, proportions=0.5)),
    ("short_f", "adult", dict(gender=1.0, age=0.75, muscle=0.5, weight=0.6, height=0.17, proportions=0.5)),
]
REFERENCE_BODIES = ["neutral_m", "child00", "heavy_f"]  # child00: prefix match


def build(topology: str, torch, anny):
    t0 = time.time()
    m = anny.Anny(rig=RIG, topology=topology).to(dtype=torch.float64)
    print(f"built anny rig={RIG} topology={topology} in {time.time() - t0:.1f} s")
    return m


def _sample(m, lo: float, hi: float, n: int, torch, anny):
    f64 = torch.float64
    age = torch.distributions.Uniform(torch.tensor(lo, dtype=f64), torch.tensor(hi, dtype=f64))
    dist = anny.shape_distribution.SimpleShapeDistribution(m, morphological_age_distribution=age)
    morph_age, kw = dist.sample(n)
    return [float(a) for a in morph_age], [[float(kw[k][i]) for k in PHENOTYPES] for i in range(n)]


def phenotype_table(m, n_adults: int, seed: int, torch, anny):
    torch.manual_seed(seed)
    names, cats, sliders, morph = [], [], [], []

    def add(name, cat, s, a=np.nan):
        names.append(name), cats.append(cat), sliders.append(s), morph.append(a)

    for name, cat, s in NAMED:
        add(name, cat, [s[k] for k in PHENOTYPES])
    ages, rows = _sample(m, 18.0, 80.0, n_adults, torch, anny)
    for i, (a, s) in enumerate(zip(ages, rows)):
        add(f"adult{i:02d}_{'m' if s[0] <= 0.5 else 'f'}", "adult", s, a)
    counter: dict[str, int] = {}
    for prefix, cat, (lo, hi), n in SAMPLED_GROUPS:
        ages, rows = _sample(m, lo, hi, n, torch, anny)
        for a, s in zip(ages, rows):
            i = counter.setdefault(prefix, 0)
            counter[prefix] += 1
            add(f"{prefix}{i:02d}_{'m' if s[0] <= 0.5 else 'f'}", cat, s, a)
    for name, cat, s in SPECIAL:
        add(name, cat, [s[k] for k in PHENOTYPES])
    return names, cats, np.array(sliders, dtype=np.float64), np.array(morph)


def rest_model(m, sliders: np.ndarray, torch):
    kw = {k: torch.as_tensor(sliders[:, i], dtype=torch.float64) for i, k in enumerate(PHENOTYPES)}
    with torch.no_grad():
        out = m(phenotype_kwargs=kw)
    return {k: v.numpy() for k, v in out.items()}, kw


def mass_and_height(m, rest_vertices: np.ndarray, torch, anny):
    anth = anny.anthropometry.Anthropometry(m)
    rv = torch.as_tensor(rest_vertices)
    return anth.height(rv).numpy(), anth.mass(rv).numpy()


def random_pose(rng: np.random.Generator, j: int, max_deg: float = 50.0) -> np.ndarray:
    """(J,4,4) anny pose parameters: per bone a rotation in world axes about its joint; the root an absolute pose."""
    from scipy.spatial.transform import Rotation

    axes = rng.normal(size=(j, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.radians(rng.uniform(0.0, max_deg, size=(j, 1)))
    d = np.tile(np.eye(4), (j, 1, 1))
    d[:, :3, :3] = Rotation.from_rotvec(axes * angles).as_matrix()
    yaw = Rotation.from_euler("z", rng.uniform(-180, 180), degrees=True)
    tilt = Rotation.from_rotvec(rng.normal(scale=0.2, size=3))
    d[0, :3, :3] = (yaw * tilt).as_matrix()
    d[0, :3, 3] = [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-0.1, 0.3)]
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--adults", type=int, default=24, help="adults drawn from SimpleShapeDistribution")
    ap.add_argument("--seed", type=int, default=20250)
    ap.add_argument("--out", type=Path, default=REPO / "occlu" / "assets")
    ap.add_argument("--fixture", type=Path, default=REPO / "tests" / "data" / "anny_pose_reference.npz")
    ap.add_argument("--no-lowres", action="store_true", help=f"skip the {LOWRES_TOPOLOGY} occluder mesh")
    args = ap.parse_args()

    import torch
    import anny

    torch.set_num_threads(2)
    m = build(TOPOLOGY, torch, anny)
    labels = [RENAME.get(b, b) for b in m.bone_labels]
    parents = np.asarray(m.bone_parents, dtype=np.int64)
    faces = m.faces.numpy().astype(np.int32)
    skin_w = m.vertex_bone_weights.numpy()
    skin_i = m.vertex_bone_indices.numpy()
    assert faces.shape[1] == 3, "expected a triangulated topology"

    names, cats, sliders, morph = phenotype_table(m, args.adults, args.seed, torch, anny)
    rest, kw = rest_model(m, sliders, torch)
    # Skin weights are one buffer of the model, shared by every shape; check that it stays so after a forward pass
    # at every phenotype (no shape-dependent re-weighting).
    assert np.array_equal(m.vertex_bone_weights.numpy(), skin_w) and np.array_equal(m.vertex_bone_indices.numpy(), skin_i)
    rv = rest["rest_vertices"]  # (B,V,3)
    shift = -rv[:, :, 2].min(axis=1)  # lift soles onto z = 0
    lift = np.zeros((len(names), 3))
    lift[:, 2] = shift
    height, mass = mass_and_height(m, rv, torch, anny)
    frames = rest["rest_bone_poses"].copy()
    frames[:, :, :3, 3] += lift[:, None]
    tails = rest["rest_bone_tails"] + lift[:, None]
    verts = (rv + lift[:, None]).astype(np.float32)
    print(f"{len(names)} bodies; height {height.min():.3f}-{height.max():.3f} m, mass {mass.min():.1f}-{mass.max():.1f} kg;"
          f" floor shift {shift.min():.4f}-{shift.max():.4f} m")

    provenance = (f"anny {anny.__version__} (NAVER LABS, Apache-2.0; MakeHuman assets CC0), rig={RIG}, topology={TOPOLOGY},"
                  f" float64 evaluation, exported by scripts/export_body.py seed={args.seed}")
    args.out.mkdir(parents=True, exist_ok=True)
    bank = dict(
        faces=faces, skin_indices=skin_i.astype(np.uint8), skin_weights=skin_w.astype(np.float32),
        bone_names=np.array(labels), anny_bone_names=np.array(m.bone_labels), parents=parents,
        body_names=np.array(names), categories=np.array(cats), phenotype_labels=np.array(PHENOTYPES),
        phenotypes=sliders, morphological_age=morph, rest_vertices=verts, rest_bone_frames=frames,
        rest_bone_tails=tails, floor_shift=shift, height_m=height, mass_kg=mass, provenance=np.array(provenance))
    np.savez_compressed(args.out / "anny_bank.npz", **bank)
    print(f"wrote {args.out / 'anny_bank.npz'} ({(args.out / 'anny_bank.npz').stat().st_size / 1e6:.2f} MB)")

    # reference poses for the skinning test
    rng = np.random.default_rng(args.seed)
    ref_idx = [next(i for i, n in enumerate(names) if n.startswith(r)) for r in REFERENCE_BODIES]
    sub = np.sort(rng.choice(verts.shape[1], size=1500, replace=False))
    n_pose = 4
    poses = np.stack([random_pose(rng, len(labels)) for _ in range(len(ref_idx) * n_pose)])
    body_of_pose = np.repeat(ref_idx, n_pose)
    kw_ref = {k: v[body_of_pose] for k, v in kw.items()}
    with torch.no_grad():
        posed = m(pose_parameters=torch.as_tensor(poses), phenotype_kwargs=kw_ref)
    args.fixture.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        args.fixture, body_index=body_of_pose, body_name=np.array([names[i] for i in body_of_pose]),
        pose_parameters=poses, vertex_index=sub,
        vertices=posed["vertices"].numpy()[:, sub].astype(np.float32),  # anny frame (not lifted)
        bone_poses=posed["bone_poses"].numpy(), floor_shift=shift[body_of_pose], provenance=np.array(provenance))
    print(f"wrote {args.fixture} ({args.fixture.stat().st_size / 1e3:.0f} kB)")

    if args.no_lowres:
        return
    try:
        ml = build(LOWRES_TOPOLOGY, torch, anny)
        low, _ = rest_model(ml, sliders, torch)
    except Exception as exc:  # warp-lang missing or failing: the low-res mesh is optional
        print(f"low-res topology {LOWRES_TOPOLOGY} not exported: {type(exc).__name__}: {exc}")
        return
    diff = np.abs(low["rest_bone_poses"] - rest["rest_bone_poses"]).max()
    print(f"low-res rest bone frames differ from the full mesh's by at most {diff:.2e}")
    lowres = dict(
        faces=ml.faces.numpy().astype(np.int32), skin_indices=ml.vertex_bone_indices.numpy().astype(np.uint8),
        skin_weights=ml.vertex_bone_weights.numpy().astype(np.float32), body_names=np.array(names),
        rest_vertices=(low["rest_vertices"] + lift[:, None]).astype(np.float32),
        rest_bone_frames=low["rest_bone_poses"].copy(),
        provenance=np.array(provenance.replace(TOPOLOGY, LOWRES_TOPOLOGY)))
    lf = lowres["rest_bone_frames"].copy()
    lf[:, :, :3, 3] += lift[:, None]
    lowres["rest_bone_frames"] = lf
    np.savez_compressed(args.out / "anny_bank_lowres.npz", **lowres)
    print(f"wrote {args.out / 'anny_bank_lowres.npz'} ({(args.out / 'anny_bank_lowres.npz').stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
