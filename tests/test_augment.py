"""Subject augmentation (solver/augment.py): per-sequence marker displacements fixed to the bone, dropped markers,
body scale and proportions; seeded; and its use in FrameStream."""
from __future__ import annotations

import numpy as np
import pytest

import solver_synth
from solver.augment import (SEQUENCE_KEY, SubjectAugment, assign_markers, joint_axes, limb_chains)
from solver.data import FrameStream, read_frames, read_info
from occlu.formats import hdf5 as schema

PARENTS = np.array(solver_synth.PARENTS)
TRUE_JOINT = np.array([solver_synth.MARKERS[n][0] for n in sorted(solver_synth.MARKERS)])


@pytest.fixture(scope="module")
def h5(tmp_path_factory):
    path = tmp_path_factory.mktemp("aug") / "d.h5"
    solver_synth.write_h5(path, n_seq=4, frames=50, seed=0, occlusion=0.1, shift=0.1)
    return path


def _frames(path):
    info = read_info(path)
    with schema.open_file(str(path)) as f:
        fr = read_frames(f, 0, info.n_frames)
    fr[SEQUENCE_KEY] = np.repeat(info.sequences["start"], info.sequences["length"]).astype(np.int64)
    return info, fr


def _local(rot, joints, pts, mj):
    """R_j^T (p - p_j) for each marker's joint: (T, M, 3)."""
    t = np.arange(len(pts))[:, None]
    return np.einsum("tmba,tmb->tma", rot[t, mj[None]], pts - joints[t, mj[None]])


def test_assign_markers_finds_the_bone_each_marker_rides_on(h5):
    _, fr = _frames(h5)
    assert (assign_markers(fr["markers"], fr["joints"], fr["joint_rotations"]) == TRUE_JOINT).all()
    # by distance alone it is only the nearest joint: not the same on this chain (the knee markers sit 40 cm down)
    assert not (assign_markers(fr["markers"], fr["joints"]) == TRUE_JOINT).all()


def test_axes_and_chains_of_the_hierarchy():
    ax = joint_axes(PARENTS)
    assert tuple(ax[0]) == (0, 1)  # Hips -> Spine (the largest subtree)
    assert tuple(ax[2]) == (2, 3)  # Chest -> Head (first of two one-joint subtrees)
    assert tuple(ax[4]) == (0, 4)  # a leaf: from its parent
    ch = limb_chains(PARENTS)
    assert ch[0] == 0 and len({ch[1], ch[4], ch[5]}) == 3  # the root's children start chains
    assert ch[2] == ch[1]  # Spine -> Chest: one chain
    assert ch[3] != ch[2] and ch[6] != ch[3]  # Chest branches


def test_same_key_and_sequence_same_subject_others_differ():
    a = SubjectAugment()
    s1, s2 = a.subject((0, 0), 7, 14, 5), a.subject((0, 0), 7, 14, 5)
    for k in s1:
        np.testing.assert_array_equal(s1[k], s2[k])
    for other in (a.subject((0, 1), 7, 14, 5), a.subject((0, 0), 8, 14, 5), a.subject((1, 0), 7, 14, 5)):
        assert not np.allclose(other["tangent"], s1["tangent"])
    length = np.linalg.norm(s1["tangent"], axis=-1)
    assert (length >= 0.01 - 1e-12).all() and (length <= 0.03 + 1e-12).all()


def test_displacement_rides_with_the_bone_and_stays_along_the_skin(h5):
    info, fr = _frames(h5)
    mj = assign_markers(fr["markers"], fr["joints"], fr["joint_rotations"])
    aug = SubjectAugment(drop_max=0, scale_sigma=0, proportion_sigma=0, placement_normal=0.002)
    out = aug(fr, (3, 0), mj, PARENTS)
    np.testing.assert_allclose(out["joints"], fr["joints"], atol=1e-6)  # the skeleton is untouched
    d = out["markers"] - fr["markers"]
    dist = np.linalg.norm(d, axis=-1)
    assert dist.min() > 0.0095 and dist.max() < 0.031
    # in the bone's frame the displacement is the same in every frame of a sequence, other between sequences
    loc = _local(fr["joint_rotations"], fr["joints"], out["markers"], mj) - _local(
        fr["joint_rotations"], fr["joints"], fr["markers"], mj)
    seq = fr[SEQUENCE_KEY]
    for s in np.unique(seq):
        rows = loc[seq == s]
        assert np.abs(rows - rows[0]).max() < 1e-5
    assert np.abs(loc[seq == 0][0] - loc[seq == 50][0]).max() > 0.005
    # mostly tangent: the component along the radial direction (bone axis to marker) is the small normal offset
    ax = joint_axes(PARENTS)
    rot = fr["joint_rotations"]
    a = np.einsum("tmij,tmkj,tmk->tmi", rot[:, mj], rot[:, ax[mj, 0]],
                  fr["joints"][:, ax[mj, 1]] - fr["joints"][:, ax[mj, 0]])
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    r = fr["markers"] - fr["joints"][:, mj]
    radial = r - (r * a).sum(-1, keepdims=True) * a
    n = radial / np.linalg.norm(radial, axis=-1, keepdims=True)
    normal = np.abs((d * n).sum(-1))
    assert np.median(normal) < 0.004 and np.median(np.linalg.norm(d - (d * n).sum(-1, keepdims=True) * n,
                                                                   axis=-1)) > 0.01
    # observed points move with the markers: visible ones keep their measurement offset, missing stay missing
    vis = fr["visible"]
    np.testing.assert_allclose((out["observed"] - fr["observed"])[vis], d[vis], atol=1e-5)
    assert (out["visible"] == vis).all() and np.isnan(out["observed"][~vis]).all()
    assert (out["shifted"] == fr["shifted"]).all()


def test_dropped_markers_are_missing_for_the_whole_sequence(h5):
    info, fr = _frames(h5)
    mj = assign_markers(fr["markers"], fr["joints"], fr["joint_rotations"])
    aug = SubjectAugment(placement_max=0, placement_min=0, placement_normal=0, scale_sigma=0, proportion_sigma=0,
                         drop_max=3, drop_p=1.0, min_visible=1)
    out = aug(fr, (0, 0), mj, PARENTS)
    np.testing.assert_allclose(out["markers"], fr["markers"], atol=1e-6)  # targets keep every marker
    seq = fr[SEQUENCE_KEY]
    for s in np.unique(seq):
        rows = seq == s
        gone = fr["visible"][rows] & ~out["visible"][rows]
        dropped = gone.any(0)
        assert 1 <= dropped.sum() <= 3
        # a dropped marker is missing in every frame of its sequence
        assert not out["visible"][rows][:, dropped].any()
        assert np.isnan(out["observed"][rows][:, dropped]).all()
    # min_visible: a frame never drops below it
    strict = SubjectAugment(placement_max=0, placement_min=0, placement_normal=0, scale_sigma=0,
                            proportion_sigma=0, drop_max=14, drop_p=1.0, min_visible=12)
    out = strict(fr, (0, 0), mj, PARENTS)
    assert (out["visible"].sum(1) >= np.minimum(12, fr["visible"].sum(1))).all()


def test_scale_and_proportions(h5):
    info, fr = _frames(h5)
    mj = assign_markers(fr["markers"], fr["joints"], fr["joint_rotations"])
    aug = SubjectAugment(placement_max=0, placement_min=0, placement_normal=0, drop_max=0, scale_sigma=0.1,
                         proportion_sigma=0.1)
    out = aug(fr, (0, 0), mj, PARENTS)
    assert "joint_rotations" not in out or out["joint_rotations"] is fr["joint_rotations"]
    np.testing.assert_allclose(out["joints"][:, 0], fr["joints"][:, 0], atol=1e-6)  # about the root
    seq = fr[SEQUENCE_KEY]
    chains = limb_chains(PARENTS)
    for s in np.unique(seq):
        rows = seq == s
        sub = aug.subject((0, 0), int(s), len(mj), int(chains.max()) + 1)
        for j, p in enumerate(PARENTS):
            if p < 0:
                continue
            ratio = (np.linalg.norm(out["joints"][rows, j] - out["joints"][rows, p], axis=-1)
                     / np.linalg.norm(fr["joints"][rows, j] - fr["joints"][rows, p], axis=-1))
            np.testing.assert_allclose(ratio, sub["scale"] * sub["chain_scale"][chains[j]], rtol=1e-4)
        # markers keep their place on the bone, the offset scaled with the body
        lo = _local(fr["joint_rotations"][rows], out["joints"][rows], out["markers"][rows], mj)
        li = _local(fr["joint_rotations"][rows], fr["joints"][rows], fr["markers"][rows], mj)
        np.testing.assert_allclose(lo, li * sub["scale"], atol=1e-5)
    assert not np.allclose(out["joints"], fr["joints"], atol=1e-3)


def test_frame_stream_subjects_seeded_and_off_by_default(h5):
    info = read_info(h5)
    ranges = info.ranges()
    _, fr = _frames(h5)
    mj = assign_markers(fr["markers"], fr["joints"], fr["joint_rotations"])

    def run(subject, epoch=0, seed=0):
        s = FrameStream(h5, ranges, batch_size=32, shuffle=True, seed=seed, block=16, subject=subject,
                        marker_joint=mj, parents=PARENTS)
        s.set_epoch(epoch)
        return list(s)

    plain = run(None)
    base = FrameStream(h5, ranges, batch_size=32, shuffle=True, seed=0, block=16)
    for a, b in zip(plain, base):  # no subject: the stream is what it was
        for k in a:
            np.testing.assert_array_equal(a[k].numpy(), b[k].numpy())
    sub = SubjectAugment()
    one, two = run(sub), run(sub)
    assert all(SEQUENCE_KEY not in b for b in one)
    for a, b in zip(one, two):
        for k in a:
            np.testing.assert_array_equal(a[k].numpy(), b[k].numpy())
    other = run(sub, epoch=1)
    changed = np.concatenate([b["markers"].numpy() for b in one]) - np.concatenate([b["markers"].numpy()
                                                                                    for b in plain])
    assert np.abs(changed).max() > 0.005
    assert not all(np.array_equal(a["markers"].numpy(), b["markers"].numpy()) for a, b in zip(other, one))
    with pytest.raises(ValueError):
        FrameStream(h5, ranges, subject=sub)


def test_settings_from_the_command_line():
    from occlu.core.errors import InputError

    a = SubjectAugment.from_settings(["placement_max=0.02", "drop_max=0", "scale_sigma=0"])
    assert a.placement_max == 0.02 and a.drop_max == 0 and isinstance(a.drop_max, int) and a.scale_sigma == 0.0
    assert a.placement_min == SubjectAugment().placement_min
    for bad in (["nope=1"], ["placement_max"], ["drop_max=1.5"], ["placement_min=0.05"], ["drop_p=2"],
                ["scale_sigma=-1"]):
        with pytest.raises(InputError):
            SubjectAugment.from_settings(bad)
    sub = a.subject((0, 0), 0, 10, 3)
    assert not sub["dropped"].any() and sub["scale"] == 1.0
