"""The candidates GVO scores: multi-scale plane fits, plain and guided (``_core.scale_fits``),
and their blend."""

from __future__ import annotations

import numpy as np
import pytest
from kernel_sets import run_capped

from nglo_rt import _core

SCALES = _core.GVO_DEFAULTS["scales"]
JETS = _core.GVO_DEFAULTS["jet_scales"]
CANDIDATES = _core.GVO_DEFAULTS["candidates"]
OWN = 7  # per-candidate features before the pairwise terms


def _cloud(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3)) * [1.0, 0.6, 0.3]
    return p + 0.01 * rng.normal(size=p.shape)


def _guides(points):
    """Guide normals: the 32-NN PCA axes, turned away from the centroid."""
    g = _core.pca_normals(_core.KnnIndex(points), 32, 1)
    side = np.sign(((points - points.mean(0)) * g).sum(1))
    return np.ascontiguousarray(g * np.where(side == 0, 1, side)[:, None], dtype=np.float32)


def _brute_force(points, guides, i):
    """Axes and the first OWN features of point i's candidates (plain fits at every scale, then
    guided ones) from a full sort and weighted PCA (numpy)."""
    d = np.linalg.norm(points - points[i], axis=1)
    order = np.lexsort((np.arange(len(points)), d))
    order = np.concatenate([[i], order[order != i]])
    g = guides.astype(np.float64)
    fits = {True: [], False: []}
    for guided in (False, True):
        for k in SCALES:
            x = points[order[:k]] - points[i]
            r = np.linalg.norm(x[-1])
            r0 = np.linalg.norm(points[order[SCALES[0] - 1]] - points[i])
            taper = (1 - (np.linalg.norm(x, axis=1) / r) ** 2) ** 2  # the fits' taper
            weight = taper * ((g[order[:k]] @ g[i]) ** 4 if guided else 1)
            mean = weight @ x / weight.sum()
            w, v = np.linalg.eigh(np.cov(x.T, aweights=weight, bias=True))
            n = v[:, 0]
            fits[guided].append((n, [*(0.5 * np.log(w / r**2)), np.log(r / r0), abs(mean @ n) / r,
                                     np.log(max(1 - abs(n @ g[i]), 1e-7)),
                                     np.log(weight.sum() / taper.sum())]))
    both = fits[False] + fits[True] + [_brute_force_jet(points, order, i, k, g[i]) for k in JETS]
    return np.array([a for a, _ in both]), np.array([f for _, f in both])


def _brute_force_jet(points, order, i, k, guide):
    """Point i's jet candidate at scale k and its first OWN features: the weighted least-squares
    quadric over the plain fit's neighbours in a tangent frame of its own (numpy lstsq)."""
    x = points[order[:k]] - points[i]
    r = np.linalg.norm(x[-1])
    r0 = np.linalg.norm(points[order[SCALES[0] - 1]] - points[i])
    w = (1 - (np.linalg.norm(x, axis=1) / r) ** 2) ** 2
    plane = np.linalg.eigh(np.cov(x.T, aweights=w, bias=True))[1][:, 0]
    t1 = np.linalg.svd(plane[None])[2][1]  # any unit vector across the plane's axis
    t2 = np.cross(plane, t1)
    u, v, z = (x @ t1) / r, (x @ t2) / r, (x @ plane) / r
    basis = np.c_[np.ones(k), u, v, u * u, u * v, v * v]
    sw = np.sqrt(w)
    c = np.linalg.lstsq(basis * sw[:, None], z * sw, rcond=None)[0]
    n = plane - c[1] * t1 - c[2] * t2
    n /= np.linalg.norm(n)
    residual = np.sum(w * (z - basis @ c) ** 2) / w.sum()
    return n, [0.5 * np.log(residual), 0.5 * np.log(c[3] ** 2 + c[4] ** 2 / 2 + c[5] ** 2),
               0.5 * np.log(c[1] ** 2 + c[2] ** 2), np.log(r / r0), abs(c[0]),
               np.log(max(1 - abs(n @ guide), 1e-7)), 0.0]


def test_fits_agree_with_brute_force_weighted_pca():
    pts = _cloud()
    guides = _guides(pts)
    rows = np.array([0, 17, 999, 2500])
    axes, features = _core.scale_fits(_core.KnnIndex(pts), rows, guides, 2)
    assert CANDIDATES == 2 * len(SCALES) + len(JETS)
    assert axes.shape == (4, CANDIDATES, 3)
    assert features.shape == (4, CANDIDATES, _core.GVO_DEFAULTS["features"])
    assert _core.GVO_DEFAULTS["features"] == OWN + CANDIDATES - 1
    for j, i in enumerate(rows):
        a, f = _brute_force(pts, guides, i)
        np.testing.assert_allclose(np.abs((axes[j] * a).sum(1)), 1.0, atol=1e-5)
        np.testing.assert_allclose(features[j, :, :5], f[:, :5], atol=2e-4)
        # The disagreement with the guide is a log of 1 - cos: compare the cosines.
        np.testing.assert_allclose(np.exp(features[j, :, 5]), np.exp(f[:, 5]), atol=1e-5)
        np.testing.assert_allclose(features[j, :, 6], f[:, 6], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(axes, axis=2), 1.0, atol=1e-6)
    np.testing.assert_array_equal(features[:, :len(SCALES), 6], 0)  # plain fits keep all weight
    assert (features[:, len(SCALES):2 * len(SCALES), 6] <= 1e-6).all()
    np.testing.assert_array_equal(features[:, 2 * len(SCALES):, 6], 0)  # jets: the plain weights
    # The pairwise terms: log(1 - |a_c . a_t|) for t != c, in candidate order.
    cos = np.abs(np.einsum("si,ti->st", axes[0], axes[0]))
    for c in (0, 7, CANDIDATES - 1):
        expected = np.log(np.maximum(1 - np.delete(cos[c], c), 1e-7))
        np.testing.assert_allclose(np.exp(features[0, c, OWN:]), np.exp(expected), atol=1e-5)


def test_guided_fits_keep_to_the_face_at_a_sharp_edge():
    # Two faces of a right-angled edge, exact normals as guides: near the edge the plain fits
    # at large scales tilt towards the bisector, the guided ones stay on the point's face.
    rng = np.random.default_rng(6)
    u = rng.uniform(-1, 1, size=(4000, 2))
    top = np.c_[np.abs(u[:2000, 0]), u[:2000, 1], np.zeros(2000)]  # x >= 0, z = 0, normal +z
    side = np.c_[np.zeros(2000), u[2000:, 1], -np.abs(u[2000:, 0])]  # x = 0, z <= 0, normal -x
    pts = np.r_[top, side]
    guides = np.r_[np.tile([0, 0, 1], (2000, 1)), np.tile([-1, 0, 0], (2000, 1))].astype(np.float32)
    near = np.flatnonzero((pts[:, 0] > 0.02) & (pts[:, 0] < 0.06) & (np.abs(pts[:, 1]) < 0.5))
    axes, _ = _core.scale_fits(_core.KnnIndex(pts), near, guides, 1)
    err = np.degrees(np.arccos(np.clip(np.abs(axes[..., 2]), 0, 1)))  # to the top's normal
    big = len(SCALES) - 1
    assert err[:, big].mean() > 10  # the plain 512-point fit straddles the edge
    assert err[:, len(SCALES) + big].mean() < 1  # its guided twin does not


def test_jets_follow_a_curved_surface_at_its_border():
    # The rim of a paraboloid patch: every neighbourhood is one-sided, so plane fits tilt with
    # the curvature as their scale grows; the quadric fits do not.
    rng = np.random.default_rng(9)
    xy = rng.uniform(-1, 1, size=(20000, 2))
    pts = np.c_[xy, 0.5 * (xy ** 2).sum(1)]
    truth = np.c_[-xy, np.ones(len(xy))]
    truth /= np.linalg.norm(truth, axis=1, keepdims=True)
    index = _core.KnnIndex(pts)
    guides = _core.multiscale_pca_normals(index, [16, 32, 64, 128], 1)
    rim = np.flatnonzero(np.abs(xy).max(1) > 0.97)
    axes, _ = _core.scale_fits(index, rim, guides, 1)
    err = np.degrees(np.arccos(np.clip(np.abs(np.einsum("psi,pi->ps", axes, truth[rim])), 0, 1)))
    for j, k in enumerate(JETS):
        plain, jet = err[:, SCALES.index(k)], err[:, 2 * len(SCALES) + j]
        assert np.sqrt(np.mean(jet ** 2)) < 0.2 * np.sqrt(np.mean(plain ** 2)), k


def test_fits_are_invariant_to_rotation_translation_and_scale():
    pts = _cloud(seed=1)
    q, _ = np.linalg.qr(np.random.default_rng(2).normal(size=(3, 3)))
    moved = 7.0 * pts @ q.T + [1e3, -5.0, 2.0]
    rows = np.arange(0, 3000, 37)
    guides = _guides(pts)
    a0, f0 = _core.scale_fits(_core.KnnIndex(pts), rows, guides, 1)
    turned = np.ascontiguousarray(guides @ q.T.astype(np.float32))
    a1, f1 = _core.scale_fits(_core.KnnIndex(moved), rows, turned, 1)
    np.testing.assert_allclose(f1[..., :5], f0[..., :5], atol=1e-3)
    np.testing.assert_allclose(f1[..., 6], f0[..., 6], atol=1e-3)
    np.testing.assert_allclose(np.abs((a1 * (a0 @ q.T)).sum(-1)), 1.0, atol=1e-4)


def test_guide_signs_do_not_matter():
    # NGL's inside-out patches flip guides; the guided fits weigh neighbours by (g_i . g_j)^4.
    pts = _cloud(seed=7)
    index, guides = _core.KnnIndex(pts), _guides(pts)
    signs = np.random.default_rng(8).choice([-1, 1], size=(len(pts), 1)).astype(np.float32)
    a0, f0 = _core.scale_fits(index, None, guides, 1)
    a1, f1 = _core.scale_fits(index, None, np.ascontiguousarray(guides * signs), 1)
    np.testing.assert_array_equal(a1, a0)
    np.testing.assert_array_equal(f1, f0)


def test_all_points_equal_listed_rows_and_threads_do_not_matter():
    pts = _cloud(seed=3)
    index = _core.KnnIndex(pts)
    guides = _guides(pts)
    a_all, f_all = _core.scale_fits(index, None, guides, 1)
    rows = np.array([2999, 5, 5, 1200])
    a_rows, f_rows = _core.scale_fits(index, rows, guides, 2)
    np.testing.assert_array_equal(a_rows, a_all[rows])
    np.testing.assert_array_equal(f_rows, f_all[rows])
    a2, f2 = _core.scale_fits(index, None, guides, 2)
    np.testing.assert_array_equal(a2, a_all)
    np.testing.assert_array_equal(f2, f_all)


def test_listed_rows_in_scan_order_equal_all_points_beside_coincident_points():
    # Rows listed in a spatial order of their own (a raster) collect their 512 neighbours by box
    # from the box set kept with the index, or search the tree after a jump; every point's own
    # row comes from a self query in kd order. Both must be the same rows, so the same fits,
    # also beside a spot that a third of the points share (ties at the k-th distance).
    rng = np.random.default_rng(12)
    u, v = np.meshgrid(np.linspace(0, 1, 60), np.linspace(0, 1, 50))
    grid = np.c_[u.ravel(), v.ravel(), 0.02 * np.sin(6 * u.ravel())]
    grid += rng.normal(scale=0.002, size=grid.shape)
    pts = np.concatenate([grid, np.tile(grid[1234], (1500, 1))])
    index = _core.KnnIndex(pts)
    guides = _guides(pts)
    a_all, f_all = _core.scale_fits(index, None, guides, 2)
    rows = np.arange(len(pts))
    a_rows, f_rows = _core.scale_fits(index, rows, guides, 2)
    np.testing.assert_array_equal(a_rows, a_all)
    np.testing.assert_array_equal(f_rows, f_all)
    back = rows[::-1].copy()  # and again, now that the index keeps its boxes
    a_back, f_back = _core.scale_fits(index, back, guides, 1)
    np.testing.assert_array_equal(a_back, a_all[back])
    np.testing.assert_array_equal(f_back, f_all[back])


def test_exact_plane_and_duplicates_give_finite_features():
    rng = np.random.default_rng(4)
    plane = np.c_[rng.uniform(size=(1000, 2)), np.zeros(1000)]
    plane[:20] = plane[0]  # 20 coincident points
    guides = np.tile(np.float32([0, 0, 1]), (1000, 1))
    guides[1::2] = [1, 0, 0]  # half the guides at right angles: guided fits keep few neighbours
    axes, features = _core.scale_fits(_core.KnnIndex(plane), np.array([0, 500]), guides, 1)
    assert np.isfinite(features).all()
    np.testing.assert_allclose(np.abs(axes[1, :, 2]), 1.0, atol=1e-6)


def test_bad_input_is_rejected():
    pts = _cloud(n=600)
    index, guides = _core.KnnIndex(pts), _guides(pts)
    with pytest.raises(ValueError, match="not a point index"):
        _core.scale_fits(index, np.array([0, 600]), guides, 1)
    small = _cloud(n=300)
    with pytest.raises(ValueError, match="at least 512 points"):
        _core.scale_fits(_core.KnnIndex(small), None, _guides(small), 1)
    with pytest.raises(ValueError, match="one-dimensional"):
        _core.scale_fits(index, np.zeros((2, 2), np.int64), guides, 1)
    with pytest.raises(ValueError, match="one row per indexed point"):
        _core.scale_fits(index, None, guides[:-1], 1)
    with pytest.raises(ValueError, match=r"guides must have shape \(M, 3\)"):
        _core.scale_fits(index, None, guides[:, :2], 1)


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


FIT_CHILD = r"""
import sys
import numpy as np
from nglo_rt import _core
rng = np.random.default_rng(11)
p = rng.normal(size=(3000, 3)) * [1.0, 0.6, 0.3]
pts = p + 0.01 * rng.normal(size=p.shape)
index = _core.KnnIndex(pts)
guides = _core.pca_normals(index, 32, 1)
axes, features = _core.scale_fits(index, None, guides, 2)
np.savez(sys.argv[1], axes=axes, features=features)
"""


def test_fit_kernel_sets_give_the_same_bits(tmp_path):
    # The fits are compiled for the baseline and for AVX2 and picked once per process
    # (NGLO_RT_KERNELS caps the pick), so each runs in a child. Without fused multiply-adds the
    # lane sums are the same operations in the same order on every set. (On a CPU without AVX2
    # both children run the baseline: the test then shows only determinism.)
    base = run_capped(FIT_CHILD, tmp_path / "baseline.npz", "baseline")
    best = run_capped(FIT_CHILD, tmp_path / "best.npz", None)
    for key in ("axes", "features"):
        assert np.array_equal(base[key].view(np.uint32), best[key].view(np.uint32)), key
