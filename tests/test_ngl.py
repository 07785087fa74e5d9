"""nglo_rt.estimate(refine=False): NGL normals face outward, are deterministic and validated."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import nglo_rt
from nglo_rt.ngl import NglSettings, ngl_normals
from synthetic_shapes import box as _box
from synthetic_shapes import torus as _torus

# A reduced fit keeps these tests fast; the defaults are measured by the benchmark instead.
FAST = NglSettings(width=32, depth=2, steps=200, batch=512)


@pytest.mark.parametrize("make", [_torus, _box], ids=["torus", "box"])
def test_normals_face_outward_on_closed_shapes(make):
    rng = np.random.default_rng(0)
    pts, gt = make(6000, rng)
    # Rotate, scale and offset: the result must not depend on pose or units.
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pts_t, gt_t = 250.0 * pts @ q.T + [3e5, -2e4, 7.0], gt @ q.T
    n, report = ngl_normals(pts_t, settings=FAST, num_threads=2)
    assert n.dtype == np.float32 and n.shape == pts.shape
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    outward = (n * gt_t).sum(1) > 0
    assert outward.mean() > 0.95, report


def test_sign_is_decided_not_inherited_from_initialisation():
    # A sphere whose inside the initial field (|x| - r around the bbox centre) gets right anyway
    # and a shell offset so the cloud's bbox centre is outside the inner sphere: both face out.
    rng = np.random.default_rng(1)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for radius in (0.05, 1.0, 40.0):
        n, _ = ngl_normals(radius * d, settings=FAST)
        assert ((n * d).sum(1) > 0).mean() > 0.95


def test_same_seed_same_result_for_any_thread_count():
    pts, _ = _torus(3000, np.random.default_rng(2))
    a, _ = ngl_normals(pts, settings=FAST, num_threads=1, seed=3)
    for threads in (2, 5):
        np.testing.assert_array_equal(a, ngl_normals(pts, settings=FAST, num_threads=threads, seed=3)[0])
    # The seed reaches the fit: the raw gradient field differs between seeds (the default output
    # snaps to PCA axes, which may then coincide exactly).
    raw = dataclasses.replace(FAST, gradient_axis=True)
    assert not np.array_equal(ngl_normals(pts, settings=raw, seed=3)[0],
                              ngl_normals(pts, settings=raw, seed=4)[0])


@pytest.mark.parametrize("batch", [40, 300, 1000, 1300])
def test_any_batch_gives_the_same_field_for_any_thread_count(batch):
    # A step's batch is summed in chunks that depend on its size alone (4 chunks below 1024
    # samples, 128 samples each from there on), so the raw field is the same bits at any thread
    # count, whether the chunks divide the batch or not.
    pts, _ = _torus(20_000, np.random.default_rng(8))  # above 16k points: the batch as given
    raw = dataclasses.replace(FAST, gradient_axis=True, batch=batch, steps=60)
    runs = [ngl_normals(pts, settings=raw, num_threads=t, seed=1)[0] for t in (1, 2, 3)]
    for r in runs[1:]:
        np.testing.assert_array_equal(r, runs[0])


@pytest.mark.parametrize("queries_per_point", [2.5, 0.3])
def test_query_pools_of_other_sizes_are_searched_whole_and_thread_independent(queries_per_point):
    # Several rounds over the points with a partial last one, and fewer queries than points: the
    # pool's targets are searched a slice at a time in kd order and must land on their queries.
    pts, gt = _torus(3000, np.random.default_rng(5))
    raw = dataclasses.replace(FAST, gradient_axis=True, queries_per_point=queries_per_point)
    a, _ = ngl_normals(pts, settings=raw, num_threads=1)
    np.testing.assert_array_equal(a, ngl_normals(pts, settings=raw, num_threads=2)[0])
    assert ((a * gt).sum(1) > 0).mean() > 0.95
    one = dataclasses.replace(raw, queries_per_point=1.0)
    assert not np.array_equal(a, ngl_normals(pts, settings=one, num_threads=1)[0])


def test_estimate_without_refinement_returns_unit_normals_in_input_order():
    pts, gt = _torus(2000, np.random.default_rng(5))
    n = nglo_rt.estimate(pts, refine=False, num_threads=2)
    assert n.shape == (2000, 3) and n.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert np.median((n * gt).sum(1)) > 0.9  # point i's normal belongs to point i


@pytest.mark.parametrize(
    "bad,exc,match",
    [
        (np.zeros((10, 3)), ValueError, "at least 16 points"),
        (np.zeros((20, 2)), ValueError, r"shape \(N, 3\)"),
        (np.full((20, 3), np.nan), ValueError, "non-finite"),
    ],
)
def test_bad_input(bad, exc, match):
    with pytest.raises(exc, match=match):
        nglo_rt.estimate(bad, refine=False)


def test_bad_seed():
    with pytest.raises(ValueError, match="seed"):
        nglo_rt.estimate(np.random.default_rng(0).random((50, 3)), refine=False, seed=-1)
