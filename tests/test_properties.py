"""Property tests (hypothesis): kNN against brute force, equivariance of ``estimate`` under
rotation, scaling and translation, and results independent of the thread count."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from synthetic_shapes import box, torus

import nglo_rt

# hypothesis imports mypy_extensions while it reports a failing example, which warns; under the
# suite's filterwarnings=error that turned a failure into a pytest INTERNALERROR.
pytestmark = pytest.mark.filterwarnings(
    "ignore:mypy_extensions.TypedDict is deprecated:DeprecationWarning")

# --------------------------------------------------------------------------------------- kNN

def _brute_order(points: np.ndarray, query: np.ndarray, self_index: int | None) -> np.ndarray:
    """Indices by (squared distance, index), the query point itself first in a self query."""
    d2 = ((points - query) ** 2).sum(axis=1)
    key = np.arange(len(points)) if self_index is None else np.where(
        np.arange(len(points)) == self_index, -1, np.arange(len(points)))
    return np.lexsort((key, d2))


# Small integer coordinates: every squared distance is exact, so there are many exact ties
# (and duplicate points), and the order the API promises can be checked index for index.
grid_clouds = hnp.arrays(np.float64, st.tuples(st.integers(1, 40), st.just(3)),
                         elements=st.integers(-3, 3).map(float))
threads = st.integers(1, 4)


@settings(max_examples=60, deadline=None)
@given(points=grid_clouds, data=st.data(), num_threads=threads)
def test_knn_self_query_is_brute_force_order_with_ties_by_index(points, data, num_threads):
    k = data.draw(st.integers(1, len(points)), label="k")
    dist, idx = nglo_rt.knn(points, k, num_threads=num_threads)
    for i in range(len(points)):
        expected = _brute_order(points, points[i], self_index=i)[:k]
        np.testing.assert_array_equal(idx[i], expected)
        true = np.sqrt(((points[expected] - points[i]) ** 2).sum(axis=1))
        np.testing.assert_allclose(dist[i], true, rtol=1e-6)


@settings(max_examples=60, deadline=None)
@given(points=grid_clouds, queries=grid_clouds, data=st.data(), num_threads=threads)
def test_knn_queries_are_brute_force_order_with_ties_by_index(points, queries, data,
                                                              num_threads):
    k = data.draw(st.integers(1, len(points)), label="k")
    dist, idx = nglo_rt.knn(points, k, queries=queries, num_threads=num_threads)
    for q in range(len(queries)):
        np.testing.assert_array_equal(idx[q], _brute_order(points, queries[q], None)[:k])


# Real-valued clouds over a wide range of scales and offsets: the distances must be those of
# the true k nearest (ties cannot be checked exactly here, so compare distances).
float_clouds = st.tuples(
    hnp.arrays(np.float64, st.tuples(st.integers(2, 60), st.just(3)),
               elements=st.floats(-1, 1, allow_subnormal=False)),
    st.floats(-6, 6), st.floats(-1e6, 1e6))


@settings(max_examples=60, deadline=None)
@given(cloud=float_clouds, data=st.data(), num_threads=threads)
def test_knn_distances_are_the_k_smallest(cloud, data, num_threads):
    unit, log_scale, offset = cloud
    points = unit * 10.0 ** log_scale + offset
    k = data.draw(st.integers(1, len(points)), label="k")
    dist, idx = nglo_rt.knn(points, k, num_threads=num_threads)
    centred = unit * 10.0 ** log_scale  # the same cloud without the offset: exact distances
    d = np.sqrt(((centred[:, None, :] - centred[None, :, :]) ** 2).sum(axis=2))
    # the offset rounds coordinates to float64's spacing at |offset|; distances are float32
    tol = 1e-6 * d.max() + 4 * np.spacing(abs(offset) + np.abs(centred).max())
    assert (idx[:, 0] == np.arange(len(points))).all()
    for i in range(len(points)):
        assert len(set(idx[i])) == k
        # distances are float32: below its range (1e-45) they are 0
        np.testing.assert_allclose(dist[i], np.sort(d[i])[:k].astype(np.float32), rtol=1e-5,
                                   atol=tol)
        np.testing.assert_allclose(dist[i], d[i, idx[i]].astype(np.float32), rtol=1e-5, atol=tol)


# ------------------------------------------------------------------------- estimate (NGL)

@functools.lru_cache(maxsize=None)
def _shape(name: str):
    """A closed shape, dense enough that NGL orients it right (sparser clouds get a few percent
    of flipped normals, and which ones depends on the pose)."""
    rng = np.random.default_rng(18)
    points = torus(1000, rng)[0] if name == "torus" else box(600, rng)[0]
    normals = nglo_rt.estimate(points, refine=False, num_threads=2, seed=1)
    return points, normals


def _random_rotation(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


quaternions = hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(shape=st.sampled_from(["torus", "box"]), q=quaternions, log_scale=st.floats(-3, 3),
       offset=hnp.arrays(np.float64, 3, elements=st.floats(-1e3, 1e3)))
def test_estimate_is_equivariant_under_rotation_scale_translation(shape, q, log_scale, offset):
    points, reference = _shape(shape)
    rot, scale = _random_rotation(q), 10.0 ** log_scale
    moved = scale * points @ rot.T + offset * scale  # offsets up to 1000 object sizes
    normals = nglo_rt.estimate(moved, refine=False, num_threads=2, seed=1)
    back = normals.astype(np.float64) @ rot  # rotated back into the reference's frame
    cos = (back * reference).sum(axis=1)
    # measured: every normal within 0.05 degrees of the reference's
    assert np.mean(cos > np.cos(np.radians(2.0))) >= 0.99
    assert (cos > 0).all(), f"{np.sum(cos <= 0)} normals flipped"


# ---------------------------------------------------------------------- thread independence

@settings(max_examples=2, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32), shape=st.sampled_from(["torus", "box"]))
def test_ngl_normals_are_bit_identical_at_1_2_3_threads(seed, shape):
    points, _ = _shape(shape)
    runs = [nglo_rt.estimate(points, refine=False, seed=seed, num_threads=t) for t in (1, 2, 3)]
    for r in runs[1:]:
        np.testing.assert_array_equal(r, runs[0])


def test_refined_normals_of_large_clouds_are_bit_identical_at_1_2_3_threads():
    # From 60k points on, GVO starts on a thread of its own beside NGL's Adam steps (with 2 or
    # more threads) and its blends are turned to NGL's side afterwards; 1 thread runs the stages
    # in turn. Both must give the same bits, and so must the thread beside and the fit's thread
    # sharing the chunks in whatever order they take them.
    rng = np.random.default_rng(11)
    points, _ = torus(70_000, rng)
    points = points + rng.normal(scale=0.004, size=points.shape)
    runs = [nglo_rt.estimate(points, seed=2, num_threads=t, return_confidence=True)
            for t in (1, 2, 3)]
    for normals, confidence in runs[1:]:
        np.testing.assert_array_equal(normals, runs[0][0])
        np.testing.assert_array_equal(confidence, runs[0][1])


def test_refined_normals_are_bit_identical_at_1_2_3_threads():
    points, _ = _shape("box")
    runs = [nglo_rt.estimate(points, refine=True, seed=5, num_threads=t, return_confidence=True)
            for t in (1, 2, 3)]
    for normals, confidence in runs[1:]:
        np.testing.assert_array_equal(normals, runs[0][0])
        np.testing.assert_array_equal(confidence, runs[0][1])
