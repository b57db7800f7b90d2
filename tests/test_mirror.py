"""Left-right mirroring of training frames (solver.augment.Mirror, `mocap-solve train --mirror`)."""
from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

import solver_synth

from occlu.core.errors import InputError
from solver.augment import Mirror, other_side, side_permutation

# a symmetric body: x is its lateral axis at rest, z up
JOINTS = ["Hips", "Spine", "Head", "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg", "LeftArm", "LeftForeArm",
          "RightArm", "RightForeArm"]
PARENTS = [-1, 0, 1, 0, 3, 0, 5, 1, 7, 1, 9]
OFFSETS = np.array([[0, 0, 0], [0, 0, 0.3], [0, 0, 0.3], [0.1, 0, -0.05], [0, 0, -0.45], [-0.1, 0, -0.05],
                    [0, 0, -0.45], [0.18, 0, 0.2], [0.3, 0, 0], [-0.18, 0, 0.2], [-0.3, 0, 0]])
# marker -> (joint, offset in the joint's frame); every L marker has its R mirror, C7 / STRN / L4 on the midline
MARKERS = {"C7": (1, [0, 0.1, 0.3]), "STRN": (1, [0, -0.1, 0.2]), "L4": (0, [0, 0.1, 0.1]),
           "LFWT": (0, [0.12, -0.08, 0.05]), "RFWT": (0, [-0.12, -0.08, 0.05]),
           "LBWT": (0, [0.1, 0.1, 0.05]), "RBWT": (0, [-0.1, 0.1, 0.05]),
           "LKNE": (3, [0.05, 0, -0.45]), "RKNE": (5, [-0.05, 0, -0.45]),
           "LANK": (4, [0.04, 0.01, -0.43]), "RANK": (6, [-0.04, 0.01, -0.43]),
           "LELB": (7, [0.3, 0.03, 0]), "RELB": (9, [-0.3, 0.03, 0]),
           "LWRA": (8, [0.3, -0.02, 0.02]), "RWRA": (10, [-0.3, -0.02, 0.02])}
S = np.diag([-1.0, 1.0, 1.0])


def _pose(local, root, offsets=OFFSETS, markers=MARKERS):
    """(markers (T, M, 3) in sorted-name order, joints (T, J, 3), global rotations (T, J, 3, 3))."""
    t, j = local.shape[:2]
    g, p = np.zeros((t, j, 3, 3)), np.zeros((t, j, 3))
    for k, par in enumerate(PARENTS):
        if par < 0:
            g[:, k], p[:, k] = local[:, k], root
        else:
            g[:, k] = g[:, par] @ local[:, k]
            p[:, k] = np.einsum("tij,j->ti", g[:, par], offsets[k]) + p[:, par]
    names = sorted(markers)
    mk = np.stack([np.einsum("tij,j->ti", g[:, markers[n][0]], markers[n][1]) + p[:, markers[n][0]]
                   for n in names], 1)
    return mk, p, g


def _locals(n, rng):
    rv = rng.normal(0, 0.5, (n, len(JOINTS), 3))
    rv[:, 0] = rng.normal(0, 1.0, (n, 3))
    return Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(n, len(JOINTS), 3, 3)


def _frames(n=60, seed=0, offsets=OFFSETS, markers=MARKERS, heading=0.0):
    rng = np.random.default_rng(seed)
    local = _locals(n, rng)
    root = rng.normal(0, 0.3, (n, 3)) + [0, 0, 1.0]
    if heading:  # the whole take turned about z: world and rest mirror planes differ
        rz = Rotation.from_euler("z", heading).as_matrix()
        local[:, 0] = rz @ local[:, 0]
        root = root @ rz.T
    mk, p, g = _pose(local, root, offsets, markers)
    vis = rng.random(mk.shape[:2]) > 0.2
    obs = np.where(vis[..., None], mk, np.nan)
    return ({"markers": mk.astype(np.float32), "observed": obs.astype(np.float32), "visible": vis,
             "shifted": vis & (rng.random(vis.shape) < 0.1), "joints": p.astype(np.float32),
             "joint_rotations": g.astype(np.float32)}, local, root)


def _mirror(p=1.0, frames=None, markers=MARKERS):
    frames = frames if frames is not None else _frames(markers=markers)[0]
    return Mirror.from_frames(p, sorted(markers), JOINTS, PARENTS, frames)


def test_other_side_names():
    names = ["LeftArm", "RightArm", "LHipJoint", "RHipJoint", "L4", "LFHD", "RFHD", "hand_L", "hand_R",
             "l_knee", "r_knee", "thigh.L", "thigh.R", "Spine", "RBAK"]
    assert other_side("LeftArm", names) == "RightArm"
    assert other_side("RHipJoint", names) == "LHipJoint"
    assert other_side("L4", names) == "L4"  # a lumbar vertebra: no R4 in the set
    assert other_side("hand_L", names) == "hand_R" and other_side("r_knee", names) == "l_knee"
    assert other_side("thigh.R", names) == "thigh.L"
    assert other_side("RBAK", names) == "RBAK" and other_side("Spine", names) == "Spine"
    perm = side_permutation(names)
    assert (perm[perm] == np.arange(len(names))).all()
    assert names[perm[names.index("LFHD")]] == "RFHD"


def test_mirrored_frame_is_the_mirrored_pose():
    """With no heading the world and rest mirror planes are both x = 0: the mirrored frame must be the pose whose
    local rotations are S L S (the mirror image) with every name's counterpart, computed independently by FK."""
    frames, local, root = _frames(seed=1)
    mirror = _mirror(frames=frames)
    np.testing.assert_allclose(mirror.rest_reflection, S, atol=1e-6)
    out = mirror(frames, np.random.default_rng(0))
    jperm = side_permutation(JOINTS)
    mloc = S @ local[:, jperm] @ S
    mk, p, g = _pose(mloc, root @ S)
    mperm = side_permutation(sorted(MARKERS))
    np.testing.assert_allclose(out["joints"], p, atol=1e-5)
    np.testing.assert_allclose(out["joint_rotations"], g, atol=1e-5)
    np.testing.assert_allclose(out["markers"], mk, atol=1e-5)
    np.testing.assert_array_equal(out["visible"], frames["visible"][:, mperm])
    np.testing.assert_array_equal(out["shifted"], frames["shifted"][:, mperm])
    assert np.isnan(out["observed"][~out["visible"]]).all()
    np.testing.assert_allclose(np.linalg.det(out["joint_rotations"]), 1.0, atol=1e-5)


def test_mirroring_turned_takes_keeps_markers_on_their_bones_and_twice_is_identity():
    frames, _, _ = _frames(seed=2, heading=0.7)
    mirror = _mirror(frames=frames)
    out = mirror(frames, np.random.default_rng(0))
    # every bone's rest vector R_parent^T (p_child - p_parent) is the counterpart's: the same symmetric body
    par = np.array(PARENTS)
    kids = np.nonzero(par >= 0)[0]

    def rest(f):
        return np.einsum("tjba,tjb->tja", f["joint_rotations"][:, par[kids]].astype(np.float64),
                         (f["joints"][:, kids] - f["joints"][:, par[kids]]).astype(np.float64))

    np.testing.assert_allclose(rest(out), rest(frames), atol=1e-5)
    back = mirror(out, np.random.default_rng(1))
    for key in ("markers", "joints", "joint_rotations"):
        np.testing.assert_allclose(back[key], frames[key], atol=1e-5)
    np.testing.assert_array_equal(back["visible"], frames["visible"])


def test_share_of_frames_and_no_draw_when_off():
    frames, _, _ = _frames(n=400, seed=3)
    half = _mirror(0.5, frames)(frames, np.random.default_rng(4))
    flipped = ~np.isclose(half["joints"], frames["joints"]).all(axis=(1, 2))
    assert 0.4 < flipped.mean() < 0.6
    rng = np.random.default_rng(5)
    same = _mirror(0.0, frames)(frames, rng)
    assert same is frames and rng.random() == np.random.default_rng(5).random()


def test_lateral_marker_without_counterpart_is_refused():
    markers = dict(MARKERS, RBAK=(1, [-0.09, 0.12, 0.25]))
    with pytest.raises(InputError, match="RBAK"):
        _mirror(markers=markers)


def test_midline_marker_of_a_turned_head_is_accepted():
    # every frame of the take has the chest turned 40 degrees against the hips: a forehead marker is then 6 cm off
    # the hips' midline, and still on the body's own (measured in the rest pose, through the joint it rides on)
    markers = dict(MARKERS, FHD=(2, [0, -0.1, 0.1]))
    frames, local, root = _frames(markers=markers)
    rng = np.random.default_rng(7)
    local = Rotation.from_rotvec(rng.normal(0, 0.1, (len(local) * len(JOINTS), 3))).as_matrix().reshape(local.shape)
    local[:, 1] = Rotation.from_euler("z", 0.7).as_matrix() @ local[:, 1]
    mk, p, g = _pose(local, root, OFFSETS, markers)
    turned = dict(frames, markers=mk.astype(np.float32), joints=p.astype(np.float32),
                  joint_rotations=g.astype(np.float32))
    hips_frame = np.einsum("tba,tb->ta", g[:, 0], mk[:, sorted(markers).index("FHD")] - p[:, 0])
    assert np.median(np.abs(hips_frame[:, 0])) > 0.05
    mirror = _mirror(frames=turned, markers=markers)
    assert sorted(markers)[mirror.marker_perm[sorted(markers).index("FHD")]] == "FHD"
    moved = dict(markers, FHD=(2, [0.05, -0.1, 0.1]))  # 5 cm to the side in its own bone's frame: refused
    with pytest.raises(InputError, match="FHD"):
        _mirror(markers=moved)


def test_asymmetric_rest_pose_is_refused():
    offsets = OFFSETS.copy()
    offsets[4] = [0, 0, -0.52]  # the left shin 7 cm longer than the right
    frames, _, _ = _frames(offsets=offsets)
    with pytest.raises(InputError, match="symmetric"):
        Mirror.from_frames(1.0, sorted(MARKERS), JOINTS, PARENTS, frames)
    with pytest.raises(InputError, match="--mirror"):
        _mirror(1.5)


def _write(path, n_seq=3, frames=120):
    parts = [_frames(n=frames, seed=10 + k, heading=0.3 * k)[0] for k in range(n_seq)]
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    solver_synth.write_arrays(path, cat, sorted(MARKERS), JOINTS, PARENTS, frames,
                              sources=[f"take{i}" for i in range(n_seq)])


def test_train_cli_mirror(tmp_path):
    from cli.solve_cli import main

    data = tmp_path / "sym.h5"
    _write(data)
    common = [str(data), "--epochs", "1", "--max-steps", "2", "--batch-size", "64", "--d-model", "16",
              "--pos-layers", "1", "--rot-layers", "1", "-q", "--workers", "0"]
    runs = []
    for k, share in enumerate(("0.5", "0.5", "0")):
        out = tmp_path / f"m{k}.pt"
        r = CliRunner().invoke(main, ["train", *common, "--out", str(out), "--mirror", share])
        assert r.exit_code == 0, r.output
        runs.append(out)
    import torch

    a, b, plain = (torch.load(p, weights_only=True)["state_dict"] for p in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)  # the same seed, the same mirrored frames and weights
    assert not all(torch.equal(a[k], plain[k]) for k in a)  # and mirroring changed what was learned
    ck = torch.load(runs[0], weights_only=True)
    assert ck["training"]["train_config"]["mirror"] == 0.5
    bad = CliRunner().invoke(main, ["train", *common, "--out", str(tmp_path / "bad.pt"), "--mirror", "1.5"])
    assert bad.exit_code == 2 and not (tmp_path / "bad.pt").exists()
