import numpy as np
import torch
from scipy.spatial.transform import Rotation

from solver.rotations import geodesic_angle, matrix_to_sixd, procrustes, rotation_about_z, sixd_to_matrix


def _rand_rot(n, seed):
    return torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix())


def test_sixd_round_trip_and_orthonormal():
    r = _rand_rot(50, 0)
    assert torch.allclose(sixd_to_matrix(matrix_to_sixd(r)), r, atol=1e-10)
    x = torch.randn(20, 6, dtype=torch.float64)
    m = sixd_to_matrix(x)
    assert torch.allclose(m.transpose(-1, -2) @ m, torch.eye(3, dtype=torch.float64).expand(20, 3, 3), atol=1e-10)
    assert torch.allclose(torch.det(m), torch.ones(20, dtype=torch.float64), atol=1e-10)


def test_geodesic_angle_matches_scipy():
    r1, r2 = _rand_rot(30, 1), _rand_rot(30, 2)
    want = (Rotation.from_matrix(r1.numpy()).inv() * Rotation.from_matrix(r2.numpy())).magnitude()
    assert np.allclose(geodesic_angle(r1, r2).numpy(), want, atol=1e-6)
    assert np.allclose(geodesic_angle(r1.numpy(), r2.numpy()), want, atol=1e-6)


def test_procrustes_recovers_rigid_motion():
    rng = np.random.default_rng(3)
    src = torch.from_numpy(rng.normal(size=(40, 8, 3)))
    r = _rand_rot(40, 4)
    t = torch.from_numpy(rng.normal(size=(40, 3)))
    dst = src @ r.transpose(1, 2) + t[:, None]
    r_est, t_est = procrustes(src, dst)
    assert torch.allclose(r_est, r, atol=1e-9) and torch.allclose(t_est, t, atol=1e-9)


def test_procrustes_weights_ignore_outliers_and_never_reflect():
    rng = np.random.default_rng(5)
    src = torch.from_numpy(rng.normal(size=(10, 6, 3)))
    r = _rand_rot(10, 6)
    dst = src @ r.transpose(1, 2)
    dst[:, 0] += 5.0  # an outlier with zero weight (and NaN elsewhere)
    dst[:, 1] = float("nan")
    w = torch.ones(10, 6, dtype=torch.float64)
    w[:, :2] = 0
    r_est, _ = procrustes(src, dst, w)
    assert torch.allclose(r_est, r, atol=1e-9)
    mirrored = src * torch.tensor([-1.0, 1, 1], dtype=torch.float64)  # best fit would be a reflection
    r_m, _ = procrustes(src, mirrored)
    assert torch.allclose(torch.det(r_m), torch.ones(10, dtype=torch.float64), atol=1e-9)


def test_procrustes_too_few_points_is_identity():
    src = torch.randn(4, 5, 3, dtype=torch.float64)
    w = torch.zeros(4, 5, dtype=torch.float64)
    w[:, :2] = 1
    r, _ = procrustes(src, src + 1.0, w)
    assert torch.allclose(r, torch.eye(3, dtype=torch.float64).expand(4, 3, 3))


def test_rotation_about_z_keeps_z():
    r = rotation_about_z(np.array([0.3, -2.0]))
    v = np.array([0.2, -0.4, 1.5])
    out = r @ v
    assert np.allclose(out[:, 2], 1.5) and np.allclose(np.linalg.norm(out, axis=1), np.linalg.norm(v))
