"""GVO inputs built by the C++ core: patches (brute force, frame, equivariance) and candidates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nglo_rt import _core
from nglo_rt._select import argmin_candidate, solve_from_angles, weighted_plane_normals


def _wavy_surface(n, seed):
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-1, 1, (n, 2))
    z = 0.2 * np.sin(2 * uv[:, 0]) * np.cos(1.5 * uv[:, 1])
    return np.column_stack([uv, z])


def _random_rotation(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _builder(pts, counts, factors=None):
    return _core.PatchBuilder(_core.KnnIndex(pts), list(counts), list(factors or [1] * len(counts)))


def test_patches_match_brute_force_neighbours_in_an_orthonormal_frame():
    pts = _wavy_surface(1500, 0)
    m = 24
    patches, features, frames = _builder(pts, [m]).build(np.arange(1500), None, 1)
    assert patches.shape == (1500, m, 3) and patches.dtype == np.float32
    assert features.shape == (1500, m, 5)
    for i in (0, 17, 903):
        d = np.linalg.norm(pts - pts[i], axis=1)
        nearest = np.argsort(d, kind="stable")[:m]
        R = frames[i].astype(np.float64)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-5)
        expected = (pts[nearest] - pts[i]) @ R.T / d[nearest[-1]]
        np.testing.assert_allclose(patches[i], expected, atol=1e-5)
    np.testing.assert_array_equal(patches[:, 0], 0.0)  # the point itself comes first
    r = np.linalg.norm(patches, axis=2)
    assert np.all(np.diff(r, axis=1) >= -1e-5) and np.allclose(r[:, -1], 1.0, atol=1e-5)


def test_levels_reach_further_and_features_rescale_each_level():
    pts = _wavy_surface(20000, 11)
    counts, factors = [16, 8, 8], [1, 8, 64]
    patches, features, _ = _builder(pts, counts, factors).build(np.arange(0, 20000, 97), None, 2)
    r = np.linalg.norm(patches, axis=2)
    blocks = np.split(np.arange(32), np.cumsum(counts)[:-1])
    reach = [r[:, b].max(axis=1) for b in blocks]
    assert np.all(reach[0] < reach[1]) and np.all(reach[1] < reach[2])
    np.testing.assert_allclose(reach[2], 1.0, atol=1e-5)  # scaled by the farthest point
    for level, b in enumerate(blocks):
        np.testing.assert_allclose(np.linalg.norm(features[:, b, :3], axis=2).max(axis=1), 1.0, atol=1e-5)
        np.testing.assert_allclose(features[:, b, 4], level / 2)
    np.testing.assert_allclose(features[:, :, 3], r, atol=1e-6)
    # A level's points are ascending in distance and lie on the cloud.
    assert np.all(np.diff(r[:, blocks[1]], axis=1) >= -1e-5)


def test_patch_normal_is_the_pca_axis_on_the_requested_side():
    pts = _wavy_surface(1200, 1)
    builder = _builder(pts, [32])
    sides = np.tile(np.float32([0, 0, -1]), (1200, 1))
    patches, _, frames = builder.build(np.arange(1200), sides, 2)
    assert np.all(frames[:, 2, 2] < 0)
    _, _, frames_up = builder.build(np.arange(1200), -sides, 2)
    assert np.all(frames_up[:, 2, 2] > 0)
    var = patches.var(axis=1)  # the patch spreads least along its normal
    assert np.all(var[:, 2] <= var[:, 0] + 1e-7) and np.all(var[:, 2] <= var[:, 1] + 1e-7)


def test_patches_are_invariant_to_rotation_translation_and_scale():
    pts = _wavy_surface(4000, 2)
    sides = np.tile(np.float32([0, 0, 1]), (4000, 1))
    R = _random_rotation(3)
    moved = (pts @ R.T) * 7.5 + [1e5, -3e5, 2e5]
    rows = np.arange(0, 4000, 7)
    a, fa, ra = _builder(pts, [24, 8], [1, 8]).build(rows, sides, 2)
    b, fb, rb = _builder(moved, [24, 8], [1, 8]).build(
        rows, np.ascontiguousarray(sides @ R.T.astype(np.float32)), 2)
    np.testing.assert_allclose(a, b, atol=2e-4)
    np.testing.assert_allclose(fa, fb, atol=2e-4)
    np.testing.assert_allclose(ra @ R.T, rb, atol=2e-4)


def test_listed_rows_any_order_and_threads_give_the_same_patches():
    pts = _wavy_surface(1000, 4)
    builder = _builder(pts, [16, 8], [1, 4])
    full, ff, fr = builder.build(np.arange(1000), None, 1)
    rows = np.array([999, 3, 3, 500], np.int64)
    part, pf, pr = builder.build(rows, None, 2)
    np.testing.assert_array_equal(part, full[rows])
    np.testing.assert_array_equal(pf, ff[rows])
    np.testing.assert_array_equal(builder.build(np.arange(1000), None, 2)[0], full)


@pytest.mark.parametrize("counts, factors, n, message", [
    ([2], [1], 100, "patches of 2 points"),
    ([32, 32], [1], 1000, "equal length"),
    ([32, 32], [1, 8], 200, "at least 256 points"),
    ([16, 0], [1, 8], 1000, ">= 1"),
])
def test_bad_patch_levels_are_rejected(counts, factors, n, message):
    with pytest.raises(ValueError, match=message):
        _builder(_wavy_surface(n, 5), counts, factors)


def test_bad_rows_and_sides_are_rejected():
    builder = _builder(_wavy_surface(100, 6), [8])
    with pytest.raises(ValueError, match=r"rows\[1\]"):
        builder.build(np.array([0, 100]), None, 1)
    with pytest.raises(ValueError, match="sides"):
        builder.build(np.array([0]), np.zeros((99, 3), np.float32), 1)


def test_weighted_plane_ignores_zero_weight_points_and_faces_up():
    rng = np.random.default_rng(10)
    plane = np.column_stack([rng.uniform(-1, 1, (2, 40)).T, np.zeros(40)])
    tilt = np.radians(20)
    plane = plane @ np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]]).T
    outliers = rng.uniform(-1, 1, (24, 3))
    patches = np.concatenate([plane, outliers])[None].astype(np.float32)
    weights = np.concatenate([np.ones(40), np.zeros(24)])[None]
    n = weighted_plane_normals(patches, weights)[0]
    assert n[2] > 0
    np.testing.assert_allclose(n, [0, -np.sin(tilt), np.cos(tilt)], atol=1e-4)


def test_cap_candidates_lie_in_the_cap_and_are_seeded():
    rng = np.random.default_rng(7)
    d = rng.normal(size=(300, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    spread = math.radians(35)
    c = _core.cap_candidates(d, 12, spread, 5, 2)
    assert c.shape == (300, 12, 3)
    np.testing.assert_allclose(np.linalg.norm(c, axis=2), 1.0, atol=1e-6)
    np.testing.assert_allclose(c[:, 0], d, atol=1e-6)
    ang = np.arccos(np.clip(np.einsum("pkj,pj->pk", c, d), -1, 1))
    assert ang.max() == pytest.approx(spread, abs=1e-3)
    assert np.all(np.diff(ang, axis=1) > -1e-4)  # spiral: angles grow with j
    np.testing.assert_array_equal(c, _core.cap_candidates(d, 12, spread, 5, 1))
    assert not np.allclose(c, _core.cap_candidates(d, 12, spread, 6, 1))


def test_cap_candidates_reject_bad_input():
    with pytest.raises(ValueError, match="non-zero"):
        _core.cap_candidates(np.zeros((2, 3), np.float32), 4, 0.5, 0, 1)
    with pytest.raises(ValueError, match="spread"):
        _core.cap_candidates(np.ones((2, 3), np.float32), 4, 4.0, 0, 1)
    with pytest.raises(ValueError, match="K"):
        _core.cap_candidates(np.ones((2, 3), np.float32), 0, 0.5, 0, 1)


def test_least_squares_selection_recovers_the_normal_from_exact_angles():
    rng = np.random.default_rng(8)
    # Normals up to 30 degrees off the cap's axis (the cap is centred on the coarse normal).
    tilt = np.radians(rng.uniform(0, 30, 500))
    phi = rng.uniform(0, 2 * np.pi, 500)
    truth = np.column_stack([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), np.cos(tilt)])
    z = np.tile(np.float32([0, 0, 1]), (500, 1))
    cand = _core.cap_candidates(z, 16, math.radians(40), 0, 1)
    angles = np.arccos(np.clip(np.abs(np.einsum("pkj,pj->pk", cand, truth)), 0, 1))
    solved = solve_from_angles(cand, angles)
    np.testing.assert_allclose(solved, truth, atol=1e-4)
    best = argmin_candidate(cand, angles)
    assert np.all(np.einsum("pj,pj->p", best, truth) >= np.einsum("pkj,pj->pk", cand, truth).max(1) - 1e-6)
