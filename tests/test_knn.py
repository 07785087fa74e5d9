"""nglo_rt.knn and nglo_rt.KDTree against brute force, on random and adversarial inputs, and
their input validation."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import nglo_rt


def brute_force(points: np.ndarray, queries: np.ndarray, k: int):
    """Exact kNN in float64, ordered by (distance, index)."""
    d2 = ((queries[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    order = np.lexsort((np.broadcast_to(np.arange(len(points)), d2.shape), d2), axis=-1)
    idx = order[:, :k]
    return idx, np.sqrt(np.take_along_axis(d2, idx, axis=1))


def assert_matches_brute_force(points, queries, k, indices, distances, *, rtol=1e-6):
    """Distances match; indices match wherever the k-th distance is not tied within tolerance."""
    p = np.asarray(points, dtype=np.float64)
    q = p if queries is None else np.asarray(queries, dtype=np.float64)
    ref_idx, ref_d = brute_force(p, q, k)
    scale = max(1.0, float(np.abs(p - p.mean(0)).max()))
    np.testing.assert_allclose(distances, ref_d, rtol=rtol, atol=1e-6 * scale)
    # The distances the returned indices really have must be the reference distances.
    own = np.linalg.norm(q[:, None, :] - p[indices], axis=-1)
    np.testing.assert_allclose(own, ref_d, rtol=rtol, atol=1e-6 * scale)
    assert indices.dtype == np.int64 and distances.dtype == np.float32
    assert indices.shape == distances.shape == (len(q), k)
    assert np.all(np.diff(distances, axis=1) >= 0)
    # Each row holds k distinct points.
    assert all(len(set(r)) == k for r in indices.tolist())


@pytest.mark.parametrize("n,k", [(1, 1), (2, 2), (50, 1), (200, 8), (500, 64), (300, 300)])
def test_random_self_query(n, k):
    pts = np.random.default_rng(n + k).normal(size=(n, 3))
    dist, idx = nglo_rt.knn(pts, k)
    assert_matches_brute_force(pts, None, k, idx, dist)
    np.testing.assert_array_equal(idx, brute_force(pts, pts, k)[0])  # no ties in random data
    np.testing.assert_array_equal(idx[:, 0], np.arange(n))


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_separate_queries_and_threads(threads):
    rng = np.random.default_rng(7)
    pts, qs = rng.random((400, 3)), rng.random((1000, 3)) * 1.4 - 0.2  # some queries outside
    dist, idx = nglo_rt.knn(pts, 10, queries=qs, num_threads=threads)
    assert_matches_brute_force(pts, qs, 10, idx, dist)
    np.testing.assert_array_equal(idx, brute_force(pts, qs, 10)[0])


def test_results_do_not_depend_on_thread_count():
    pts = np.random.default_rng(1).random((3000, 3))
    ref = nglo_rt.knn(pts, 20, num_threads=1)
    for t in (2, 4, 7):
        got = nglo_rt.knn(pts, 20, num_threads=t)
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])


def test_exact_ties_are_ordered_by_index():
    # A lattice: many neighbours at exactly equal distances.
    g = np.arange(6, dtype=np.float64)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pts = pts[np.random.default_rng(3).permutation(len(pts))]
    for k in (7, 19, 27, 100):
        dist, idx = nglo_rt.knn(pts, k)
        assert_matches_brute_force(pts, None, k, idx, dist)
        ref = brute_force(pts, pts, k)[0]
        # Self first, then (distance, index) order: equal to brute force except where the query
        # itself would not be first by index among zero-distance points (there are none here).
        np.testing.assert_array_equal(idx, ref)


def test_large_k_rows_equal_brute_force():
    # Large k takes the buffered result set, the radix-sorted rows and the bound carried over
    # from the previous query of the kd-tree order.
    pts = np.random.default_rng(5).normal(size=(3000, 3)) * [1.0, 0.5, 0.05]
    dist, idx = nglo_rt.knn(pts, 512)
    ref_idx, ref_d = brute_force(pts, pts, 512)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_allclose(dist, ref_d, rtol=1e-6)


def test_large_k_exact_ties_are_ordered_by_index():
    g = np.arange(10, dtype=np.float64)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pts = pts[np.random.default_rng(4).permutation(len(pts))]
    dist, idx = nglo_rt.knn(pts, 300)
    np.testing.assert_array_equal(idx, brute_force(pts, pts, 300)[0])


def test_large_k_on_coincident_points():
    pts = np.zeros((600, 3))
    dist, idx = nglo_rt.knn(pts, 500)
    for i in (0, 1, 299, 599):
        assert idx[i].tolist() == [i] + [j for j in range(600) if j != i][:499]
    np.testing.assert_array_equal(dist, 0.0)


@pytest.mark.parametrize("crowd", [3, 20, 200])
def test_large_k_rows_with_crowded_distances(crowd):
    # Rows of large k are ordered by a counting sort on steps of squared distance, then by
    # insertion within a step (or by the radix sort where a step is crowded): clusters of
    # `crowd` points a hair apart put many near-equal and equal distances into one step.
    rng = np.random.default_rng(7)
    centres = rng.random((3000 // crowd, 3))
    pts = np.repeat(centres, crowd, axis=0) + rng.normal(scale=1e-9, size=(len(centres) * crowd, 3))
    pts[::2] = np.repeat(centres, crowd, axis=0)[::2]  # half of them exactly on the centres
    pts = pts[rng.permutation(len(pts))]
    dist, idx = nglo_rt.knn(pts, 256)
    d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
    key = np.broadcast_to(np.arange(len(pts)), d2.shape).copy()
    np.fill_diagonal(key, -1)
    order = np.lexsort((key, d2), axis=-1)[:, :256]
    np.testing.assert_array_equal(idx, order)


@pytest.mark.parametrize("k", [16, 60, 512])
def test_ties_beside_many_coincident_points_are_ordered_by_index(k):
    # A third of the cloud on one spot: rows near it hold a thousand points tied at one
    # distance, across many cells, of which the lowest indices must be kept (a tree walk that
    # rounds a cell's distance above its points' could drop some; rows of large k there also
    # hold far more than k points within their bound, which the box collection cuts back).
    rng = np.random.default_rng(6)
    pts = np.concatenate([np.full((1000, 3), 0.25), rng.random((2000, 3))])
    pts = pts[rng.permutation(len(pts))]
    d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
    key = np.broadcast_to(np.arange(len(pts)), d2.shape).copy()
    order = np.lexsort((key, d2), axis=-1)[:, :k]
    dist, idx = nglo_rt.knn(pts, k, queries=pts)  # separate queries: ties by index alone
    np.testing.assert_array_equal(idx, order)
    np.testing.assert_allclose(dist, np.sqrt(np.take_along_axis(d2, order, 1)), atol=1e-12)
    np.fill_diagonal(key, -1)  # a self query lists each point first, before the points on it
    order = np.lexsort((key, d2), axis=-1)[:, :k]
    dist, idx = nglo_rt.knn(pts, k)
    np.testing.assert_array_equal(idx, order)
    np.testing.assert_allclose(dist, np.sqrt(np.take_along_axis(d2, order, 1)), atol=1e-12)


def test_duplicate_points_self_first_then_by_index():
    base = np.random.default_rng(4).random((30, 3))
    pts = np.concatenate([base, base, base])  # every point three times
    dist, idx = nglo_rt.knn(pts, 3)
    n = len(base)
    np.testing.assert_array_equal(idx[:, 0], np.arange(3 * n))
    np.testing.assert_array_equal(dist, 0.0)
    for i in range(3 * n):
        copies = sorted({i % n, i % n + n, i % n + 2 * n} - {i})
        assert idx[i, 1:].tolist() == copies


def test_all_points_identical():
    pts = np.ones((10, 3))
    dist, idx = nglo_rt.knn(pts, 10)
    for i in range(10):
        assert idx[i].tolist() == [i] + [j for j in range(10) if j != i]
    np.testing.assert_array_equal(dist, 0.0)


@pytest.mark.parametrize(
    "make",
    [
        lambda t: np.stack([t, 2 * t, -t], 1),  # collinear
        lambda t: np.stack([np.cos(7 * t), np.sin(3 * t), np.zeros_like(t)], 1),  # coplanar
    ],
    ids=["collinear", "coplanar"],
)
def test_degenerate_layouts(make):
    t = np.random.default_rng(5).random(400)
    pts = make(t)
    dist, idx = nglo_rt.knn(pts, 12)
    assert_matches_brute_force(pts, None, 12, idx, dist)


def test_k_equals_n_returns_every_point():
    pts = np.random.default_rng(6).random((64, 3))
    _, idx = nglo_rt.knn(pts, 64)
    np.testing.assert_array_equal(np.sort(idx, axis=1), np.tile(np.arange(64), (64, 1)))


def test_single_point():
    dist, idx = nglo_rt.knn([[1.0, 2.0, 3.0]], 1)
    assert idx.tolist() == [[0]] and dist.tolist() == [[0.0]]
    dist, idx = nglo_rt.knn([[1.0, 2.0, 3.0]], 1, queries=[[1.0, 2.0, 5.0]])
    assert idx.tolist() == [[0]] and dist.tolist() == [[2.0]]


def test_large_offsets_keep_float64_precision():
    rng = np.random.default_rng(8)
    local = rng.random((2000, 3))  # a 1 m cloud...
    pts = local + np.array([4.5e6, 5.2e6, 1.0e6])  # ...georeferenced
    dist, idx = nglo_rt.knn(pts, 16)
    ref_idx, ref_d = brute_force(local, local, 16)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_allclose(dist, ref_d, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int32, np.int64, np.uint8])
def test_real_dtypes_accepted(dtype):
    pts = (np.random.default_rng(9).random((100, 3)) * 50).astype(dtype)
    dist, idx = nglo_rt.knn(pts, 5)
    assert_matches_brute_force(pts, None, 5, idx, dist)


def test_non_contiguous_and_list_inputs():
    big = np.random.default_rng(10).random((200, 6))
    view = big[::2, ::2]  # strided, not contiguous
    dist, idx = nglo_rt.knn(view, 4)
    assert_matches_brute_force(view, None, 4, idx, dist)
    _, idx2 = nglo_rt.knn(view.tolist(), 4)
    np.testing.assert_array_equal(idx, idx2)


def test_integer_like_k_and_queries_outside_cloud():
    pts = np.random.default_rng(11).random((50, 3))
    dist, idx = nglo_rt.knn(pts, np.int64(3), queries=np.full((2, 3), 1e3))
    assert_matches_brute_force(pts, np.full((2, 3), 1e3), 3, idx, dist)


# --- validation ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad,match",
    [
        (np.zeros((5, 2)), r"shape \(N, 3\), got shape \(5, 2\)"),
        (np.zeros(9), r"shape \(N, 3\), got shape \(9,\)"),
        (np.zeros((2, 3, 1)), r"shape \(N, 3\), got shape \(2, 3, 1\)"),
        (np.zeros((0, 3)), r"empty"),
        (np.zeros((4, 3), dtype=complex), r"real numbers.*complex128"),
        (np.zeros((4, 3), dtype=bool), r"real numbers.*bool"),
        (np.array([["a", "b", "c"]]), r"real numbers"),
        ([[1.0, 2.0, 3.0], [1.0, 2.0]], r"\(N, 3\) array"),
    ],
)
def test_bad_points(bad, match):
    with pytest.raises(ValueError, match=match):
        nglo_rt.knn(bad, 1)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_points_and_queries(value):
    pts = np.zeros((5, 3))
    pts[3, 1] = value
    with pytest.raises(ValueError, match=r"points contains non-finite.*row 3"):
        nglo_rt.knn(pts, 1)
    with pytest.raises(ValueError, match=r"queries contains non-finite.*row 3"):
        nglo_rt.knn(np.zeros((5, 3)), 1, queries=pts)


@pytest.mark.parametrize("k", [0, -1, 6])
def test_k_out_of_range(k):
    with pytest.raises(ValueError, match=r"k must be \[1, 5\]"):
        nglo_rt.knn(np.random.default_rng(0).random((5, 3)), k)


@pytest.mark.parametrize("k", [2.0, "3", True, None])
def test_k_not_an_integer(k):
    with pytest.raises(TypeError, match="k must be an integer"):
        nglo_rt.knn(np.zeros((5, 3)), k)


@pytest.mark.parametrize("threads,exc", [(0, ValueError), (-2, ValueError), (1.5, TypeError)])
def test_bad_num_threads(threads, exc):
    with pytest.raises(exc, match="num_threads"):
        nglo_rt.knn(np.zeros((5, 3)), 1, num_threads=threads)


def test_bad_queries_shape():
    with pytest.raises(ValueError, match=r"queries must have shape \(N, 3\)"):
        nglo_rt.knn(np.zeros((5, 3)), 1, queries=np.zeros((4, 4)))


def test_core_rejects_bad_input_without_crashing():
    # The compiled layer validates too: misuse raises instead of crashing the interpreter.
    index = nglo_rt._core.KnnIndex(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="k must be in"):
        index.query_self(4, 1)
    with pytest.raises(ValueError, match="non-finite"):
        nglo_rt._core.KnnIndex(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match="empty"):
        nglo_rt._core.KnnIndex(np.zeros((0, 3)))


# --- KDTree --------------------------------------------------------------------------------


def test_knn_returns_distances_then_indices():
    pts = np.random.default_rng(12).random((40, 3))
    first, second = nglo_rt.knn(pts, 4)
    assert first.dtype == np.float32 and second.dtype == np.int64  # SciPy's order
    first, second = nglo_rt.KDTree(pts).query(pts[:3], 4)
    assert first.dtype == np.float32 and second.dtype == np.int64


@pytest.mark.parametrize("k", [1, 7, 19, 27, 100])
def test_kdtree_query_matches_brute_force_with_ties_by_index(k):
    # A shuffled lattice and queries on lattice points, half-way points and outside: many exact
    # ties, which must come back ordered by index.
    g = np.arange(6, dtype=np.float64)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pts = pts[np.random.default_rng(13).permutation(len(pts))]
    qs = np.concatenate([pts[:20], pts[20:40] + 0.5, [[-3.0, 2.0, 9.0], [2.5, 2.5, 2.5]]])
    tree = nglo_rt.KDTree(pts)
    dist, idx = tree.query(qs, k)
    ref_idx, ref_d = brute_force(pts, qs, k)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_allclose(dist, ref_d, rtol=1e-6, atol=1e-6)
    assert dist.shape == idx.shape == (len(qs), k)


def test_kdtree_query_self_matches_brute_force():
    pts = np.random.default_rng(14).normal(size=(300, 3))
    dist, idx = nglo_rt.KDTree(pts).query_self(9)
    assert_matches_brute_force(pts, None, 9, idx, dist)
    np.testing.assert_array_equal(idx, brute_force(pts, pts, 9)[0])
    np.testing.assert_array_equal(idx[:, 0], np.arange(300))


def test_kdtree_reuse_gives_the_results_of_knn():
    rng = np.random.default_rng(15)
    pts = rng.random((2000, 3)) + 1e5  # an offset, as georeferenced data has
    tree = nglo_rt.KDTree(pts)
    assert len(tree) == tree.n == 2000
    for k, threads in [(1, 1), (8, 2), (33, 3), (8, 1)]:
        qs = rng.random((500, 3)) * 1.2 - 0.1 + 1e5
        for got, want in zip(tree.query(qs, k, num_threads=threads),
                             nglo_rt.knn(pts, k, queries=qs, num_threads=threads)):
            np.testing.assert_array_equal(got, want)
        for got, want in zip(tree.query_self(k, num_threads=threads),
                             nglo_rt.knn(pts, k, num_threads=threads)):
            np.testing.assert_array_equal(got, want)


def test_kdtree_keeps_its_own_copy():
    pts = np.random.default_rng(16).random((100, 3))
    tree = nglo_rt.KDTree(pts)
    before = tree.query_self(5)
    pts[:] = 0.0
    for got, want in zip(tree.query_self(5), before):
        np.testing.assert_array_equal(got, want)


def test_kdtree_from_several_python_threads():
    rng = np.random.default_rng(17)
    pts, qs = rng.random((20_000, 3)), rng.random((20_000, 3))
    tree = nglo_rt.KDTree(pts)
    want = tree.query(qs, 16, num_threads=1)
    got = [None] * 4

    def work(i):
        got[i] = tree.query(qs, 16, num_threads=1)

    workers = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    for g in got:
        np.testing.assert_array_equal(g[0], want[0])
        np.testing.assert_array_equal(g[1], want[1])


@pytest.mark.parametrize(
    "bad,match",
    [
        (np.zeros((5, 2)), r"points must have shape \(N, 3\), got shape \(5, 2\)"),
        (np.zeros((0, 3)), r"points is empty"),
        (np.zeros((4, 3), dtype=complex), r"points must hold real numbers.*complex128"),
        (np.array([[0.0, np.nan, 0.0]]), r"points contains non-finite.*row 0"),
    ],
)
def test_kdtree_bad_points(bad, match):
    with pytest.raises(ValueError, match=match):
        nglo_rt.KDTree(bad)


def test_kdtree_bad_queries():
    tree = nglo_rt.KDTree(np.random.default_rng(18).random((5, 3)))
    with pytest.raises(ValueError, match=r"x must have shape \(N, 3\), got shape \(4, 4\)"):
        tree.query(np.zeros((4, 4)), 1)
    with pytest.raises(ValueError, match=r"x must have shape \(N, 3\), got shape \(3,\)"):
        tree.query([0.0, 0.0, 0.0], 1)  # one position is still a (1, 3) array
    with pytest.raises(ValueError, match=r"x contains non-finite.*row 1"):
        tree.query([[0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]], 1)
    with pytest.raises(ValueError, match=r"x must hold real numbers"):
        tree.query(np.zeros((2, 3), dtype=bool), 1)
    with pytest.raises(TypeError, match=r"query_self\(k\)"):
        tree.query(None, 1)


@pytest.mark.parametrize("k,exc,match", [(0, ValueError, r"k must be \[1, 5\]"),
                                         (6, ValueError, r"k must be \[1, 5\]"),
                                         (2.0, TypeError, "k must be an integer"),
                                         (True, TypeError, "k must be an integer")])
def test_kdtree_bad_k(k, exc, match):
    tree = nglo_rt.KDTree(np.random.default_rng(19).random((5, 3)))
    with pytest.raises(exc, match=match):
        tree.query(np.zeros((2, 3)), k)
    with pytest.raises(exc, match=match):
        tree.query_self(k)


@pytest.mark.parametrize("threads,exc", [(0, ValueError), (257, ValueError), (1.5, TypeError)])
def test_kdtree_bad_num_threads(threads, exc):
    tree = nglo_rt.KDTree(np.zeros((5, 3)))
    with pytest.raises(exc, match="num_threads"):
        tree.query(np.zeros((2, 3)), 1, num_threads=threads)
    with pytest.raises(exc, match="num_threads"):
        tree.query_self(1, num_threads=threads)


def test_kdtree_num_threads_is_keyword_only():
    tree = nglo_rt.KDTree(np.zeros((5, 3)))
    with pytest.raises(TypeError):
        tree.query(np.zeros((2, 3)), 1, 2)
