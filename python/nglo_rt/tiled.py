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
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from . import _core
from ._validate import as_bool, resolve_threads
from .estimate import _estimator
from .orient import EstimateInfo

__all__ = ["Tile", "TileResult", "TiledEstimate", "estimate_tile"]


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


class TiledEstimate:
    """A tiled estimate of ``points`` ``(N, 3)`` in steps; the options are those of
    :func:`nglo_rt.estimate` (validated the same way) and the cloud must have more than
    ``tile_points`` points (``None``: 2,000,000; ``0`` is refused: it never tiles).

    The plan is made here, on this process's cached estimator for ``num_threads`` and
    ``refine``. Attributes: ``tiles`` (int), ``points`` (the validated ``(N, 3)`` float64
    cloud), ``plan`` (the core's ``TiledPlan``: picklable, ``plan.info`` what the whole-cloud
    sample decided).
    """

    def __init__(self, points: Any, *, orient: Any = "auto", viewpoint: Any = None,
                 refine: bool = True, num_threads: int | None = None, seed: int = 0,
                 return_confidence: bool = False, return_info: bool = False,
                 tile_points: int | None = None):
        self._est = _estimator(resolve_threads(num_threads), as_bool(refine, "refine"))
        self.points, self._core_options, self._confidence, self._info = self._est._request(
            points, orient, viewpoint, seed, return_confidence, return_info, tile_points)
        limit = self._core_options["tile_points"]
        if limit == 0 or self.points.shape[0] <= limit:
            raise ValueError(f"points: a tiled estimate needs more than tile_points ({limit}) "
                             f"points, got {self.points.shape[0]}: use nglo_rt.estimate")
        self.plan = self._est._core.plan_tiles(self.points, **self._core_options)
        self.tiles = int(self.plan.tiles)
        self._reconciler = _core.TileReconciler(self.plan, self.points, self._confidence)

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

    def finish(self) -> Any:
        """Once every tile is added: the normals ``(N, 3)`` float32 in input order, with
        ``return_confidence`` / ``return_info`` a tuple ``(normals[, confidence][, info])`` as
        :func:`nglo_rt.estimate` returns. ``info.seconds["total"]`` is the sum of the steps'
        seconds (not the wall time)."""
        normals, confidence, info = self._reconciler.finish(self._est._core, **self._core_options)
        out: tuple[Any, ...] = (normals,) + ((confidence,) if self._confidence else ())
        out += (EstimateInfo.from_core(info),) if self._info else ()
        return out[0] if len(out) == 1 else out
