"""``nglo-rt bench dask``: many files through nglo_rt.dask beside one process estimating them in
turn, with a check that every output is the same file as the serial one."""

from __future__ import annotations

import logging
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


def run(*, files: int, points: int, workers: int, threads: int, seed: int = 0,
        folder: str | None = None) -> str:
    """The Markdown table: the serial run (one process, ``threads`` threads), then the Dask run
    (a LocalCluster of ``workers`` single-threaded processes), throughput ratio and identity."""
    import distributed

    from .. import dask as nglo_dask

    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        tmp = Path(tmp)
        (tmp / "in").mkdir()
        paths = write_clouds(tmp / "in", files, points)

        t0 = time.perf_counter()
        serial = batch.estimate_files(paths, tmp / "serial", num_threads=threads, seed=seed)
        t_serial = time.perf_counter() - t0
        _check(serial)

        t0 = time.perf_counter()
        cluster = distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
            silence_logs=logging.ERROR, env=nglo_dask.worker_env(1))
        client = distributed.Client(cluster)
        t_start = time.perf_counter() - t0
        try:
            t0 = time.perf_counter()
            on_dask = nglo_dask.estimate_files(paths, tmp / "dask", client=client, num_threads=1,
                                               seed=seed)
            t_dask = time.perf_counter() - t0
        finally:
            client.close()
            cluster.close()
        _check(on_dask)
        same = sum(Path(a.output).read_bytes() == Path(b.output).read_bytes()
                   for a, b in zip(serial, on_dask))

    total = files * points
    rows = [("one process, files in turn (nglo_rt.batch)", f"1 x {threads}", t_serial),
            ("Dask LocalCluster, tasks (nglo_rt.dask)", f"{workers} x 1", t_dask),
            ("Dask LocalCluster, cluster start included", f"{workers} x 1", t_dask + t_start)]
    out = [f"{files} files of {points} points (NPY, procedural closed shapes), NGL + GVO, seed "
           f"{seed}; each run loads the model in each of its processes", "",
           "| run | processes x threads | wall (s) | files/s | points/s | throughput vs serial |",
           "|---|---|---|---|---|---|"]
    for name, shape, seconds in rows:
        out.append(f"| {name} | {shape} | {seconds:.1f} | {files / seconds:.3f} | "
                   f"{total / seconds:,.0f} | {t_serial / seconds:.2f} |")
    out += ["", f"LocalCluster start: {t_start:.1f} s. Outputs identical to the serial run's "
                f"(whole files, byte for byte): {same}/{files}."]
    return "\n".join(out)
