"""Many point-cloud files as tasks on a Dask cluster (the optional extra ``nglo_rt[dask]``).

:func:`estimate_files` sends one task per input file to the workers of a ``dask.distributed``
cluster: a local one it starts (worker processes on this machine), an existing one given by its
scheduler address, or a :class:`distributed.Client` you hold. Each task reads its file, estimates
the normals and writes the output atomically into ``out_dir`` under the input's file name, with
the code of ``nglo-rt estimate IN -o OUT`` (same formats, attributes kept, the input never
overwritten). Only paths and small records travel between the client and the workers, so the
workers must see the input files and ``out_dir`` under the same absolute paths (one machine, or
a shared file system).

Each worker process loads the model once (an estimator per process, kept between its tasks) and
each task runs with the ``num_threads`` given. With the same ``seed`` and ``num_threads`` the
normals equal those of a serial run bit for bit, whatever worker ran the file. A file that fails
is reported in its :class:`FileResult` while the others go on; a task whose worker process died
(a crash, the memory limit) is run again on another worker by Dask.

:func:`estimate_tiled` runs one big cloud's tiles as tasks instead (docs/design.md, "Tiles"):
the plan and the reconciliation run in this process, each tile's points and margin travel to a
worker and its normals back, and the result equals :func:`nglo_rt.estimate`'s bit for bit.

Importing :mod:`nglo_rt` does not import this module or Dask.
"""

from __future__ import annotations

import contextlib
import logging
import os
import uuid
import warnings
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from . import batch, tiled
from ._validate import as_bool, as_count, as_points, as_tile_points, resolve_threads
from .batch import FileResult
from .estimate import DEFAULT_TILE_POINTS, MIN_TILE_POINTS

__all__ = ["FileResult", "estimate_files", "estimate_tiled", "worker_env"]

# Thread pools of libraries a worker may load (numpy's BLAS and the like); nglo_rt's own core and
# onnxruntime take num_threads from each task.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def _need_dask():
    try:
        import distributed
    except ImportError:
        raise ImportError("nglo_rt.dask needs dask.distributed: pip install 'nglo_rt[dask]'") from None
    return distributed


def worker_env(num_threads: int = 1) -> dict[str, str]:
    """Environment variables that hold a worker's other thread pools to ``num_threads``
    (e.g. ``{"OMP_NUM_THREADS": "1", ...}``), for ``LocalCluster(env=...)`` or a worker's
    environment."""
    return {name: str(as_count(num_threads, "num_threads", low=1, high=256))
            for name in THREAD_VARIABLES}


def _task(path: str, output: str, opts: dict) -> FileResult:
    """One file on a worker: the estimator is this worker process's cached one."""
    return batch.run_file(path, output, opts)


def _tile_task(tile: tiled.Tile, threads: int) -> tiled.TileResult:
    """One tile of a big cloud on a worker, on this worker process's cached estimator."""
    return tiled.estimate_tile(tile, num_threads=threads)


def _whole_task(points, threads: int, refine: bool, options: dict):
    """A cloud at or below the tile limit, whole, on a worker."""
    from .estimate import _estimator

    return _estimator(threads, refine).estimate(points, **options)


@contextlib.contextmanager
def _connected(distributed: Any, client: Any, n_workers: int | None,
               threads: int) -> Iterator[Any]:
    """The client to use: a LocalCluster's of its own (closed afterwards) for ``None``, one
    connected to a scheduler address (disconnected afterwards), or the Client given."""
    cluster = own_client = None
    if client is None:
        workers = n_workers or max(1, resolve_threads(None) // threads)
        cluster = distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
            silence_logs=logging.ERROR, env=worker_env(threads))
        client = own_client = distributed.Client(cluster)
    elif isinstance(client, str):
        client = own_client = distributed.Client(client)
    try:
        yield client
    finally:
        if own_client is not None:
            own_client.close()
        if cluster is not None:
            cluster.close()


def _failed(path: str, output: str, exc: BaseException, distributed: Any) -> FileResult:
    if isinstance(exc, distributed.KilledWorker):
        why = ("every worker process that ran it died (a crash, or the worker's memory limit); "
               "Dask stopped retrying")
    else:
        text = " ".join(str(exc).split()) or "no message"
        why = f"the task failed on the cluster ({type(exc).__name__}: {text})"
    return FileResult(path, output, False, f"{path}: {why}")


def estimate_files(paths: Iterable[str | os.PathLike], out_dir: str | os.PathLike, *,
                   client: Any = None, n_workers: int | None = None, num_threads: int = 1,
                   seed: int = 0, refine: bool = True, orient: Any = "auto",
                   viewpoint: Any = None, sensor_dims: Any = None, confidence: bool = False,
                   ascii: bool = False, tile_points: int | None = None,
                   on_result: Callable[[FileResult], None] | None = None) -> list[FileResult]:
    """Estimate every file of ``paths`` as a task on a Dask cluster, into ``out_dir``.

    Parameters
    ----------
    paths : iterable of str or path-like
        Point-cloud files (``.ply .xyz .txt .csv .npy .las .laz``); their file names must differ.
    out_dir : str or path-like
        The output directory (created if missing); each output is ``out_dir`` / the input's
        file name, same format, with ``nx ny nz`` float32 added (and ``confidence``). An output
        that would be one of the inputs is refused (that file fails, the others go on).
    client : None, str or distributed.Client
        ``None`` (default): start a ``LocalCluster`` of ``n_workers`` worker processes, one
        task at a time each, and close it afterwards. A string: the address of an existing
        cluster's scheduler (e.g. ``"tcp://10.0.0.5:8786"``), connected to and disconnected
        from afterwards (the cluster stays). A ``Client``: used as it is and left open.
    n_workers : int, optional
        Worker processes of the local cluster (default: the CPUs available / ``num_threads``).
    num_threads : int
        Threads of each task's estimate (1 ... 256; default 1: one single-threaded task per
        worker process).
    seed, refine, orient : as for :func:`nglo_rt.estimate`.
    viewpoint : 3 floats, optional
        One sensor position for every file.
    sensor_dims : 3 str, optional
        Per-point sensor positions read from these attributes of each file.
    confidence : bool
        Also write GVO's per-point ``confidence`` (float32 in [0, 1]).
    ascii : bool
        ASCII rather than binary PLY.
    tile_points : int, optional
        Clouds of more points are estimated in spatial tiles (one task per file, its tiles one
        after another), as for :func:`nglo_rt.estimate` (``None``: 2,000,000; ``0``: never
        tile; otherwise at least 10,000).
    on_result : callable, optional
        Called in this process with each :class:`FileResult` as soon as its file is done.

    Returns
    -------
    list of FileResult
        One per input, in input order (``path`` and ``output`` as given). A file that failed,
        on the worker or because every worker that ran it died, has ``ok=False`` and its
        ``error``; the other outputs are written regardless.

    Raises ValueError or TypeError, before any task runs, for bad options, no inputs, an
    unknown format, two inputs with the same file name, or an ``out_dir`` that is a file; and
    ImportError when dask.distributed is not installed.
    """
    distributed = _need_dask()
    if num_threads is None:
        raise TypeError("num_threads must be given explicitly on Dask (threads per task), got None")
    opts = batch.options(num_threads=num_threads, seed=seed, refine=refine, orient=orient,
                         viewpoint=viewpoint, sensor_dims=sensor_dims, confidence=confidence,
                         ascii=ascii, tile_points=tile_points)
    threads = opts["threads"]
    if n_workers is not None:
        if client is not None:
            raise ValueError("n_workers is for the local cluster started when client is None")
        n_workers = as_count(n_workers, "n_workers", low=1)
    given = batch._as_list(paths)
    jobs, refused = batch.plan(given, out_dir, absolute=True)
    shown = {os.path.abspath(os.fspath(p)): os.fspath(p) for p in given}
    out_shown = {os.path.abspath(os.path.join(out_dir, os.path.basename(os.fspath(p)))):
                 os.path.join(os.fspath(out_dir), os.path.basename(os.fspath(p))) for p in given}
    results: dict[str, FileResult] = {r.path: r for r in refused}
    for r in refused:
        if on_result is not None:
            on_result(r)
    if not jobs:
        return [results[os.fspath(p)] for p in given]

    futures = {}
    with _connected(distributed, client, n_workers, threads) as client:
        try:
            run = uuid.uuid4().hex[:12]
            for i, (path, output) in enumerate(jobs):
                fut = client.submit(_task, path, output, opts, pure=False,
                                    key=f"nglo-rt-estimate-{run}-{i}")
                futures[fut] = (shown[path], out_shown[output])
            for fut in distributed.as_completed(list(futures)):
                path, output = futures[fut]
                try:
                    r = fut.result()
                    for spelled, absolute in ((path, r.path), (output, r.output)):
                        if r.error and r.error.startswith(absolute):  # as the caller spelled it
                            r.error = spelled + r.error[len(absolute):]
                    r.path, r.output = path, output
                except Exception as exc:  # the task raised or its workers died
                    r = _failed(path, output, exc, distributed)
                fut.release()
                results[path] = r
                if on_result is not None:
                    on_result(r)
        finally:
            if futures and len(results) < len(given):  # interrupted: stop what is left
                client.cancel(list(futures))
    return [results[os.fspath(p)] for p in given]


def estimate_tiled(points: Any, *, client: Any = None, n_workers: int | None = None,
                   tile_points: int | None = None, num_threads: int = 1, seed: int = 0,
                   refine: bool = True, orient: Any = "auto", viewpoint: Any = None,
                   return_confidence: bool = False, return_info: bool = False):
    """Oriented normals of one big cloud, its spatial tiles estimated as tasks on a Dask cluster.

    The same result, bit for bit, as ``nglo_rt.estimate(points, tile_points=tile_points,
    num_threads=num_threads, seed=seed, ...)`` with the same options, whatever worker ran which
    tile and in whatever order they finished. The plan (the tiles, the whole-cloud sample's NGL
    fit) and the reconciliation run in this process with ``num_threads`` threads; each tile's
    own points and margin (24 bytes a point) go to a worker and its normals (12 bytes a point)
    come back, a few tiles per worker at a time. A cloud of at most ``tile_points`` points (or
    ``tile_points=0``) is one task, estimated whole.

    Parameters
    ----------
    points : array_like, shape (N, 3), any real dtype
        The cloud, as for :func:`nglo_rt.estimate`.
    client : None, str or distributed.Client
        As for :func:`estimate_files`: ``None`` starts a ``LocalCluster`` of ``n_workers``
        single-task worker processes (closed afterwards), a string is a scheduler's address, a
        ``Client`` is used as it is.
    n_workers : int, optional
        Worker processes of the local cluster (default: the CPUs available / ``num_threads``).
    tile_points : int, optional
        The tile limit (``None``: 2,000,000; ``0``: never tile; otherwise at least 10,000).
    num_threads : int
        Threads of the plan, of each tile's task and of the reconciliation (1 ... 256; default 1).
    seed, refine, orient, viewpoint, return_confidence, return_info : as for
        :func:`nglo_rt.estimate`.

    Returns
    -------
    What :func:`nglo_rt.estimate` returns: normals ``(N, 3)`` float32, or a tuple
    ``(normals[, confidence][, info])``. ``info.seconds`` sums the stages' seconds over the
    workers (``"total"`` too, not the wall time).

    Raises ValueError or TypeError for bad input or options before any task runs (as
    :func:`nglo_rt.estimate` does); a task's own exception; RuntimeError when every worker
    process that ran a tile died; ImportError without dask.distributed.
    """
    distributed = _need_dask()
    if num_threads is None:
        raise TypeError("num_threads must be given explicitly on Dask (threads per task), got None")
    threads = resolve_threads(num_threads)
    refine = as_bool(refine, "refine")
    if n_workers is not None:
        if client is not None:
            raise ValueError("n_workers is for the local cluster started when client is None")
        n_workers = as_count(n_workers, "n_workers", low=1)
    pts = as_points(points, "points")
    limit = as_tile_points(tile_points, DEFAULT_TILE_POINTS, MIN_TILE_POINTS)
    options = dict(orient=orient, viewpoint=viewpoint, seed=seed,
                   return_confidence=return_confidence, return_info=return_info,
                   tile_points=limit)
    if limit == 0 or pts.shape[0] <= limit:
        from .estimate import _estimator

        _estimator(threads, refine)._request(pts, orient, viewpoint, seed, return_confidence,
                                             return_info, limit)  # bad options fail here
        with _connected(distributed, client, n_workers, threads) as c:
            fut = c.submit(_whole_task, pts, threads, refine, options, pure=False,
                           key=f"nglo-rt-whole-{uuid.uuid4().hex[:12]}")
            try:
                return fut.result()
            except distributed.KilledWorker:
                raise RuntimeError("every worker process that ran the cloud's task died (a "
                                   "crash, or the worker's memory limit)") from None
    job = tiled.TiledEstimate(pts, refine=refine, num_threads=threads, **options)
    with _connected(distributed, client, n_workers, threads) as c:
        _run_tiles(distributed, c, job, threads)
    return job.finish()


def _run_tiles(distributed: Any, client: Any, job: tiled.TiledEstimate, threads: int) -> None:
    """Every tile of ``job`` as a task, a few per worker in flight (so that this process holds
    only their points), each result added as it comes. A tile's points travel inside its task
    rather than scattered ahead, so that Dask can run it again when its worker dies."""
    run = uuid.uuid4().hex[:12]
    window = 2 * max(1, len(client.scheduler_info().get("workers", {})))
    pending = distributed.as_completed()
    tile_of: dict = {}
    submitted = 0

    def submit(t: int) -> None:
        with warnings.catch_warnings():  # a tile is large by design; it is sent once
            warnings.filterwarnings("ignore", message="Sending large graph")
            fut = client.submit(_tile_task, job.tile(t), threads, pure=False,
                                key=f"nglo-rt-tile-{run}-{t}")
        tile_of[fut] = t
        pending.add(fut)

    try:
        while submitted < min(window, job.tiles):
            submit(submitted)
            submitted += 1
        for fut in pending:
            t = tile_of.pop(fut)
            try:
                result = fut.result()
            except distributed.KilledWorker:
                raise RuntimeError(f"tile {t} of {job.tiles}: every worker process that ran it "
                                   "died (a crash, or the worker's memory limit)") from None
            fut.release()
            job.add(result)
            if submitted < job.tiles:
                submit(submitted)
                submitted += 1
    finally:
        if tile_of:  # failed or interrupted: stop what is left
            client.cancel(list(tile_of))


class ClusterEstimator:
    """:meth:`nglo_rt.NormalEstimator.estimate`'s call over :func:`estimate_tiled`, for the
    command line's one input with ``--dask``: a cloud above the tile limit runs its tiles on the
    cluster, a smaller one is one task. A worker's death or a dead cluster is a ValueError, as
    the command line reports file problems."""

    def __init__(self, *, client: Any = None, n_workers: int | None = None,
                 num_threads: int = 1, seed: int = 0, refine: bool = True):
        self.client, self.n_workers = client, n_workers
        self.num_threads, self.seed, self.refine = num_threads, seed, refine

    def estimate(self, points: Any, *, orient: Any = "auto", viewpoint: Any = None,
                 return_confidence: bool = False, return_info: bool = False,
                 tile_points: int | None = None):
        try:
            return estimate_tiled(points, client=self.client, n_workers=self.n_workers,
                                  tile_points=tile_points, num_threads=self.num_threads,
                                  seed=self.seed, refine=self.refine, orient=orient,
                                  viewpoint=viewpoint, return_confidence=return_confidence,
                                  return_info=return_info)
        except (RuntimeError, OSError) as exc:  # dead workers, an unreachable scheduler
            raise ValueError(f"on the Dask cluster: {exc}") from None
