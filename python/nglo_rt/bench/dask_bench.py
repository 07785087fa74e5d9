"""``nglo-rt bench dask``: many files through nglo_rt.dask beside one process estimating them in
turn, with a check that every output is the same file as the serial one."""

from __future__ import annotations

import logging
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import batch, fileio
from .shapes import PROCEDURAL_SHAPES

CLOSED_SHAPES = ("sphere", "capped_cylinder", "cone", "donut", "icosahedron", "rounded_box",
                 "box_union", "star_prism", "pipe")


def write_clouds(folder: Path, files: int, points: int) -> list[Path]:
    """``files`` NPY clouds of ``points`` points (procedural closed shapes, 0.2 % noise)."""
    paths = []
    for i in range(files):
        rng = np.random.default_rng(1000 + i)
        shape = CLOSED_SHAPES[i % len(CLOSED_SHAPES)]
        p, _ = PROCEDURAL_SHAPES[shape].sample(points, rng)
        p = p + rng.normal(scale=0.002, size=p.shape)
        path = folder / f"{i:03d}_{shape}.npy"
        fileio.write_cloud(path, fileio.PointCloud(p))
        paths.append(path)
    return paths


def _check(results: list) -> None:
    bad = [r for r in results if not r.ok]
    if bad:
        raise RuntimeError(f"{len(bad)} file(s) failed, the first: {bad[0].error}")


def _serial(paths, out, threads, seed):
    t0 = time.perf_counter()
    results = batch.estimate_files(paths, out, num_threads=threads, seed=seed)
    seconds = time.perf_counter() - t0
    _check(results)
    return results, seconds


def _on_dask(paths, out, workers, seed):
    import distributed

    from .. import dask as nglo_dask

    t0 = time.perf_counter()
    cluster = distributed.LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
        silence_logs=logging.ERROR, env=nglo_dask.worker_env(1))
    client = distributed.Client(cluster)
    started = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        results = nglo_dask.estimate_files(paths, out, client=client, num_threads=1, seed=seed)
        seconds = time.perf_counter() - t0
    finally:
        client.close()
        cluster.close()
    _check(results)
    return results, seconds, started


def run(*, files: int, points: int, workers: int, threads: int, seed: int = 0,
        repeats: int = 1, folder: str | None = None) -> str:
    """The Markdown table: the serial run (one process, ``threads`` threads) and the Dask run (a
    fresh LocalCluster of ``workers`` single-threaded processes), ``repeats`` rounds in
    alternating order (serial first in odd rounds), medians, and whether every output is the
    same file as the serial run's."""
    import distributed  # noqa: F401  (fails early without the dask extra)

    serial_s, dask_s, start_s, ratios = [], [], [], []
    same = compared = 0
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        tmp = Path(tmp)
        (tmp / "in").mkdir()
        paths = write_clouds(tmp / "in", files, points)
        for r in range(repeats):
            order = ("serial", "dask") if r % 2 == 0 else ("dask", "serial")
            for which in order:
                out = tmp / f"{which}{r}"
                if which == "serial":
                    serial, t = _serial(paths, out, threads, seed)
                    serial_s.append(t)
                else:
                    on_dask, t, started = _on_dask(paths, out, workers, seed)
                    dask_s.append(t)
                    start_s.append(started)
            ratios.append(serial_s[-1] / dask_s[-1])
            same += sum(Path(a.output).read_bytes() == Path(b.output).read_bytes()
                        for a, b in zip(serial, on_dask))
            compared += files

    med = statistics.median
    total = files * points
    rows = [("one process, files in turn (nglo_rt.batch)", f"1 x {threads}", med(serial_s)),
            ("Dask LocalCluster, tasks (nglo_rt.dask)", f"{workers} x 1", med(dask_s)),
            ("Dask LocalCluster, cluster start included", f"{workers} x 1",
             med([d + s for d, s in zip(dask_s, start_s)]))]
    out = [f"{files} files of {points} points (NPY, procedural closed shapes), NGL + GVO, seed "
           f"{seed}; each run loads the model in each of its processes; median of {repeats} "
           "round(s), serial and Dask in alternating order", "",
           "| run | processes x threads | wall (s) | files/s | points/s | throughput vs serial |",
           "|---|---|---|---|---|---|"]
    for name, shape, seconds in rows:
        out.append(f"| {name} | {shape} | {seconds:.1f} | {files / seconds:.3f} | "
                   f"{total / seconds:,.0f} | {med(serial_s) / seconds:.2f} |")
    out += ["", f"Per round, serial / Dask wall time: {', '.join(f'{x:.2f}' for x in ratios)} "
                f"(median {med(ratios):.2f}). LocalCluster start: {med(start_s):.1f} s (median). "
                f"Outputs identical to the serial run's (whole files, byte for byte): "
                f"{same}/{compared}."]
    return "\n".join(out)


def run_tiled(*, points: int, tile_points: int, workers: int, seed: int = 0,
              shape: str = "donut", threads: int = 2) -> str:
    """The Markdown table of one cloud of ``points`` points in tiles of ``tile_points``: in this
    process one tile after another with 1 thread (the Dask tasks' thread count, so the same
    bits) and with ``threads``, and on a fresh LocalCluster of ``workers`` single-threaded
    processes (nglo_rt.dask.estimate_tiled; the cluster's start timed apart), and whether the
    normals equal the 1-thread run's bit for bit."""
    import distributed

    import nglo_rt

    from .. import dask as nglo_dask

    rng = np.random.default_rng(seed)
    pts, _ = PROCEDURAL_SHAPES[shape].sample(points, rng)
    pts = pts + rng.normal(scale=0.002, size=pts.shape)

    def timed(fn):
        t0 = time.perf_counter()
        out = fn()
        return out, time.perf_counter() - t0

    one, one_s = timed(lambda: nglo_rt.estimate(pts, tile_points=tile_points, num_threads=1,
                                                seed=seed, return_info=True))
    normals, info = one
    many, many_s = timed(lambda: nglo_rt.estimate(pts, tile_points=tile_points,
                                                  num_threads=threads, seed=seed))
    (client, cluster), start_s = timed(lambda: _local_cluster(distributed, nglo_dask, workers))
    try:
        on_dask, dask_s = timed(lambda: nglo_dask.estimate_tiled(
            pts, client=client, tile_points=tile_points, num_threads=1, seed=seed))
    finally:
        client.close()
        cluster.close()
    rows = [("in this process, tiles in turn", "1 x 1", one_s, normals),
            ("in this process, tiles in turn", f"1 x {threads}", many_s, many),
            ("Dask LocalCluster, tiles as tasks (nglo_rt.dask.estimate_tiled)", f"{workers} x 1",
             dask_s, on_dask)]
    out = [f"One cloud of {points} points ({shape}, noise 0.002), tile_points {tile_points}: "
           f"{info.tiles} tiles, the largest {info.largest_tile} points with its margin; NGL + "
           f"GVO, seed {seed}; each run loads the model in each of its processes", "",
           "| run | processes x threads | wall (s) | points/s | vs 1 x 1 | normals = 1 x 1's |",
           "|---|---|---|---|---|---|"]
    for name, shape_, seconds, result in rows:
        out.append(f"| {name} | {shape_} | {seconds:.1f} | {points / seconds:,.0f} | "
                   f"{one_s / seconds:.2f} | {'yes' if np.array_equal(result, normals) else 'no'} |")
    out += ["", f"LocalCluster start (not in the Dask row): {start_s:.1f} s."]
    return "\n".join(out)


def _local_cluster(distributed, nglo_dask, workers: int):
    cluster = distributed.LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
        silence_logs=logging.ERROR, env=nglo_dask.worker_env(1))
    return distributed.Client(cluster), cluster
