"""The one-call API and the reusable estimator: oriented normals for point clouds.

Both are thin wrappers over the C++ ``nglo::Estimator`` (``_core.Estimator``), which runs the
whole pipeline (NGL, the side rule, GVO) on one kd-tree and one thread pool.
"""

from __future__ import annotations

import collections
import threading
from typing import Any, Iterable, Literal, Tuple, Union, overload

import numpy as np

from . import _core
from ._validate import as_bool, as_count, as_points, as_tile_points, resolve_threads
from .orient import EstimateInfo, side_request

MAX_SEED = 2**64 - 1

# What estimate() returns for each combination of return_confidence / return_info (the
# overloads below give type checkers the one that applies).
Normals = np.ndarray  # (N, 3) float32
WithConfidence = Tuple[np.ndarray, np.ndarray]  # normals, confidence (N,) float32
WithInfo = Tuple[np.ndarray, EstimateInfo]
WithBoth = Tuple[np.ndarray, np.ndarray, EstimateInfo]
Result = Union[Normals, WithConfidence, WithInfo, WithBoth]
DEFAULT_TILE_POINTS = int(_core.DEFAULT_TILE_POINTS)
MIN_TILE_POINTS = int(_core.MIN_TILE_POINTS)


class NormalEstimator:
    """The pipeline loaded once (the GVO model, worker threads) for many clouds.

    Safe to call from several Python threads at once; each call uses ``num_threads``.

    Parameters
    ----------
    num_threads : int, optional
        Threads for both the C++ core and onnxruntime (at most 256); ``None`` uses every CPU
        available.
    seed : int
        The default seed of :meth:`estimate`. The same seed, input and thread count give the
        same result.
    refine : bool
        ``True`` (default) adds GVO (the model is loaded here); ``False`` returns NGL's normals
        alone, about twice as fast and less accurate.
    tile_points : int, optional
        The default tile limit of :meth:`estimate` (see :func:`estimate`); ``None``:
        ``DEFAULT_TILE_POINTS`` (2,000,000).
    """

    def __init__(self, *, num_threads: int | None = None, seed: int = 0, refine: bool = True,
                 tile_points: int | None = None):
        self.num_threads = resolve_threads(num_threads)
        self.seed = as_count(seed, "seed", low=0, high=MAX_SEED)
        self.refine = as_bool(refine, "refine")
        self.tile_points = as_tile_points(tile_points, DEFAULT_TILE_POINTS, MIN_TILE_POINTS)
        model_dir, library = "", ""
        if self.refine:
            from .gvo import MODELS_DIR, check_card, onnxruntime_library

            check_card(MODELS_DIR)
            model_dir, library = str(MODELS_DIR), str(onnxruntime_library())
        self._core = _core.Estimator(model_dir, library, self.num_threads, self.refine)
        self.min_points = int(self._core.min_points)

    @overload
    def estimate(self, points: Any, *, orient: Any = ..., viewpoint: Any = ...,
                 seed: int | None = ..., return_confidence: Literal[False] = ...,
                 return_info: Literal[False] = ..., tile_points: int | None = ...) -> Normals: ...
    @overload
    def estimate(self, points: Any, *, orient: Any = ..., viewpoint: Any = ...,
                 seed: int | None = ..., return_confidence: Literal[True],
                 return_info: Literal[False] = ...,
                 tile_points: int | None = ...) -> WithConfidence: ...
    @overload
    def estimate(self, points: Any, *, orient: Any = ..., viewpoint: Any = ...,
                 seed: int | None = ..., return_confidence: Literal[False] = ...,
                 return_info: Literal[True], tile_points: int | None = ...) -> WithInfo: ...
    @overload
    def estimate(self, points: Any, *, orient: Any = ..., viewpoint: Any = ...,
                 seed: int | None = ..., return_confidence: Literal[True],
                 return_info: Literal[True], tile_points: int | None = ...) -> WithBoth: ...
    @overload
    def estimate(self, points: Any, *, orient: Any = ..., viewpoint: Any = ...,
                 seed: int | None = ..., return_confidence: bool = ...,
                 return_info: bool = ..., tile_points: int | None = ...) -> Result: ...

    def estimate(self, points: Any, *, orient: Any = "auto", viewpoint: Any = None,
                 seed: int | None = None, return_confidence: bool = False,
                 return_info: bool = False, tile_points: int | None = None) -> Result:
        """Oriented unit normals ``(N, 3)`` float32 for ``points`` ``(N, 3)`` (any real dtype), in
        input order.

        ``orient``, ``viewpoint``, ``tile_points``: see :func:`estimate`. ``seed``,
        ``tile_points``: this call's (default: the estimator's). With ``return_confidence`` also
        a confidence ``(N,)`` float32 in
        [0, 1] (needs ``refine``); with ``return_info`` also an :class:`EstimateInfo`. The
        result is ``normals`` alone or a tuple ``(normals[, confidence][, info])``.
        """
        pts, core, return_confidence, return_info = self._request(
            points, orient, viewpoint, seed, return_confidence, return_info, tile_points)
        normals, confidence, info = self._core.estimate(pts, confidence=return_confidence, **core)
        out: tuple[Any, ...] = (normals,) + ((confidence,) if return_confidence else ())
        out += (EstimateInfo.from_core(info),) if return_info else ()
        return out[0] if len(out) == 1 else out

    def _request(self, points: Any, orient: Any, viewpoint: Any, seed: Any,
                 return_confidence: Any, return_info: Any,
                 tile_points: Any) -> tuple[np.ndarray, dict, bool, bool]:
        """``(points, core options, return_confidence, return_info)``: one call's input and
        options validated as :meth:`estimate` takes them; the core options are the keywords
        (seed, orient, direction, viewpoints, tile_points) of ``_core.Estimator.estimate``."""
        return_confidence, return_info, seed, tile_points = self._checked_call(
            return_confidence, return_info, seed, tile_points)
        pts = as_points(points, "points")
        if pts.shape[0] < self.min_points:
            hint = " (refine=False needs only 16)" if self.refine else ""
            raise ValueError(
                f"points: at least {self.min_points} points are needed, got {pts.shape[0]}{hint}")
        mode, direction, viewpoints = side_request(orient, viewpoint, pts.shape[0])
        core = dict(seed=seed, orient=mode, direction=list(direction), viewpoints=viewpoints,
                    tile_points=tile_points)
        return pts, core, return_confidence, return_info

    def _checked_call(self, return_confidence: Any, return_info: Any, seed: Any,
                      tile_points: Any) -> tuple[bool, bool, int, int]:
        """The per-call options, validated, with the estimator's defaults filled in."""
        return_confidence = as_bool(return_confidence, "return_confidence")
        return_info = as_bool(return_info, "return_info")
        if return_confidence and not self.refine:
            raise ValueError("return_confidence needs refine=True (confidence comes from GVO)")
        seed = self.seed if seed is None else as_count(seed, "seed", low=0, high=MAX_SEED)
        return (return_confidence, return_info, seed,
                as_tile_points(tile_points, self.tile_points, MIN_TILE_POINTS))

    @overload
    def estimate_many(self, clouds: Iterable[Any], *, orient: Any = ..., viewpoint: Any = ...,
                      seed: int | None = ..., return_confidence: Literal[False] = ...,
                      return_info: Literal[False] = ...,
                      tile_points: int | None = ...) -> list[Normals]: ...
    @overload
    def estimate_many(self, clouds: Iterable[Any], *, orient: Any = ..., viewpoint: Any = ...,
                      seed: int | None = ..., return_confidence: Literal[True],
                      return_info: Literal[False] = ...,
                      tile_points: int | None = ...) -> list[WithConfidence]: ...
    @overload
    def estimate_many(self, clouds: Iterable[Any], *, orient: Any = ..., viewpoint: Any = ...,
                      seed: int | None = ..., return_confidence: Literal[False] = ...,
                      return_info: Literal[True],
                      tile_points: int | None = ...) -> list[WithInfo]: ...
    @overload
    def estimate_many(self, clouds: Iterable[Any], *, orient: Any = ..., viewpoint: Any = ...,
                      seed: int | None = ..., return_confidence: Literal[True],
                      return_info: Literal[True],
                      tile_points: int | None = ...) -> list[WithBoth]: ...
    @overload
    def estimate_many(self, clouds: Iterable[Any], *, orient: Any = ..., viewpoint: Any = ...,
                      seed: int | None = ..., return_confidence: bool = ...,
                      return_info: bool = ..., tile_points: int | None = ...) -> list[Result]: ...

    def estimate_many(self, clouds: Iterable[Any], *, orient: Any = "auto", viewpoint: Any = None,
                      seed: int | None = None, return_confidence: bool = False,
                      return_info: bool = False, tile_points: int | None = None) -> list[Any]:
        """:meth:`estimate` with the same options for each cloud of an iterable, in order: a list
        of what :meth:`estimate` returns (normals, or tuples with ``return_confidence`` /
        ``return_info``). The flags, ``seed`` and ``tile_points`` are checked before the first
        cloud is estimated."""
        return_confidence, return_info, seed, tile_points = self._checked_call(
            return_confidence, return_info, seed, tile_points)
        return [self.estimate(c, orient=orient, viewpoint=viewpoint, seed=seed,
                              return_confidence=return_confidence, return_info=return_info,
                              tile_points=tile_points)
                for c in clouds]


# estimate() keeps a few loaded pipelines, by thread count and refine (the seed is per call).
_CACHE_SIZE = 4
_cache: collections.OrderedDict[tuple[int, bool], NormalEstimator] = collections.OrderedDict()
_cache_lock = threading.Lock()


def _estimator(num_threads: int, refine: bool) -> NormalEstimator:
    key = (num_threads, refine)
    with _cache_lock:
        est = _cache.get(key)
        if est is None:
            est = _cache[key] = NormalEstimator(num_threads=num_threads, refine=refine)
            while len(_cache) > _CACHE_SIZE:
                _cache.popitem(last=False)
        _cache.move_to_end(key)
        return est


@overload
def estimate(points: Any, *, orient: Any = ..., viewpoint: Any = ..., refine: bool = ...,
             num_threads: int | None = ..., seed: int = ...,
             return_confidence: Literal[False] = ..., return_info: Literal[False] = ...,
             tile_points: int | None = ...) -> Normals: ...
@overload
def estimate(points: Any, *, orient: Any = ..., viewpoint: Any = ..., refine: bool = ...,
             num_threads: int | None = ..., seed: int = ...,
             return_confidence: Literal[True], return_info: Literal[False] = ...,
             tile_points: int | None = ...) -> WithConfidence: ...
@overload
def estimate(points: Any, *, orient: Any = ..., viewpoint: Any = ..., refine: bool = ...,
             num_threads: int | None = ..., seed: int = ...,
             return_confidence: Literal[False] = ..., return_info: Literal[True],
             tile_points: int | None = ...) -> WithInfo: ...
@overload
def estimate(points: Any, *, orient: Any = ..., viewpoint: Any = ..., refine: bool = ...,
             num_threads: int | None = ..., seed: int = ...,
             return_confidence: Literal[True], return_info: Literal[True],
             tile_points: int | None = ...) -> WithBoth: ...
@overload
def estimate(points: Any, *, orient: Any = ..., viewpoint: Any = ..., refine: bool = ...,
             num_threads: int | None = ..., seed: int = ...,
             return_confidence: bool = ..., return_info: bool = ...,
             tile_points: int | None = ...) -> Result: ...


def estimate(
    points: Any,
    *,
    orient: Any = "auto",
    viewpoint: Any = None,
    refine: bool = True,
    num_threads: int | None = None,
    seed: int = 0,
    return_confidence: bool = False,
    return_info: bool = False,
    tile_points: int | None = None,
) -> Result:
    """Oriented unit normals for every point.

    Parameters
    ----------
    points : array_like, shape (N, 3), any real dtype
        The cloud (N >= 512 with ``refine``, else N >= 16). Scaled internally in float64, so
        units and coordinate offsets do not matter.
    orient : {"auto", "outward", "up"} or array_like of 3 floats
        The side of the normals. ``"auto"`` (default): closed clouds face outward; open
        terrain-like sheets (most normals within 30 degrees of z) face up; other open surfaces
        face the side they bulge to, and a single view (one layer of surface along its mean
        normal, as a range image holds) has each normal face the viewer.
        ``"outward"``: away from the inside of a closed surface. ``"up"`` or a direction: every
        normal that is not seen at a grazing angle faces that way (terrain: ``"up"`` = +z).
    viewpoint : array_like, shape (3,) or (N, 3), optional
        The sensor position, or one per point, in the cloud's units: each normal faces its
        sensor; normals seen near grazing take the side of their neighbours that face their
        sensors clearly. Replaces ``orient``.
    refine : bool
        ``True`` (default): NGL's normals refined by GVO on every point. ``False``: NGL alone,
        about twice as fast, less accurate.
    num_threads : int, optional
        Threads for the C++ core and onnxruntime (1 ... 256); ``None`` uses every CPU available.
    seed : int
        Seeds the fit. The same seed, input and thread count give the same result.
    return_confidence : bool
        Also return a per-point confidence (needs ``refine``).
    return_info : bool
        Also return an :class:`EstimateInfo` saying which side rule was applied.
    tile_points : int, optional
        Clouds of more points are estimated in spatial tiles of at most this many points (plus
        an overlap margin), one after another, so that memory is bounded by the tile; the tiles'
        sides are reconciled on their overlaps and one side rule is applied to the whole cloud.
        ``None``: ``DEFAULT_TILE_POINTS`` (2,000,000: smaller clouds are estimated whole);
        ``0``: never tile; otherwise at least ``MIN_TILE_POINTS`` (10,000).

    Returns
    -------
    ndarray, shape (N, 3), float32
        Unit normals in input order; with ``return_confidence`` and/or ``return_info`` a tuple
        ``(normals[, confidence][, info])``, confidence of shape (N,), float32 in [0, 1].

    A few loaded pipelines are kept between calls (by ``num_threads`` and ``refine``); for many
    clouds, :class:`NormalEstimator` makes that explicit. Ctrl-C stops a running call within a
    fraction of a second (KeyboardInterrupt).
    """
    pts = as_points(points, "points")  # bad input fails before any pipeline is loaded
    tiles = as_tile_points(tile_points, DEFAULT_TILE_POINTS, MIN_TILE_POINTS)
    est = _estimator(resolve_threads(num_threads), as_bool(refine, "refine"))
    return est.estimate(pts, orient=orient, viewpoint=viewpoint, seed=seed,
                        return_confidence=return_confidence, return_info=return_info,
                        tile_points=tiles)
