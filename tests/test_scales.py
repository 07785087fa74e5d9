"""The candidates GVO scores: multi-scale plane fits (``_core.scale_fits``) and their blend."""

from __future__ import annotations

import numpy as np
import pytest

from nglo_rt import _core

SCALES = _core.GVO_DEFAULTS["scales"]


def _cloud(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3)) * [1.0, 0.6, 0.3]
    return p + 0.01 * rng.normal(size=p.shape)


def _brute_force(points, i):
    """Axes and the first five features of point i from a full sort and weighted PCA (numpy)."""
    d = np.linalg.norm(points - points[i], axis=1)
    order = np.lexsort((np.arange(len(points)), d))
    order = np.concatenate([[i], order[order != i]])
    axes, feats = [], []
    for k in SCALES:
        x = points[order[:k]] - points[i]
        r = np.linalg.norm(x[-1])
        weight = (1 - (np.linalg.norm(x, axis=1) / r) ** 2) ** 2  # the fits' taper
        mean = weight @ x / weight.sum()
        w, v = np.linalg.eigh(np.cov(x.T, aweights=weight, bias=True))
        n = v[:, 0]
        if len(axes) == 0:
            r0 = r
        axes.append(n)
        feats.append([*(0.5 * np.log(w / r**2)), np.log(r / r0), abs(mean @ n) / r])
    return np.array(axes), np.array(feats)


def test_fits_agree_with_brute_force_weighted_pca():
    pts = _cloud()
    rows = np.array([0, 17, 999, 2500])
    axes, features = _core.scale_fits(_core.KnnIndex(pts), rows, 2)
    assert axes.shape == (4, len(SCALES), 3) and features.shape == (4, len(SCALES), _core.GVO_DEFAULTS["features"])
    for j, i in enumerate(rows):
        a, f = _brute_force(pts, i)
        np.testing.assert_allclose(np.abs((axes[j] * a).sum(1)), 1.0, atol=1e-5)
        np.testing.assert_allclose(features[j, :, :5], f, atol=2e-4)
    np.testing.assert_allclose(np.linalg.norm(axes, axis=2), 1.0, atol=1e-6)
    # The pairwise terms: log(1 - |a_s . a_t|) for t != s, in scale order.
    cos = np.abs(np.einsum("si,ti->st", axes[0], axes[0]))
    expected = np.log(np.maximum(1 - cos[0, 1:], 1e-7))
    np.testing.assert_allclose(features[0, 0, 5:], expected, atol=1e-3)


def test_fits_are_invariant_to_rotation_translation_and_scale():
    pts = _cloud(seed=1)
    q, _ = np.linalg.qr(np.random.default_rng(2).normal(size=(3, 3)))
    moved = 7.0 * pts @ q.T + [1e3, -5.0, 2.0]
    rows = np.arange(0, 3000, 37)
    a0, f0 = _core.scale_fits(_core.KnnIndex(pts), rows, 1)
    a1, f1 = _core.scale_fits(_core.KnnIndex(moved), rows, 1)
    np.testing.assert_allclose(f1[..., :5], f0[..., :5], atol=1e-3)
    np.testing.assert_allclose(np.abs((a1 * (a0 @ q.T)).sum(-1)), 1.0, atol=1e-4)


def test_all_points_equal_listed_rows_and_threads_do_not_matter():
    pts = _cloud(seed=3)
    index = _core.KnnIndex(pts)
    a_all, f_all = _core.scale_fits(index, None, 1)
    rows = np.array([2999, 5, 5, 1200])
    a_rows, f_rows = _core.scale_fits(index, rows, 2)
    np.testing.assert_array_equal(a_rows, a_all[rows])
    np.testing.assert_array_equal(f_rows, f_all[rows])
    a2, f2 = _core.scale_fits(index, None, 2)
    np.testing.assert_array_equal(a2, a_all)
    np.testing.assert_array_equal(f2, f_all)


def test_exact_plane_and_duplicates_give_finite_features():
    rng = np.random.default_rng(4)
    plane = np.c_[rng.uniform(size=(1000, 2)), np.zeros(1000)]
    plane[:20] = plane[0]  # 20 coincident points
    axes, features = _core.scale_fits(_core.KnnIndex(plane), np.array([0, 500]), 1)
    assert np.isfinite(features).all()
    np.testing.assert_allclose(np.abs(axes[1, :, 2]), 1.0, atol=1e-6)


def test_bad_input_is_rejected():
    index = _core.KnnIndex(_cloud(n=600))
    with pytest.raises(ValueError, match="not a point index"):
        _core.scale_fits(index, np.array([0, 600]), 1)
    with pytest.raises(ValueError, match="at least 512 points"):
        _core.scale_fits(_core.KnnIndex(_cloud(n=300)), None, 1)
    with pytest.raises(ValueError, match="one-dimensional"):
        _core.scale_fits(index, np.zeros((2, 2), np.int64), 1)


def test_blend_picks_the_weighted_axis_whatever_the_signs_and_faces_the_side():
    rng = np.random.default_rng(5)
    axes = rng.normal(size=(50, 6, 3)).astype(np.float32)
    axes /= np.linalg.norm(axes, axis=2, keepdims=True)
    one_hot = np.zeros((50, 6), np.float32)
    one_hot[np.arange(50), rng.integers(0, 6, 50)] = 1
    chosen = axes[one_hot.astype(bool)]
    sides = rng.normal(size=(50, 3)).astype(np.float32)
    out = _core.blend_axes(axes * rng.choice([-1, 1], size=(50, 6, 1)).astype(np.float32), one_hot, sides)
    np.testing.assert_allclose(np.abs((out * chosen).sum(1)), 1.0, atol=1e-5)
    assert ((out * sides).sum(1) >= 0).all()
    # Equal weights on two axes 20 degrees apart: the blend bisects them.
    t = np.radians(10)
    pair = np.array([[[np.sin(t), 0, np.cos(t)], [np.sin(t), 0, -np.cos(t)]]], np.float32)  # -(-sin, 0, cos)
    mid = _core.blend_axes(pair, np.array([[0.5, 0.5]], np.float32), None)
    np.testing.assert_allclose(np.abs(mid[0]), [0, 0, 1], atol=1e-3)
