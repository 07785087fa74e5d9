"""Tiled estimation (tile_points=): clouds above the limit are estimated tile by tile, the tiles'
sides reconciled on their overlaps, one side rule for the whole cloud.

The clouds are small (24k points, tiles of 10k-12k) to keep the suite fast; the 400k-point and
2M-point comparisons are in ``nglo-rt bench scale`` (docs/benchmarks.md, "Scale").
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

import nglo_rt
from nglo_rt import _paths
from nglo_rt.estimate import DEFAULT_TILE_POINTS, MIN_TILE_POINTS
from synthetic_shapes import box, torus
from c_api_structs import EstimateOptions as _Options


def _rmse_u(normals, truth):
    c = np.abs(np.sum(normals * truth, axis=1))
    return float(np.sqrt(np.mean(np.degrees(np.arccos(np.clip(c, 0, 1))) ** 2)))


def _terrain(n, rng):
    xy = rng.uniform(0, 10, (n, 2))
    z = 0.6 * np.sin(0.7 * xy[:, 0]) * np.cos(0.5 * xy[:, 1])
    gx = 0.6 * 0.7 * np.cos(0.7 * xy[:, 0]) * np.cos(0.5 * xy[:, 1])
    gy = -0.6 * 0.5 * np.sin(0.7 * xy[:, 0]) * np.sin(0.5 * xy[:, 1])
    normal = np.stack([-gx, -gy, np.ones(n)], 1)
    return np.column_stack([xy, z]), normal / np.linalg.norm(normal, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def torus_runs():
    """A noisy torus, 24k points: whole, and in 2 tiles whose border cuts it through the middle."""
    rng = np.random.default_rng(3)
    pts, truth = torus(24_000, rng)
    pts = pts * [1.3, 1.0, 1.0] + rng.normal(0, 0.002, pts.shape)  # longest along x
    whole, whole_info = nglo_rt.estimate(pts, num_threads=2, tile_points=0, return_info=True)
    tiled, tiled_info = nglo_rt.estimate(pts, num_threads=2, tile_points=12_000, return_info=True)
    return pts, truth, whole, whole_info, tiled, tiled_info


def test_tiled_closed_shape_matches_untiled(torus_runs):
    pts, truth, whole, whole_info, tiled, info = torus_runs
    assert whole_info.tiles == 1 and info.tiles == 2
    assert info.largest_tile < len(pts)  # each tile is estimated on its points plus a margin
    same_side = np.mean(np.sum(tiled * whole, axis=1) > 0)
    assert same_side >= 0.995
    assert abs(_rmse_u(tiled, truth) - _rmse_u(whole, truth)) <= 0.3
    np.testing.assert_allclose(np.linalg.norm(tiled, axis=1), 1.0, atol=1e-5)
    assert info.side == "outward" and info.closed


def test_closed_shape_cut_by_a_tile_border_faces_outward_on_both_sides(torus_runs):
    pts, truth, _, _, tiled, _ = torus_runs
    cut = np.median(pts[:, 0])  # the first kd split: the median of the longest axis
    outward = np.sum(tiled * truth, axis=1) > 0
    for half in (pts[:, 0] < cut, pts[:, 0] > cut):
        assert outward[half].mean() >= 0.99
    near = np.abs(pts[:, 0] - cut) < 0.05  # at the border itself
    assert near.sum() > 100 and outward[near].mean() >= 0.99


def test_tiled_terrain_faces_up():
    rng = np.random.default_rng(4)
    pts, truth = _terrain(16_000, rng)
    normals, info = nglo_rt.estimate(pts, refine=False, num_threads=2, tile_points=10_000,
                                     return_info=True)
    assert info.tiles == 2 and info.side == "up"
    assert np.mean(np.sum(normals * truth, axis=1) > 0) >= 0.99


def test_tiled_estimation_is_deterministic():
    rng = np.random.default_rng(5)
    pts, truth = box(11_000, rng)
    est = nglo_rt.NormalEstimator(num_threads=2, refine=False, tile_points=10_000)
    a, info = est.estimate(pts, seed=7, return_info=True)
    b = est.estimate(pts, seed=7)
    assert info.tiles == 2
    np.testing.assert_array_equal(a, b)
    assert np.mean(np.sum(a * truth, axis=1) > 0) >= 0.99


def test_clouds_at_or_below_the_limit_are_estimated_whole():
    rng = np.random.default_rng(6)
    pts, _ = torus(3000, rng)
    default, info = nglo_rt.estimate(pts, refine=False, num_threads=2, return_info=True)
    assert info.tiles == 1 and info.largest_tile == len(pts)
    for limit in (0, MIN_TILE_POINTS):
        np.testing.assert_array_equal(
            default, nglo_rt.estimate(pts, refine=False, num_threads=2, tile_points=limit))
    assert DEFAULT_TILE_POINTS == 2_000_000


@pytest.mark.parametrize("value, error, match", [
    (500, ValueError, "tile_points must be 0 \\(never tile\\) or at least 10000, got 500"),
    (-1, ValueError, "tile_points must be"),
    (True, TypeError, "tile_points must be an integer"),
    (1.5e4, TypeError, "tile_points must be an integer"),
])
def test_bad_tile_points_are_clear_errors(value, error, match):
    pts, _ = torus(600, np.random.default_rng(0))
    with pytest.raises(error, match=match):
        nglo_rt.estimate(pts, refine=False, tile_points=value)
    with pytest.raises(error, match=match):
        nglo_rt.NormalEstimator(refine=False, tile_points=value)


def test_core_refuses_a_small_tile_limit():
    from nglo_rt import _core

    est = _core.Estimator("", "", 1, False)
    pts = np.ascontiguousarray(torus(600, np.random.default_rng(0))[0])
    with pytest.raises(ValueError, match="tile_points must be 0 \\(never tile\\) or at least 10000"):
        est.estimate(pts, seed=0, orient="auto", direction=[0, 0, 1], viewpoints=None,
                     confidence=False, tile_points=9999)


def test_c_api_tile_points_default_validation_and_older_struct():
    from nglo_rt.gvo import MODELS_DIR, onnxruntime_library

    lib = ctypes.CDLL(str(_paths.library_dir() / "libnglo_rt.so"))
    lib.nglo_last_error.restype = ctypes.c_char_p
    est = ctypes.c_void_p()
    assert lib.nglo_estimator_create(str(MODELS_DIR).encode(), str(onnxruntime_library()).encode(),
                                     2, ctypes.byref(est)) == 0, lib.nglo_last_error()
    try:
        pts, _ = torus(1000, np.random.default_rng(8))
        pts = np.ascontiguousarray(pts)
        out = np.zeros((len(pts), 3), np.float32)

        def run(opts):
            return lib.nglo_estimate_ex(est, pts.ctypes.data_as(ctypes.c_void_p),
                                        ctypes.c_size_t(len(pts)), ctypes.byref(opts),
                                        out.ctypes.data_as(ctypes.c_void_p), None, None)

        opts = _Options()
        lib.nglo_estimate_options_init_sized(ctypes.byref(opts), ctypes.sizeof(opts))
        assert opts.struct_size == ctypes.sizeof(_Options)
        assert opts.tile_points == DEFAULT_TILE_POINTS
        opts.tile_points = 20
        assert run(opts) == 1  # NGLO_INVALID_ARGUMENT
        assert b"tile_points must be 0 (never tile) or at least 10000" in lib.nglo_last_error()
        # A caller built before tile_points existed: its struct ends at cancel; default limit.
        opts.struct_size = _Options.tile_points.offset
        assert run(opts) == 0, lib.nglo_last_error()
        np.testing.assert_array_equal(out, nglo_rt.estimate(pts, num_threads=2))
    finally:
        lib.nglo_estimator_destroy(est)


def test_cli_tile_points(tmp_path, capsys):
    from nglo_rt import cli

    pts, _ = torus(800, np.random.default_rng(9))
    src = tmp_path / "in.npy"
    np.save(src, pts)
    assert cli.main(["estimate", str(src), "-o", str(tmp_path / "x.npy"), "--tile-points", "50"]) == 2
    assert "0 (never tile) or at least 10000" in capsys.readouterr().err
    outputs = []
    for extra in ([], ["--tile-points", "10000"], ["--tile-points", "0"]):
        out = tmp_path / f"out{len(outputs)}.ply"
        assert cli.main(["estimate", str(src), "-o", str(out), "--no-refine", "--threads", "2",
                         "-q", *extra]) == 0
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1] == outputs[2]  # below the limit: the cloud is estimated whole


def test_c_api_0_1_0_init_writes_only_the_0_1_0_layout():
    # A program built against 0.1.0 passes a struct that ends at cancel to the exported
    # nglo_estimate_options_init: it must not be written past its end (it wrote tile_points, 8
    # bytes beyond). The header's macro passes the caller's own size instead.
    lib = ctypes.CDLL(str(_paths.library_dir() / "libnglo_rt.so"))
    lib.nglo_last_error.restype = ctypes.c_char_p
    old_size = _Options.tile_points.offset
    buf = (ctypes.c_ubyte * ctypes.sizeof(_Options))(*([0xAB] * ctypes.sizeof(_Options)))
    lib.nglo_estimate_options_init(buf)
    assert bytes(buf[old_size:]) == b"\xab" * (ctypes.sizeof(_Options) - old_size)
    opts = _Options.from_buffer(buf)
    assert opts.struct_size == old_size and opts.orient == 0 and list(opts.direction) == [0, 0, 1]
    # Sized: the whole current layout; a size that is no version's only sets struct_size.
    lib.nglo_estimate_options_init_sized(buf, ctypes.c_size_t(ctypes.sizeof(_Options)))
    assert opts.struct_size == ctypes.sizeof(_Options)
    assert opts.tile_points == DEFAULT_TILE_POINTS
    size = ctypes.sizeof(_Options)
    buf2 = (ctypes.c_ubyte * size)(*([0xCD] * size))
    lib.nglo_estimate_options_init_sized(buf2, ctypes.c_size_t(20))
    assert _Options.from_buffer(buf2).struct_size == 20 and bytes(buf2[8:]) == b"\xcd" * (size - 8)


def test_many_tiles_of_a_noisy_closed_shape_face_outward():
    # With the ray check run on each tile (an open piece), rays judged through its cut faces
    # turned patches inside-out: 1.1 % of a 500k-point noisy torus in 8 tiles. Here 8 tiles of
    # the procedural donut at the same noise relative to the point spacing.
    from nglo_rt.bench.shapes import PROCEDURAL_SHAPES

    rng = np.random.default_rng(0)
    pts, truth = PROCEDURAL_SHAPES["donut"].sample(80_000, rng)
    pts = pts + rng.normal(scale=0.022, size=pts.shape)
    normals, info = nglo_rt.estimate(pts, refine=False, num_threads=2, tile_points=10_000,
                                     return_info=True)
    assert info.tiles >= 8 and info.side == "outward"
    assert np.mean(np.sum(normals * truth, axis=1) > 0) >= 0.999
