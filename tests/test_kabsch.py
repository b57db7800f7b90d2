"""The numba Kabsch kernels against an SVD reference written out in numpy."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from solver.capture.kabsch import best_rotations, local_frames


def svd_kabsch(h: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations maximising trace(R h) for (N, 3, 3) h: V diag(1, 1, det) U^T."""
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", vt, u)))
    vt = vt.copy()
    vt[:, 2] *= d[:, None]
    return np.einsum("nji,nkj->nik", vt, u)


def test_best_rotations_match_svd_on_every_kind_of_matrix():
    rng = np.random.default_rng(1)
    near = Rotation.random(300, random_state=2).as_matrix().transpose(0, 2, 1) + 0.05 * rng.normal(size=(300, 3, 3))
    wild = rng.normal(size=(300, 3, 3))                       # about half with a negative determinant: SVD path
    rank2 = rng.normal(size=(50, 3, 3))
    rank2[:, :, 2] = rank2[:, :, 0] + rank2[:, :, 1]          # near singular: SVD path, still a rotation
    h = np.concatenate([near, wild, rank2])
    r = best_rotations(h.reshape(-1, 9).T).T.reshape(-1, 3, 3)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.einsum("nki,nkj->nij", r, r), np.broadcast_to(np.eye(3), r.shape), atol=1e-9)
    # the objective trace(R h) is the SVD solution's (R itself is not unique for a rank-2 h)
    ref = svd_kabsch(h)
    np.testing.assert_allclose(np.einsum("nij,nji->n", r, h), np.einsum("nij,nji->n", ref, h), atol=1e-9)
    np.testing.assert_allclose(r[:600], ref[:600], atol=1e-9)


def test_best_rotations_nan_where_h_is_not_finite():
    h = np.tile(np.eye(3).reshape(9, 1), (1, 3))
    h[4, 1] = np.nan
    r = best_rotations(h)
    assert np.isnan(r[:, 1]).all()
    np.testing.assert_allclose(r[:, [0, 2]], h[:, [0, 2]], atol=1e-12)


def test_local_frames_recover_a_known_motion():
    rng = np.random.default_rng(3)
    ref = rng.normal(size=(6, 3))
    w = rng.random(6) + 0.1
    w /= w.sum()
    ref -= w @ ref
    rot = Rotation.random(40, random_state=4).as_matrix()
    shift = rng.normal(size=(40, 3))
    noise = 1e-3 * rng.normal(size=(40, 6, 3))
    p = np.einsum("nji,kj->nki", rot, ref) + shift[:, None] + noise    # R^T ref + shift: R carries it back
    c, r, dev = local_frames(p, w, ref)
    np.testing.assert_allclose(c, np.einsum("nki,k->ni", p, w), atol=1e-12)
    x = p - c[:, None]
    h = np.einsum("nki,kj->nij", x * w[:, None], ref)
    np.testing.assert_allclose(r, svd_kabsch(h), atol=1e-9)
    np.testing.assert_allclose(r, rot, atol=1e-2)
    np.testing.assert_allclose(dev, np.einsum("nij,nkj->nki", r, x) - ref, atol=1e-12)


@pytest.mark.parametrize("n", [0, 1])
def test_small_batches(n):
    h = np.tile(np.eye(3).reshape(9, 1), (1, n))
    assert best_rotations(h).shape == (9, n)
    assert local_frames(np.zeros((n, 3, 3)) + np.eye(3), np.full(3, 1 / 3), np.eye(3) - 1 / 3)[1].shape == (n, 3, 3)


@pytest.mark.parametrize("k", [3, 4])
def test_rigid_moves_carry_the_target_with_its_donors(k):
    from solver.capture.kabsch import rigid_moves

    rng = np.random.default_rng(5)
    body = rng.normal(scale=0.1, size=(5, 3))                 # target 0, donors 1..4 of one rigid body
    rot = Rotation.random(20, random_state=6).as_matrix()
    pos = np.einsum("tij,mj->tmi", rot, body) + rng.normal(size=(20, 1, 3))
    frm, to = np.arange(10), np.arange(10, 20)
    members = np.tile(np.array([1, 2, 3, 4])[:k], (10, 1))
    weight = np.ones((10, k))
    if k == 4:                                                # padding repeats a member with weight 0
        weight[:5, 3] = 0.0
        members[:5, 3] = 1
    moved, spread = rigid_moves(pos, frm, to, members, weight, 0)
    np.testing.assert_allclose(moved, pos[to, 0], atol=1e-12)
    assert (spread > 0.005).all()
    line = pos.copy()
    line[:, 3] = 2 * line[:, 2] - line[:, 1]                  # donors on one line: no spread off it
    _, flat = rigid_moves(line, frm, to, np.tile([1, 2, 3], (10, 1)), np.ones((10, 3)), 0)
    assert (flat < 1e-3).all()                                # (closed form: ~1e-4 of rounding; the fill needs 5 mm)
