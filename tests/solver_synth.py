"""A tiny synthetic articulated chain with rigidly attached markers, written to the HDF5 schema (docs/generate.md,
"The HDF5 file") with plain h5py (the solver tests must not depend on the generator)."""
from __future__ import annotations

import h5py
import numpy as np
from scipy.spatial.transform import Rotation

JOINTS = ["Hips", "Spine", "Chest", "Head", "LeftLeg", "RightLeg", "LeftArm"]
PARENTS = [-1, 0, 1, 2, 0, 0, 2]
OFFSETS = np.array([[0, 0, 0], [0, 0, 0.15], [0, 0, 0.2], [0, 0, 0.25], [0.1, 0, -0.1], [-0.1, 0, -0.1],
                    [0.2, 0, 0.15]])
# marker name -> (joint, offset in the joint's frame)
MARKERS = {
    "C7": (2, [0, 0.08, 0.2]), "L4": (1, [0, 0.1, 0.0]), "LBWT": (0, [0.1, 0.1, 0.05]),
    "LELB": (6, [0.25, 0, 0.03]), "LFHD": (3, [0.05, -0.08, 0.1]), "LFWT": (0, [0.12, -0.08, 0.05]),
    "LKNE": (4, [0.02, -0.05, -0.4]), "LMWT": (0, [0.15, 0.0, 0.04]), "RBWT": (0, [-0.1, 0.1, 0.05]),
    "RFHD": (3, [-0.05, -0.08, 0.1]), "RFWT": (0, [-0.12, -0.08, 0.05]), "RKNE": (5, [-0.02, -0.05, -0.4]),
    "RMWT": (0, [-0.15, 0.0, 0.04]), "STRN": (2, [0, -0.1, 0.05]),
}


def fk(local: np.ndarray, root_t: np.ndarray):
    t, j = local.shape[:2]
    g = np.zeros((t, j, 3, 3))
    p = np.zeros((t, j, 3))
    for k, par in enumerate(PARENTS):
        if par < 0:
            g[:, k], p[:, k] = local[:, k], root_t
        else:
            g[:, k] = g[:, par] @ local[:, k]
            p[:, k] = np.einsum("tij,j->ti", g[:, par], OFFSETS[k]) + p[:, par]
    return g, p


def sequence(n: int, rng: np.random.Generator):
    tt = np.arange(n) / 60.0
    j = len(JOINTS)
    rv = np.zeros((n, j, 3))
    for k in range(j):
        for ax in range(3):
            amp = (1.5 if (k == 0 and ax == 2) else 0.5) * rng.random()
            rv[:, k, ax] = amp * np.sin(2 * np.pi * rng.uniform(0.2, 1.0) * tt + rng.uniform(0, 2 * np.pi))
    local = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(n, j, 3, 3)
    root = np.stack([np.cumsum(rng.normal(0, 0.005, n)), np.cumsum(rng.normal(0, 0.005, n)),
                     0.9 + 0.02 * np.sin(tt)], 1) + rng.uniform(-1, 1, 3) * [1, 1, 0]
    g, p = fk(local, root)
    names = sorted(MARKERS)
    mk = np.stack([np.einsum("tij,j->ti", g[:, MARKERS[nm][0]], MARKERS[nm][1]) + p[:, MARKERS[nm][0]]
                   for nm in names], 1)
    return mk, p, g


def write_h5(path, n_seq: int = 4, frames: int = 80, seed: int = 0, occlusion: float = 0.15,
             shift: float = 0.05, all_ref_occluded_every: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    names = sorted(MARKERS)
    parts = [sequence(frames, rng) for _ in range(n_seq)]
    markers = np.concatenate([p[0] for p in parts]).astype(np.float32)
    joints = np.concatenate([p[1] for p in parts]).astype(np.float32)
    rots = np.concatenate([p[2] for p in parts]).astype(np.float32)
    f_, m = markers.shape[:2]
    vis = rng.random((f_, m)) >= rng.uniform(0, 2 * occlusion, (f_, 1))
    if all_ref_occluded_every:
        ref = [names.index(r) for r in ("STRN", "L4", "RMWT", "LMWT", "RBWT", "RFWT", "LBWT", "LFWT")]
        rows = np.arange(0, f_, all_ref_occluded_every)
        vis[np.ix_(rows, ref)] = False
    shifted = vis & (rng.random((f_, m)) < shift)
    obs = markers + shifted[..., None] * rng.uniform(-0.05, 0.05, (f_, m, 3)).astype(np.float32)
    obs[~vis] = np.nan
    write_arrays(path, {"markers": markers, "observed": obs, "visible": vis, "shifted": shifted, "joints": joints,
                        "joint_rotations": rots}, names, JOINTS, PARENTS, frames,
                 sources=[f"take{i // 2}" for i in range(n_seq)])
    return {"markers": markers, "observed": obs, "visible": vis, "joints": joints, "joint_rotations": rots}


def write_arrays(path, arrays: dict, marker_names, joint_names, parents, frames: int, sources) -> None:
    """Write per-frame ``arrays`` (``markers``, ``observed``, ``visible``, ``shifted``, ``joints``,
    ``joint_rotations``) of ``len(sources)`` sequences of ``frames`` frames each in the HDF5 schema."""
    n_seq = len(sources)
    with h5py.File(path, "w") as f:
        kw = dict(chunks=True, compression="lzf")
        for key in ("markers", "observed", "visible"):
            f.create_dataset(key, data=arrays[key], **kw)
        f.create_dataset("camera_count", data=(arrays["visible"] * 3).astype(np.uint8), **kw)
        for key in ("shifted", "joints", "joint_rotations"):
            f.create_dataset(key, data=arrays[key], **kw)
        g = f.create_group("sequences")
        st = h5py.string_dtype("utf-8")
        g["start"] = np.arange(n_seq, dtype=np.int64) * frames
        g["length"] = np.full(n_seq, frames, dtype=np.int64)
        g.create_dataset("name", data=[f"seq{i}" for i in range(n_seq)], dtype=st)
        g.create_dataset("source", data=list(sources), dtype=st)
        g.create_dataset("layout", data=["synthetic"] * n_seq, dtype=st)
        g.create_dataset("body", data=["{}"] * n_seq, dtype=st)
        g["fps"] = np.full(n_seq, 60.0)
        g["seed"] = np.arange(n_seq, dtype=np.uint64)
        f.attrs["marker_names"] = list(marker_names)
        f.attrs["joint_names"] = list(joint_names)
        f.attrs["joint_parents"] = np.array(parents, dtype=np.int64)
        f.attrs["units"] = "m"
        f.attrs["up_axis"] = "Z"
        f.attrs["rig_yaml"] = ""
        f.attrs["generator_version"] = "synthetic-test"
        f.attrs["config"] = "{}"
