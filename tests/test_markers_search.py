"""The rest-mesh searches behind binding and jitter (issue 13's speed-up): the screened closest-point search gives
the k-d tree search's answers bit for bit, ties included, and the batched ray cast the per-ray one's."""
from __future__ import annotations

import numpy as np
import pytest

from occlu.body.bank import load_body
from occlu.markers import layout as L


@pytest.fixture(scope="module")
def body():
    return load_body(3)


@pytest.fixture(scope="module")
def surface(body):
    return L.Surface(body.rest_vertices, body.faces)


def test_screened_closest_point_is_the_tree_search_bit_for_bit(body, surface):
    rng = np.random.default_rng(0)
    v = np.asarray(body.rest_vertices, np.float64)
    near = v[rng.integers(len(v), size=300)] + rng.normal(0.0, 0.01, (300, 3))  # jittered markers' distance
    on_vertices = v[rng.integers(len(v), size=100)]  # closest to a shared vertex: ties the tree order breaks
    far = rng.uniform(-1.0, 2.0, (60, 3))
    points = np.concatenate([near, on_vertices, far])
    tri, pt = surface.closest(points)
    tri_ref, pt_ref = surface.closest_by_tree(points)
    np.testing.assert_array_equal(tri, tri_ref)
    assert pt.tobytes() == pt_ref.tobytes()
    np.testing.assert_allclose(pt[300:400], on_vertices, atol=1e-12)  # a vertex is its own closest point


def _cast_one_ray_at_a_time(origins, dirs, tri):
    """The reference: every triangle for every ray, nearest forward hit, first triangle on a tie."""
    face = np.full(len(origins), -1)
    dist = np.full(len(origins), np.inf)
    for i in range(len(origins)):
        f, t = L._ray_first_hits(origins[i:i + 1], dirs[i:i + 1], tri)
        face[i], dist[i] = f[0], t[0]
    return face, dist


def test_batched_ray_cast_is_the_one_ray_at_a_time_cast(body, surface):
    rng = np.random.default_rng(1)
    joints = body.skeleton.rest_global()[:, :3, 3]
    origins = joints[rng.integers(len(joints), size=40)] + rng.normal(0.0, 0.02, (40, 3))
    dirs = rng.normal(size=(40, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins[-1] = [5.0, 5.0, 5.0]  # a ray that misses the body
    dirs[-1] = [1.0, 0.0, 0.0]
    face, dist = L._cast(origins, dirs, surface.tri, surface)
    face_ref, dist_ref = _cast_one_ray_at_a_time(origins, dirs, surface.tri)
    np.testing.assert_array_equal(face, face_ref)
    assert dist.tobytes() == dist_ref.tobytes()
    assert face[-1] == -1 and (face[:-1] >= 0).sum() > 30


def test_surface_cache_is_bounded_and_reused(monkeypatch):
    monkeypatch.setattr(L, "_SURFACE_CACHE", {})
    monkeypatch.setattr(L, "SURFACE_CACHE_SIZE", 2)
    a, b, c = load_body(0), load_body(1), load_body(2)
    sa = L.body_surface(a)
    assert L.body_surface(a) is sa
    L.body_surface(b)
    L.body_surface(c)  # evicts a, the least recently used
    assert len(L._SURFACE_CACHE) == 2
    assert L.body_surface(a) is not sa


def test_closest_rejects_bad_points(surface):
    with pytest.raises(ValueError, match="finite"):
        surface.closest(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        surface.closest(np.zeros(3))
