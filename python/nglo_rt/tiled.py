"""One big cloud's tiles as separate steps, to estimate them elsewhere (other processes or
machines; :func:`nglo_rt.dask.estimate_tiled` runs them on a Dask cluster).

The steps are those :func:`nglo_rt.estimate` runs one after another for a cloud of more than
``tile_points`` points (docs/design.md, "Tiles"), so they give its normals bit for bit with the
same seed, options and thread count:

1. :class:`TiledEstimate` plans on the whole cloud (the tiles, their margins, the whole-cloud
   sample's decisions); :meth:`TiledEstimate.tile` gives each tile's :class:`Tile`: a small job
   and the coordinates of its own points and margin.
2. :func:`estimate_tile` estimates one :class:`Tile` anywhere, in any order, and returns a
   :class:`TileResult`.
3. :meth:`TiledEstimate.add` takes each result (in any order); :meth:`TiledEstimate.finish`
   reconciles the tiles' sides and applies the side rule.

>>> job = nglo_rt.tiled.TiledEstimate(points, tile_points=1_000_000, num_threads=2)
>>> for t in range(job.tiles):
...     job.add(nglo_rt.tiled.estimate_tile(job.tile(t), num_threads=2))
>>> normals = job.finish()   # == nglo_rt.estimate(points, tile_points=1_000_000, num_threads=2)

Out of core: ``points`` may be a float64 memory map (``np.load(path, mmap_mode="r")``) and the
normals go into ``out`` (a float32 memory map); :meth:`TiledEstimate.run` then estimates the
tiles here one at a time, each gathered from the map, so that memory is bounded by the tile
(docs/design.md, "Tiles"). :func:`estimate_file` does it all for a point-cloud file.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import os
from typing import Any

import numpy as np

from . import _core
from ._validate import as_bool, resolve_threads
from .estimate import _estimator
from .orient import EstimateInfo

__all__ = ["FileEstimate", "Tile", "TileResult", "TiledEstimate", "estimate_file",
           "estimate_tile"]


@dataclasses.dataclass(frozen=True)
class Tile:
    """One tile's work, to send where it runs.

    tile : its index in the plan (int).
    job : ``(tile, seed, sheets, refine)``, what its estimate needs besides the points.
    points : ``(M, 3)`` float64, its own points then its margin (the other tiles' points near
        it), in the cloud's coordinates.
    own : how many of the rows are its own points (the first ``own``).
    confidence : whether the estimate returns its confidence.
    """

    tile: int
    job: tuple
    points: np.ndarray
    own: int
    confidence: bool = False


@dataclasses.dataclass(frozen=True)
class TileResult:
    """What :func:`estimate_tile` returns: ``normals`` ``(M, 3)`` float32 for the tile's rows,
    ``confidence`` ``(own,)`` float32 for its own points (or ``None``), and ``report`` (the
    stages' seconds and counts, for :class:`~nglo_rt.orient.EstimateInfo`)."""

    tile: int
    normals: np.ndarray
    confidence: np.ndarray | None
    report: dict


@dataclasses.dataclass(frozen=True)
class FileEstimate:
    """What :func:`estimate_file` did: ``points`` (int), ``info`` (the
    :class:`~nglo_rt.orient.EstimateInfo` of the estimate), ``out_of_core`` (whether the
    coordinates and normals were memory-mapped from temporary files rather than held in
    memory) and ``notes`` (what the command line prints as notes, e.g. ``"tiles: estimated in
    8 spatial tiles ..."``)."""

    points: int
    info: EstimateInfo
    out_of_core: bool
    notes: list


def estimate_file(path: str | os.PathLike, output: str | os.PathLike, *, orient: Any = "auto",
                  viewpoint: Any = None, sensor_dims: Any = None, refine: bool = True,
                  num_threads: int | None = None, seed: int = 0, confidence: bool = False,
                  ascii: bool = False, tile_points: int | None = None,
                  temp_dir: str | os.PathLike | None = None) -> FileEstimate:
    """``nglo-rt estimate path -o output`` from Python: the input's normals (``nx ny nz``
    float32, and ``confidence``) added to its records, written atomically to ``output`` (the
    format from the extension; docs/cli.md has the rules).

    A LAS/LAZ, binary PLY or NPY input written to the same format is streamed; when it has more
    than ``tile_points`` points (``None``: 2,000,000) it is estimated **out of core**: its
    coordinates are written once to a temporary float64 file and memory-mapped, the tiles are
    planned on the map and estimated one at a time (each tile's points and margin gathered from
    it), the normals go into a float32 memory map and the output is written from the input's
    records and that map. Memory is then bounded by one tile, not the cloud (docs/design.md,
    "Tiles"); the temporary files (24 bytes a point, 36 with the normals, 24 more with per-point
    sensors, 4 more with the confidence) are in ``temp_dir`` (default: the output's directory)
    and removed on success, failure and Ctrl-C. The normals are those of
    ``nglo_rt.estimate(points, tile_points=..., num_threads=..., seed=...)``, bit for bit.

    Parameters: ``orient``, ``viewpoint`` (one position), ``refine``, ``num_threads``,
    ``seed``, ``tile_points`` as for :func:`nglo_rt.estimate`; ``sensor_dims``: three attribute
    names holding per-point sensor positions; ``confidence``: also write GVO's confidence;
    ``ascii``: ASCII PLY output. Raises :class:`~nglo_rt.fileio.CloudFileError` (a
    ValueError naming the file) for a file's problems, ValueError or TypeError for bad options.
    """
    from . import batch, cli_estimate

    opts = batch.options(num_threads=num_threads, seed=seed, refine=refine, orient=orient,
                         viewpoint=viewpoint, sensor_dims=sensor_dims, confidence=confidence,
                         ascii=ascii, tile_points=tile_points)
    args = argparse.Namespace(input=os.fspath(path), output=os.fspath(output), quiet=False, **opts)
    notes: list[str] = []

    class Collected(cli_estimate.Progress):  # the file's notes, returned instead of printed
        def note(self, text: str, topic: str = "note") -> None:
            notes.append(f"{topic}: {text}")

    progress = Collected(io.StringIO(), enabled=False)
    est = batch._estimator(batch._estimators, opts["threads"], opts["seed"], opts["refine"])
    points, info, out_of_core = cli_estimate._estimate_file(args, progress, est, temp_dir)
    return FileEstimate(points, info, out_of_core, notes)


def estimate_tile(tile: Tile, *, num_threads: int | None = None) -> TileResult:
    """Estimate one :class:`Tile` with ``num_threads`` threads (``None``: every CPU), on this
    process's cached estimator. The same thread count as the plan's gives the in-process
    result's bits."""
    if not isinstance(tile, Tile):
        raise TypeError(f"tile must be a nglo_rt.tiled.Tile, got {type(tile).__name__}")
    est = _estimator(resolve_threads(num_threads), bool(tile.job[3]))
    normals, confidence, report = est._core.estimate_tile(
        tile.job, np.ascontiguousarray(tile.points, dtype=np.float64),
        confidence=tile.confidence)
    if confidence is not None:
        confidence = confidence[:tile.own].copy()
    return TileResult(tile.tile, normals, confidence, report)


def _check_out(a: Any, shape: tuple[int, ...], name: str) -> None:
    """``None``, or an array the normals can be written into in place (never a silent copy)."""
    if a is None:
        return
    if (not isinstance(a, np.ndarray) or a.dtype != np.float32 or not a.flags.c_contiguous
            or not a.flags.writeable):
        raise ValueError(f"{name} must be a writable C-contiguous float32 array")
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")


class TiledEstimate:
    """A tiled estimate of ``points`` ``(N, 3)`` in steps; the options are those of
    :func:`nglo_rt.estimate` (validated the same way) and the cloud must have more than
    ``tile_points`` points (``None``: 2,000,000; ``0`` is refused: it never tiles).

    The plan is made here, on this process's cached estimator for ``num_threads`` and
    ``refine``. Attributes: ``tiles`` (int), ``points`` (the validated ``(N, 3)`` float64
    cloud: a C-contiguous float64 array, a memory map included, is used as it is, not copied),
    ``plan`` (the core's ``TiledPlan``: picklable, ``plan.info`` what the whole-cloud sample
    decided).

    ``out`` (``(N, 3)`` float32) and ``confidence_out`` (``(N,)`` float32): writable
    C-contiguous arrays, memory maps included, that :meth:`finish` writes the normals and the
    confidence into and returns (default: new arrays).
    """

    def __init__(self, points: Any, *, orient: Any = "auto", viewpoint: Any = None,
                 refine: bool = True, num_threads: int | None = None, seed: int = 0,
                 return_confidence: bool = False, return_info: bool = False,
                 tile_points: int | None = None, out: np.ndarray | None = None,
                 confidence_out: np.ndarray | None = None, _est: Any = None):
        # _est: the command line's NormalEstimator (its threads and refine), not a second one
        self._est = _est or _estimator(resolve_threads(num_threads), as_bool(refine, "refine"))
        self.points: np.ndarray
        self._core_options: dict
        self._confidence: bool
        self._info: bool
        self.points, self._core_options, self._confidence, self._info = self._est._request(
            points, orient, viewpoint, seed, return_confidence, return_info, tile_points)
        limit = self._core_options["tile_points"]
        if limit == 0 or self.points.shape[0] <= limit:
            raise ValueError(f"points: a tiled estimate needs more than tile_points ({limit}) "
                             f"points, got {self.points.shape[0]}: use nglo_rt.estimate")
        if confidence_out is not None and not self._confidence:
            raise ValueError("confidence_out needs return_confidence=True")
        n = self.points.shape[0]  # checked here, before the plan's work, and again in the core
        _check_out(out, (n, 3), "out")
        _check_out(confidence_out, (n,), "confidence_out")
        self.plan = self._est._core.plan_tiles(self.points, **self._core_options)
        self.tiles = int(self.plan.tiles)
        self._reconciler = _core.TileReconciler(self.plan, self.points, self._confidence,
                                                out=out, confidence_out=confidence_out)

    def tile(self, t: int) -> Tile:
        """Tile ``t``'s :class:`Tile` (its rows gathered from the cloud: about 24 bytes a row)."""
        own, margin = self.plan.tile_rows(t, self.points)
        rows = np.concatenate([own, margin])
        return Tile(int(t), tuple(self.plan.job(t)), self.points[rows], int(own.size),
                    self._confidence)

    def add(self, result: TileResult) -> None:
        """Take one tile's result (each tile once, in any order)."""
        if not isinstance(result, TileResult):
            raise TypeError(f"result must be a nglo_rt.tiled.TileResult, got {type(result).__name__}")
        self._reconciler.add(result.tile, result.normals, result.confidence, result.report)

    @property
    def added(self) -> int:
        """How many tiles' results were added."""
        return int(self._reconciler.added)

    def run(self) -> Any:
        """Estimate every tile here, one after another, on the plan's estimator (its threads),
        then :meth:`finish`: the result of ``nglo_rt.estimate(points, tile_points=...)``, bit
        for bit. Only one tile's rows are gathered from ``points`` at a time."""
        for t in range(self.tiles):
            tile = self.tile(t)
            own = tile.own
            normals, confidence, report = self._est._core.estimate_tile(
                tile.job, tile.points, confidence=tile.confidence)
            del tile  # its rows (24 bytes a point) before the next tile's
            if confidence is not None:
                confidence = confidence[:own].copy()
            self.add(TileResult(t, normals, confidence, report))
        return self.finish()

    def finish(self) -> Any:
        """Once every tile is added: the normals ``(N, 3)`` float32 in input order, with
        ``return_confidence`` / ``return_info`` a tuple ``(normals[, confidence][, info])`` as
        :func:`nglo_rt.estimate` returns. ``info.seconds["total"]`` is the sum of the steps'
        seconds (not the wall time)."""
        normals, confidence, info = self._reconciler.finish(self._est._core, **self._core_options)
        out: tuple[Any, ...] = (normals,) + ((confidence,) if self._confidence else ())
        out += (EstimateInfo.from_core(info),) if self._info else ()
        return out[0] if len(out) == 1 else out
