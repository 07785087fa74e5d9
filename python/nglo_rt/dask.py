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

Importing :mod:`nglo_rt` does not import this module or Dask.
"""

from __future__ import annotations

import logging
import os
import uuid
from collections.abc import Callable, Iterable
from typing import Any

from . import batch
from ._validate import as_count, resolve_threads
from .batch import FileResult

__all__ = ["FileResult", "estimate_files", "worker_env"]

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

    cluster = own_client = None
    if client is None:
        workers = n_workers or max(1, resolve_threads(None) // threads)
        cluster = distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
            silence_logs=logging.ERROR, env=worker_env(threads))
        client = own_client = distributed.Client(cluster)
    elif isinstance(client, str):
        client = own_client = distributed.Client(client)
    futures = {}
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
        if own_client is not None:
            own_client.close()
        if cluster is not None:
            cluster.close()
    return [results[os.fspath(p)] for p in given]
