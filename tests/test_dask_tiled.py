"""nglo_rt.dask.estimate_tiled: one cloud's tiles as tasks on a LocalCluster of 2 worker
processes give nglo_rt.estimate(..., tile_points=)'s normals bit for bit (with confidence and
info, a sensor per point, a cloud small enough to be one task, a worker killed mid-run), bad
options fail before any task, and ``nglo-rt estimate IN -o OUT --dask`` writes the serial run's
bytes."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

pytest.importorskip("dask")
distributed = pytest.importorskip("distributed")

import nglo_rt  # noqa: E402
from nglo_rt import dask as nglo_dask  # noqa: E402
from nglo_rt import cli_estimate, fileio  # noqa: E402
from synthetic_shapes import torus  # noqa: E402
from test_cli_many import run  # noqa: E402
from test_dask import client  # noqa: E402,F401  (the module's LocalCluster of 2 workers)

TILE = 10_000


@pytest.fixture(scope="module")
def ring():
    rng = np.random.default_rng(21)
    pts, _ = torus(23_000, rng)
    return pts * [1.3, 1.0, 1.0] + rng.normal(0, 0.002, pts.shape)


def same(a, b):
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:  # EstimateInfo: what was decided (the seconds differ)
            for name in ("side", "closed", "scattered", "rays_decided", "tiles", "largest_tile",
                         "tiles_turned", "sheet_turned", "turned"):
                assert getattr(x, name) == getattr(y, name), name


def test_tiles_on_two_workers_bit_identical_to_estimate(client, ring):  # noqa: F811
    options = dict(num_threads=1, seed=4, return_confidence=True, return_info=True)
    expected = nglo_rt.estimate(ring, tile_points=TILE, **options)
    assert expected[2].tiles >= 3
    got = nglo_dask.estimate_tiled(ring, client=client, tile_points=TILE, **options)
    same(got, expected)

    def loaded():
        import sys

        return sorted(sys.modules["nglo_rt.estimate"]._cache)  # (the module, not the function)

    # both workers estimated tiles, each on one cached estimator
    assert list(client.run(loaded).values()) == [[(1, True)], [(1, True)]]


def test_per_point_sensors_and_a_cloud_below_the_limit(client, ring):  # noqa: F811
    options = dict(num_threads=1, refine=False, viewpoint=ring * 3.0)
    np.testing.assert_array_equal(
        nglo_dask.estimate_tiled(ring, client=client, tile_points=TILE, **options),
        nglo_rt.estimate(ring, tile_points=TILE, **options))
    small = ring[:5000]  # one task, estimated whole
    got, info = nglo_dask.estimate_tiled(small, client=client, tile_points=TILE, refine=False,
                                         num_threads=1, return_info=True)
    assert info.tiles == 1
    np.testing.assert_array_equal(got, nglo_rt.estimate(small, refine=False, num_threads=1))


def test_killed_worker_is_retried_and_the_result_unchanged(client, ring, tmp_path):  # noqa: F811
    marker = str(tmp_path / "killed-once")

    def patch():  # on each worker: tile 1 kills its own process the first time
        from nglo_rt import tiled as t

        original = t.estimate_tile

        def estimate_tile(tile, **kw):
            if tile.tile == 1 and not os.path.exists(marker):
                open(marker, "w").close()
                os.kill(os.getpid(), signal.SIGKILL)
            return original(tile, **kw)

        estimate_tile.original = original
        t.estimate_tile = estimate_tile

    def unpatch():
        from nglo_rt import tiled as t

        t.estimate_tile = getattr(t.estimate_tile, "original", t.estimate_tile)

    options = dict(num_threads=1, refine=False, tile_points=TILE)
    client.run(patch)
    try:
        got = nglo_dask.estimate_tiled(ring, client=client, **options)
    finally:
        client.wait_for_workers(2, timeout=60)
        client.run(unpatch)
    assert os.path.exists(marker)  # a worker did die mid-run
    np.testing.assert_array_equal(got, nglo_rt.estimate(ring, **options))


@pytest.mark.parametrize("options, error, match", [
    (dict(tile_points=20), ValueError, "tile_points must be 0"),
    (dict(orient="sideways"), ValueError, "orient must be"),
    (dict(num_threads=None), TypeError, "num_threads must be given explicitly"),
    (dict(seed=-1), ValueError, "seed must be"),
    (dict(return_confidence=True, refine=False), ValueError, "return_confidence needs refine"),
    (dict(n_workers=2), ValueError, "n_workers is for the local cluster"),
])
def test_bad_options_fail_before_any_task(client, ring, options, error, match):  # noqa: F811
    with pytest.raises(error, match=match):
        nglo_dask.estimate_tiled(ring, client=client, **{"tile_points": TILE, **options})
    with pytest.raises(ValueError, match="points must have shape"):
        nglo_dask.estimate_tiled(ring[:, :2], client=client, tile_points=TILE)


def test_cli_one_big_file_on_dask_writes_the_serial_bytes(client, ring, tmp_path, capsys):  # noqa: F811
    big = tmp_path / "big.npy"
    fileio.write_cloud(big, fileio.PointCloud(ring))
    common = ("--threads", 1, "--seed", 5, "--no-refine", "--tile-points", TILE)
    assert run(big, "-o", tmp_path / "serial.npy", *common) == 0
    serial_err = capsys.readouterr().err
    address = client.scheduler.address
    assert run(big, "-o", tmp_path / "dask.npy", *common, "--dask", address) == 0
    err = capsys.readouterr().err
    # the same notes, but for the serial run's out-of-core path (the cluster's holds the cloud)
    assert cli_estimate.OUT_OF_CORE_NOTE in serial_err
    assert "nglo-rt: tiles: estimated in" in err
    assert err == serial_err.replace(cli_estimate.OUT_OF_CORE_NOTE, "")
    assert (tmp_path / "dask.npy").read_bytes() == (tmp_path / "serial.npy").read_bytes()
    # an output directory keeps the many-files behaviour: the file is one task, named as its input
    assert run(big, "-o", tmp_path / "dir", *common, "--dask", address, "-q") == 0
    assert (tmp_path / "dir" / "big.npy").read_bytes() == (tmp_path / "serial.npy").read_bytes()
