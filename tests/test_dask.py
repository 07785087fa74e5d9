"""nglo_rt.dask on a LocalCluster of 2 worker processes: outputs bit-identical to the serial run,
a corrupt input reported while the rest are written, a worker killed mid-run retried, and the
command line's ``--dask`` (a scheduler address, and a local cluster of its own)."""

from __future__ import annotations

import logging
import os
import signal
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dask")
distributed = pytest.importorskip("distributed")

import nglo_rt  # noqa: E402
from nglo_rt import batch, fileio  # noqa: E402
from nglo_rt import dask as nglo_dask  # noqa: E402
from test_cli_many import (N, SEED, TILE, TILED_N, cloud, error_lines, normals_of, run,  # noqa: E402
                           tiles_notes, write_inputs)


@pytest.fixture(scope="module")
def client():
    """One LocalCluster for the module (starting one takes seconds): 2 single-threaded worker
    processes, the setting estimate_files uses for its own cluster."""
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
        silence_logs=logging.ERROR, env=nglo_dask.worker_env(1))
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return write_inputs(tmp_path_factory.mktemp("dask") / "in", exts=(".npy", ".ply", ".xyz", ".ply"))


@pytest.fixture(scope="module")
def serial(inputs, tmp_path_factory):
    """The serial run: the same files, seed and thread count, in this process."""
    out = tmp_path_factory.mktemp("serial")
    results = batch.estimate_files(inputs, out, num_threads=1, seed=SEED)
    assert all(r.ok for r in results)
    return out


def same_as_serial(results, serial):
    for r in results:
        assert r.ok, r.error
        name = os.path.basename(r.output)
        assert Path(r.output).read_bytes() == (serial / name).read_bytes()  # whole file


def test_two_workers_bit_identical_to_serial(client, inputs, serial, tmp_path):
    out = tmp_path / "out"
    results = nglo_dask.estimate_files(inputs, out, client=client, num_threads=1, seed=SEED)
    assert [r.path for r in results] == [str(p) for p in inputs]
    assert [r.output for r in results] == [str(out / p.name) for p in inputs]
    assert all(r.points == N and r.seconds > 0 and r.error is None for r in results)
    same_as_serial(results, serial)
    np.testing.assert_array_equal(  # and the API's own normals
        normals_of(results[0].output),
        nglo_rt.estimate(fileio.read_cloud(inputs[0]).points, num_threads=1, seed=SEED))

    def estimators():
        from nglo_rt import batch as b

        return sorted(b._estimators)

    # each worker process loaded the model at most once, for the options given
    assert all(keys in ([], [(1, SEED, True)]) for keys in client.run(estimators).values())


def test_corrupt_input_reported_rest_written(client, inputs, serial, tmp_path):
    bad = tmp_path / "corrupt.npy"
    bad.write_bytes(b"\x93NUMPY\x01\x00garbage")
    paths = [inputs[0], bad, inputs[2]]
    seen = []
    results = nglo_dask.estimate_files(paths, tmp_path / "out", client=client, num_threads=1,
                                       seed=SEED, on_result=seen.append)
    assert sorted(r.path for r in seen) == sorted(map(str, paths))
    good, broken, good2 = results
    assert not broken.ok and broken.error.startswith(str(bad)) and broken.points is None
    assert not os.path.exists(broken.output)
    same_as_serial([good, good2], serial)
    leftovers = [f for f in os.listdir(tmp_path / "out") if f.endswith(".tmp")]
    assert leftovers == []


def test_killed_worker_is_retried_and_every_output_complete(client, inputs, serial, tmp_path):
    marker = str(tmp_path / "killed-once")
    victim = inputs[1].name

    def patch():  # on each worker: the victim's task kills its own process the first time
        from nglo_rt import batch as b

        original = b.run_file

        def run_file(path, output, opts, cache=None):
            if os.path.basename(path) == victim and not os.path.exists(marker):
                open(marker, "w").close()
                os.kill(os.getpid(), signal.SIGKILL)
            return original(path, output, opts, cache)

        run_file.original = original
        b.run_file = run_file

    def unpatch():
        from nglo_rt import batch as b

        b.run_file = getattr(b.run_file, "original", b.run_file)

    client.run(patch)
    try:
        results = nglo_dask.estimate_files(inputs, tmp_path / "out", client=client,
                                           num_threads=1, seed=SEED)
    finally:
        client.wait_for_workers(2, timeout=60)
        client.run(unpatch)
    assert os.path.exists(marker)  # a worker did die mid-run
    same_as_serial(results, serial)


def test_cli_dask_scheduler_address(client, inputs, serial, tmp_path, capsys):
    address = client.scheduler.address
    bad = tmp_path / "bad.xyz"
    bad.write_text("1 2\n")
    out = tmp_path / "out"
    assert run(*inputs[:2], bad, "-o", out, "--seed", SEED, "--dask", address) == 1
    err = capsys.readouterr().err
    (line,) = error_lines(err)
    assert line.startswith(f"nglo-rt: error: {bad}")
    assert "2 of 3 files written" in err
    assert sorted(os.listdir(out)) == sorted(p.name for p in inputs[:2])
    for p in inputs[:2]:
        assert (out / p.name).read_bytes() == (serial / p.name).read_bytes()
    assert run(*inputs[:2], "-o", out, "--seed", SEED, f"--dask={address}", "-q") == 0
    assert capsys.readouterr().err == ""


def test_cli_dask_local_cluster(inputs, serial, tmp_path, capsys):
    out = tmp_path / "out"
    assert run(*inputs[:2], "-o", out, "--seed", SEED, "--dask", "--workers", 2) == 0
    err = capsys.readouterr().err
    assert error_lines(err) == [] and "2 of 2 files written" in err
    for p in inputs[:2]:
        assert (out / p.name).read_bytes() == (serial / p.name).read_bytes()


def test_tile_points_travels_to_the_workers(client, inputs, tmp_path):
    big = tmp_path / "in" / "big.npy"
    big.parent.mkdir()
    fileio.write_cloud(big, fileio.PointCloud(cloud(7, TILED_N)))
    paths = [big, inputs[0]]
    serial = batch.estimate_files(paths, tmp_path / "serial", num_threads=1, seed=SEED,
                                  refine=False, tile_points=TILE)
    results = nglo_dask.estimate_files(paths, tmp_path / "out", client=client, num_threads=1,
                                       seed=SEED, refine=False, tile_points=TILE)
    assert [tiles_notes(r.notes) != [] for r in results] == [True, False]
    assert [r.notes for r in results] == [r.notes for r in serial]
    same_as_serial(results, tmp_path / "serial")
    with pytest.raises(ValueError, match="tile_points"):  # before any task
        nglo_dask.estimate_files(paths, tmp_path / "bad", client=client, tile_points=20)
    assert not (tmp_path / "bad").exists()
