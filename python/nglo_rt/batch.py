"""Many point-cloud files, one after another in this process: ``nglo-rt estimate A B ... -o DIR``.

Each input is estimated by the same code as ``nglo-rt estimate IN -o OUT`` (same readers, writer
and file safety: the output is written atomically, the input is never overwritten) and written
to ``out_dir`` under the input's file name. A file that fails is reported in its
:class:`FileResult` and the others go on. :mod:`nglo_rt.dask` runs the same per-file work as
tasks on a Dask cluster.
"""

from __future__ import annotations

import argparse
import io
import math
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import fileio
from ._validate import as_bool, as_count, as_tile_points, resolve_threads
from .estimate import DEFAULT_TILE_POINTS, MAX_SEED, MIN_TILE_POINTS

__all__ = ["FileResult", "estimate_files"]


@dataclass
class FileResult:
    """What happened to one input file.

    path : the input file, as given.
    output : the output file (``out_dir`` / the input's file name).
    ok : whether the output was written completely.
    error : the one-line reason when not ``ok`` (it names the file), else ``None``.
    seconds : wall time of reading, estimating and writing (float).
    points : the number of points estimated, ``None`` when the file was not read.
    notes : what the command line would print as notes for this file (e.g. ``"orientation:
        outward (closed: 94 % of rays decided)"``, attributes a format cannot keep).
    """

    path: str
    output: str
    ok: bool
    error: str | None = None
    seconds: float = 0.0
    points: int | None = None
    notes: list[str] = field(default_factory=list)


def options(*, num_threads: int | None = 1, seed: int = 0, refine: bool = True,
            orient: Any = "auto", viewpoint: Any = None, sensor_dims: Any = None,
            confidence: bool = False, ascii: bool = False, tile_points: int | None = None) -> dict:
    """The per-file options as the command line's parsed arguments hold them (a plain dict, so it
    travels to Dask workers); raises ValueError/TypeError naming a bad option."""
    threads = None if num_threads is None else resolve_threads(num_threads)
    refine = as_bool(refine, "refine")
    confidence = as_bool(confidence, "confidence")
    if confidence and not refine:
        raise ValueError("confidence=True needs refine=True (confidence comes from GVO)")
    given = [n for n, v in (("orient", None if orient == "auto" else orient),
                            ("viewpoint", viewpoint), ("sensor_dims", sensor_dims)) if v is not None]
    if len(given) > 1:
        raise ValueError(f"give at most one of orient, viewpoint and sensor_dims, got {' and '.join(given)}")
    if isinstance(orient, str):
        if orient.lower() not in ("auto", "outward", "up"):
            raise ValueError(f"orient must be 'auto', 'outward', 'up' or a direction (x, y, z), "
                             f"got {orient!r}")
        orient = orient.lower()
    else:
        orient = _three(orient, "orient")
        if not any(orient):
            raise ValueError(f"orient as a direction may not be zero, got {orient!r}")
    if viewpoint is not None:  # one sensor for every file; per-point sensors: sensor_dims
        viewpoint = _three(viewpoint, "viewpoint")
    if sensor_dims is not None:
        names = tuple(sensor_dims) if not isinstance(sensor_dims, str) else tuple(sensor_dims.split(","))
        if len(names) != 3 or not all(isinstance(n, str) and n.strip() for n in names):
            raise ValueError(f"sensor_dims must be three attribute names, got {sensor_dims!r}")
        sensor_dims = tuple(n.strip() for n in names)
    return {"threads": threads, "seed": as_count(seed, "seed", low=0, high=MAX_SEED),
            "refine": refine, "orient": orient, "viewpoint": viewpoint,
            "sensor_dims": sensor_dims, "confidence": confidence, "ascii": as_bool(ascii, "ascii"),
            # None: the estimator's default limit (DEFAULT_TILE_POINTS), as for one input
            "tile_points": None if tile_points is None
            else as_tile_points(tile_points, DEFAULT_TILE_POINTS, MIN_TILE_POINTS)}


def _three(value: Any, name: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be three finite numbers (x, y, z), got {value!r}") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be three finite numbers (x, y, z), got {value!r}")
    return values


def plan(paths: Iterable[str | os.PathLike], out_dir: str | os.PathLike, *,
         absolute: bool = False) -> tuple[list[tuple[str, str]], list[FileResult]]:
    """``(jobs, refused)``: an (input, output) pair for each input that may be written, and a
    failed :class:`FileResult` for each that may not (an output that would be one of the
    inputs). Creates ``out_dir`` if missing. Raises ValueError when no input is given, an input
    has an unknown format, two inputs share a file name, or ``out_dir`` is not a directory.
    ``absolute``: make every path absolute (for workers whose current directory differs)."""
    paths = [os.fspath(p) for p in (paths if not isinstance(paths, (str, os.PathLike)) else [paths])]
    if not paths:
        raise ValueError("no input files given")
    for p in paths:
        fileio.format_of(p)  # unknown formats fail before any work
    by_name: dict[str, str] = {}
    for p in paths:
        name = Path(p).name
        if name in by_name:
            raise ValueError(f"two inputs have the file name {name!r} ({by_name[name]} and {p}): "
                             "their outputs would be the same file in the output directory")
        by_name[name] = p
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise fileio.CloudFileError(f"{out}: is not a directory (several inputs are written "
                                    "into the directory -o names)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise fileio.CloudFileError(f"{out}: cannot create the output directory "
                                    f"({exc.strerror or exc})") from None
    inputs = {}  # (device, inode) -> input, to refuse an output that is any of the inputs
    for p in paths:
        try:
            st = os.stat(p)
            inputs[(st.st_dev, st.st_ino)] = p
        except OSError:
            pass  # reported when the file is read
    jobs, refused = [], []
    for p in paths:
        target = out / Path(p).name
        try:
            st = os.stat(target)
            other = inputs.get((st.st_dev, st.st_ino))
        except OSError:
            other = None
        if other is not None:
            refused.append(FileResult(
                p, str(target), False,
                f"{target}: is the same file as the input {other}; the input is never "
                "overwritten: write the outputs to another directory"))
            continue
        if absolute:
            jobs.append((os.path.abspath(p), os.path.abspath(target)))
        else:
            jobs.append((p, str(target)))
    return jobs, refused


class _Notes:
    """A :class:`cli_estimate.Progress` that keeps the notes instead of printing them."""

    def __init__(self):
        from .cli_estimate import Progress

        self.progress = Progress(io.StringIO(), enabled=False)
        self.notes: list[str] = []
        self.progress.note = lambda text, topic="note": self.notes.append(f"{topic}: {text}")


_estimators: dict = {}  # this process's estimators, by (threads, seed, refine): loaded once
_estimators_lock = threading.Lock()


def _estimator(cache: dict, threads: int | None, seed: int, refine: bool):
    from .cli_estimate import _new_estimator

    key = (threads, seed, refine)
    with _estimators_lock:
        if key not in cache:
            cache[key] = _new_estimator(threads, seed, refine)
        return cache[key]


def run_file(path: str, output: str, opts: dict, cache: dict | None = None) -> FileResult:
    """Estimate one file as ``nglo-rt estimate path -o output`` would, never raising for the
    file's own problems: they go into the returned record. ``opts``: from :func:`options`;
    ``cache``: where estimators are kept between calls (default: this process's)."""
    from .cli_estimate import error_line, _run

    start = time.perf_counter()
    args = argparse.Namespace(input=path, output=output, quiet=False, **opts)
    notes = _Notes()
    try:
        est = _estimator(_estimators if cache is None else cache, opts["threads"], opts["seed"],
                         opts["refine"])
        points = _run(args, notes.progress, est)
    except (ValueError, OSError, MemoryError) as exc:
        message = error_line(exc)
        if not (message.startswith(path) or message.startswith(output)):
            message = f"{path}: {message}"
        return FileResult(path, output, False, message, time.perf_counter() - start,
                          notes=notes.notes)
    return FileResult(path, output, True, None, time.perf_counter() - start, points, notes.notes)


def estimate_files(paths: Iterable[str | os.PathLike], out_dir: str | os.PathLike, *,
                   num_threads: int | None = None, seed: int = 0, refine: bool = True,
                   orient: Any = "auto", viewpoint: Any = None, sensor_dims: Any = None,
                   confidence: bool = False, ascii: bool = False, tile_points: int | None = None,
                   on_result: Callable[[FileResult], None] | None = None) -> list[FileResult]:
    """Estimate every file of ``paths`` in turn, in this process, into ``out_dir``.

    Parameters
    ----------
    paths : iterable of str or path-like
        Point-cloud files (the formats of ``nglo-rt estimate``); their file names must differ.
    out_dir : str or path-like
        The output directory (created if missing); each output is ``out_dir`` / the input's
        file name, same format, with ``nx ny nz`` float32 added (and ``confidence``).
    num_threads : int, optional
        Threads per estimate (1 ... 256; ``None``: every CPU available).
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
        Clouds of more points are estimated in spatial tiles, as for :func:`nglo_rt.estimate`
        (``None``: 2,000,000; ``0``: never tile; otherwise at least 10,000).
    on_result : callable, optional
        Called with each :class:`FileResult` as soon as its file is done.

    Returns
    -------
    list of FileResult
        One per input, in input order. A file that failed has ``ok=False`` and its ``error``;
        the others are written regardless. The model is loaded once for all files.
    """
    opts = options(num_threads=num_threads, seed=seed, refine=refine, orient=orient,
                   viewpoint=viewpoint, sensor_dims=sensor_dims, confidence=confidence,
                   ascii=ascii, tile_points=tile_points)
    jobs, refused = plan(paths, out_dir)
    results = {r.path: r for r in refused}
    for r in refused:
        if on_result is not None:
            on_result(r)
    cache: dict = {}
    for path, output in jobs:
        results[path] = run_file(path, output, opts, cache)
        if on_result is not None:
            on_result(results[path])
    return [results[os.fspath(p)] for p in _as_list(paths)]


def _as_list(paths) -> list:
    return [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)


# ---------------------------------------------------------------------------- the command line

def check_cli_args(args: argparse.Namespace, error: Callable[[str], None]) -> None:
    """Usage checks of ``nglo-rt estimate`` with several inputs or ``--dask``."""
    if args.workers is not None and args.dask is None:
        error("--workers sets the processes of --dask's local cluster: add --dask")
    if args.workers is not None and args.dask:
        error("--workers applies to the local cluster only; a cluster at a scheduler address "
              "has its own workers")
    if args.workers is not None and args.workers < 1:
        error(f"--workers must be at least 1, got {args.workers}")
    if args.dask and Path(args.dask).suffix.lower() in fileio.FORMATS:
        error(f"--dask {args.dask!r} looks like an input file, not a scheduler address: put "
              "--dask after the inputs or write --dask=ADDRESS")


def cli_run(args: argparse.Namespace, progress) -> int:
    """``nglo-rt estimate A B ... -o DIR [--dask [ADDRESS]]``: one line per failed file on
    stderr, exit status 1 when any failed."""
    stream = progress.stream

    def report(r: FileResult) -> None:
        if r.ok:
            if not args.quiet:
                for note in r.notes:
                    stream.write(f"nglo-rt: {r.path}: {note}\n")
                stream.write(f"nglo-rt: wrote {r.output} ({r.points} points, {r.seconds:.2f} s)\n")
        else:
            stream.write(f"nglo-rt: error: {r.error}\n")
        stream.flush()

    common = dict(seed=args.seed, refine=args.refine, orient=args.orient,
                  viewpoint=args.viewpoint, sensor_dims=args.sensor_dims,
                  confidence=args.confidence, ascii=args.ascii, tile_points=args.tile_points,
                  on_result=report)
    if args.dask is None:
        results = estimate_files(args.input, args.output, num_threads=args.threads, **common)
    else:
        from .dask import _need_dask, estimate_files as on_dask

        try:
            _need_dask()
        except ImportError as exc:
            stream.write(f"nglo-rt: error: --dask: {exc}\n")
            return 1
        results = on_dask(args.input, args.output, client=args.dask or None,
                          n_workers=args.workers, num_threads=args.threads or 1, **common)
    failed = sum(not r.ok for r in results)
    if not args.quiet:
        stream.write(f"nglo-rt: {len(results) - failed} of {len(results)} files written to "
                     f"{args.output}" + (f"; {failed} failed\n" if failed else "\n"))
    return 1 if failed else 0
