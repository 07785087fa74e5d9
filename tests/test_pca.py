"""nglo_rt.pca_normals: exact on planes and spheres, equivariant, validated."""

from __future__ import annotations

import numpy as np
import pytest

import nglo_rt


def _unoriented_error_deg(a, b):
    cos = np.abs((a * b).sum(1)) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, 0, 1)))


def test_plane_normals_are_exact_and_unit():
    rng = np.random.default_rng(0)
    uv = rng.random((2000, 2))
    normal = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    a = np.cross(normal, [0, 0, 1.0]); a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    pts = 1e6 + uv[:, :1] * a + uv[:, 1:] * b  # tilted plane far from the origin
    n = nglo_rt.pca_normals(pts, k=12)
    assert n.dtype == np.float32 and n.shape == (2000, 3)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    assert _unoriented_error_deg(n, np.tile(normal, (2000, 1))).max() < 1e-2


def test_sphere_normals_are_close_to_radial():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(20000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    err = _unoriented_error_deg(nglo_rt.pca_normals(p, k=16), p)
    assert np.sqrt((err**2).mean()) < 1.0


def test_rotation_equivariance_and_thread_determinism():
    rng = np.random.default_rng(2)
    p = rng.normal(size=(3000, 3)) * [1.0, 0.6, 0.3]
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    n = nglo_rt.pca_normals(p, k=20, num_threads=1)
    n_rot = nglo_rt.pca_normals(p @ q.T, k=20, num_threads=2)
    # float32 output: arccos resolves about 0.015 deg near 0
    assert _unoriented_error_deg((n @ q.T).astype(np.float64), n_rot.astype(np.float64)).max() < 0.05
    np.testing.assert_array_equal(n, nglo_rt.pca_normals(p, k=20, num_threads=3))


def test_sign_rule_and_coincident_points():
    n = nglo_rt.pca_normals(np.zeros((5, 3)), k=3)
    np.testing.assert_array_equal(n, np.tile([0, 0, 1.0], (5, 1)))
    n = nglo_rt.pca_normals(np.random.default_rng(3).normal(size=(500, 3)), k=10)
    big = np.abs(n).argmax(1)
    assert np.all(n[np.arange(500), big] > 0)


@pytest.mark.parametrize("k,match", [(2, r"k must be \[3, 10\]"), (11, r"k must be \[3, 10\]")])
def test_bad_k(k, match):
    with pytest.raises(ValueError, match=match):
        nglo_rt.pca_normals(np.random.default_rng(0).random((10, 3)), k=k)


def test_too_few_points():
    with pytest.raises(ValueError, match="at least 3 points"):
        nglo_rt.pca_normals(np.zeros((2, 3)))
