"""The tiled path's three steps driven from Python (nglo_rt.tiled: plan, one tile, reconcile) give
the normals, confidence and info of nglo_rt.estimate(..., tile_points=) bit for bit, whatever
order the tiles come in; the plan survives pickling; misuse fails clearly."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import nglo_rt
from nglo_rt import tiled
from synthetic_shapes import torus

TILE = 10_000


@pytest.fixture(scope="module")
def ring():
    rng = np.random.default_rng(11)
    pts, _ = torus(23_000, rng)
    return pts * [1.3, 1.0, 1.0] + rng.normal(0, 0.002, pts.shape)


@pytest.fixture(scope="module")
def terrain():
    rng = np.random.default_rng(12)
    xy = rng.uniform(0, 10, (21_000, 2))
    return np.column_stack([xy, 0.6 * np.sin(0.7 * xy[:, 0]) * np.cos(0.5 * xy[:, 1])])


def in_steps(points, order=None, **options):
    job = tiled.TiledEstimate(points, tile_points=TILE, **options)
    for t in (range(job.tiles) if order is None else order(job.tiles)):
        job.add(tiled.estimate_tile(job.tile(t), num_threads=options.get("num_threads")))
    return job.finish()


def same_info(a, b):
    for name in ("side", "closed", "parity_checked", "scattered", "rays_decided",
                 "vertical_share", "turned", "sheet_turned", "tiles", "largest_tile",
                 "tiles_turned"):
        assert getattr(a, name) == getattr(b, name), name


def test_steps_equal_the_in_process_tiled_estimate_with_confidence(ring):
    options = dict(num_threads=2, seed=3, return_confidence=True, return_info=True)
    whole = nglo_rt.estimate(ring, tile_points=TILE, **options)
    assert whole[2].tiles >= 3
    for order in (lambda k: range(k)[::-1], lambda k: [1, 0] + list(range(2, k))):
        steps = in_steps(ring, order, **options)
        np.testing.assert_array_equal(steps[0], whole[0])
        np.testing.assert_array_equal(steps[1], whole[1])
        same_info(steps[2], whole[2])


@pytest.mark.parametrize("options", [
    dict(refine=False, num_threads=1),                              # auto: terrain up
    dict(refine=False, num_threads=2, orient=(0.3, 0.0, 1.0)),       # a direction
    dict(refine=False, num_threads=2, seed=9, viewpoint="per-point"),  # a sensor per point
])
def test_steps_equal_the_in_process_tiled_estimate_on_open_sheets(terrain, options):
    options = dict(options, return_info=True)
    if isinstance(options.get("viewpoint"), str):
        options["viewpoint"] = terrain + [0.0, 0.0, 3.0]
    whole, info = nglo_rt.estimate(terrain, tile_points=TILE, **options)
    steps, steps_info = in_steps(terrain, lambda k: range(k)[::-1], **options)
    np.testing.assert_array_equal(steps, whole)
    same_info(steps_info, info)


def test_plan_pickles_and_bad_bytes_are_refused(ring):
    job = tiled.TiledEstimate(ring, refine=False, num_threads=1, tile_points=TILE)
    again = pickle.loads(pickle.dumps(job.plan))
    assert again.to_bytes() == job.plan.to_bytes() and again.tiles == job.tiles
    assert [again.job(t) for t in range(job.tiles)] == [job.plan.job(t) for t in range(job.tiles)]
    for t in range(job.tiles):
        for a, b in zip(again.tile_rows(t, job.points), job.plan.tile_rows(t, job.points)):
            np.testing.assert_array_equal(a, b)
    blob = job.plan.to_bytes()
    plan_type = type(job.plan)
    with pytest.raises(ValueError, match="not a tiled plan: the data ends early"):
        plan_type.from_bytes(blob[:-1])
    with pytest.raises(ValueError, match="not a tiled plan: 1 bytes follow its end"):
        plan_type.from_bytes(blob + b"\0")
    with pytest.raises(ValueError, match="not a tiled plan: it does not start as one"):
        plan_type.from_bytes(b"x" + blob[1:])
    # the tile order's first entry (after magic, byte order, n, seed, orient, tile_points,
    # 4 flags, the tile count and the begin array) made a duplicate of the second
    head = 8 + 4 + 8 + 8 + 1 + 8 + 4 + 8
    first = head + 8 + 8 * (job.tiles + 1) + 8
    broken = bytearray(blob)
    broken[first:first + 4] = broken[first + 4:first + 8]
    with pytest.raises(ValueError, match="not a permutation"):
        plan_type.from_bytes(bytes(broken))
    # the last two flags, sheets (an open cloud's) and inward (a scene seen from within), set
    # together on the ring's plan (closed: neither); each alone reads as a plan of auto
    assert blob[head - 10:head - 8] == b"\0\0"
    broken = bytearray(blob)
    broken[head - 10:head - 8] = b"\1\1"
    with pytest.raises(ValueError, match="its inward rule does not match its orient"):
        plan_type.from_bytes(bytes(broken))


def test_misuse_is_a_clear_error(ring):
    with pytest.raises(ValueError, match="needs more than tile_points \\(30000\\) points"):
        tiled.TiledEstimate(ring, refine=False, tile_points=30_000)
    with pytest.raises(ValueError, match="needs more than tile_points \\(0\\)"):
        tiled.TiledEstimate(ring, refine=False, tile_points=0)
    with pytest.raises(ValueError, match="tile_points must be 0"):
        tiled.TiledEstimate(ring, refine=False, tile_points=500)
    with pytest.raises(ValueError, match="orient must be"):
        tiled.TiledEstimate(ring, refine=False, tile_points=TILE, orient="sideways")
    with pytest.raises(ValueError, match="non-finite"):
        tiled.TiledEstimate(np.full((20_000, 3), np.nan), refine=False, tile_points=TILE)
    job = tiled.TiledEstimate(ring, refine=False, num_threads=1, tile_points=TILE)
    first = tiled.estimate_tile(job.tile(0), num_threads=1)
    with pytest.raises(ValueError, match="the reconciliation needs every tile: 0 of"):
        job.finish()
    job.add(first)
    with pytest.raises(ValueError, match="tile 0 was added already"):
        job.add(first)
    short = tiled.TileResult(1, first.normals[:-1], None, first.report)
    with pytest.raises(ValueError, match="tile 1 has \\d+ rows .*, got"):
        job.add(short)
    with pytest.raises(ValueError, match="is not in the plan"):
        job.tile(job.tiles)
    with pytest.raises(TypeError, match="TileResult"):
        job.add(first.normals)
    made_with_gvo = job.tile(0).job[:3] + (True,)  # a refining plan's job, on this estimator
    with pytest.raises(ValueError, match="made with refine, this estimator runs without it"):
        tiled._estimator(1, False)._core.estimate_tile(made_with_gvo, job.tile(0).points,
                                                       confidence=False)
    assert job.added == 1
