"""The one-call API and the reusable estimator: oriented normals for point clouds."""

from __future__ import annotations

import threading
from typing import Any, Iterable

import numpy as np

from . import _core
from ._validate import as_count, as_points, resolve_threads
from .ngl import MIN_POINTS, ngl_normals


class NormalEstimator:
    """Loads the GVO model once and serves many clouds (NGL, then GVO on every point).

    Safe to call from several Python threads at once (the C++ core and onnxruntime sessions are
    re-entrant and the estimator holds no per-call state); each call uses ``num_threads``.

    Parameters
    ----------
    num_threads : int, optional
        Threads for both the C++ core and onnxruntime; ``None`` uses every CPU available.
    seed : int
        Seeds the NGL fit and the candidate sampler. Same seed, input and thread count give the
        same result.
    refine : bool
        ``True`` (default) adds GVO (the model is loaded here); ``False`` returns NGL's normals
        alone, about twice as fast and less accurate (README, "GVO").
    """

    def __init__(self, *, num_threads: int | None = None, seed: int = 0, refine: bool = True):
        self.num_threads = resolve_threads(num_threads)
        self.seed = as_count(seed, "seed", low=0, high=2**63 - 1)
        self.refine = bool(refine)
        self._refiner = None
        if self.refine:
            from .gvo import GvoRefiner

            self._refiner = GvoRefiner(num_threads=self.num_threads)

    def estimate(self, points: Any, *, return_confidence: bool = False):
        """Unit outward normals ``(N, 3)`` float32 for ``points`` ``(N, 3)`` (any real dtype), in
        input order. With ``return_confidence``: ``(normals, confidence)``, confidence ``(N,)``
        float32 in [0, 1] (the GVO head's own verdict on each normal; needs ``refine``)."""
        if return_confidence and self._refiner is None:
            raise ValueError("return_confidence needs refine=True (confidence comes from GVO)")
        pts = as_points(points, "points")
        min_points = max(MIN_POINTS, self._refiner.min_points if self._refiner else 0)
        if pts.shape[0] < min_points:
            hint = " (refine=False needs only %d)" % MIN_POINTS if self._refiner else ""
            raise ValueError(
                f"points: at least {min_points} points are needed, got {pts.shape[0]}{hint}")
        coarse, _ = ngl_normals(pts, num_threads=self.num_threads, seed=self.seed)
        if self._refiner is None:
            return coarse
        index = _core.KnnIndex(pts)
        normals, confidence = self._refiner.refine(index, coarse, confidence=return_confidence)
        return (normals, confidence) if return_confidence else normals

    def estimate_many(self, clouds: Iterable[Any]) -> list[np.ndarray]:
        """``estimate`` for each cloud of an iterable, in order."""
        return [self.estimate(c) for c in clouds]


_cache: dict[tuple[int, int, bool], NormalEstimator] = {}
_cache_lock = threading.Lock()


def _estimator(num_threads: int | None, seed: int, refine: bool) -> NormalEstimator:
    key = (resolve_threads(num_threads), as_count(seed, "seed", low=0, high=2**63 - 1), bool(refine))
    with _cache_lock:
        est = _cache.get(key)
        if est is None:
            est = _cache[key] = NormalEstimator(num_threads=key[0], seed=key[1], refine=key[2])
        return est


def estimate(
    points: Any,
    *,
    refine: bool = True,
    num_threads: int | None = None,
    seed: int = 0,
    return_confidence: bool = False,
):
    """Oriented, outward-facing unit normals for every point.

    Parameters
    ----------
    points : array_like, shape (N, 3), any real dtype
        The cloud (N >= 512 with ``refine``, else N >= 16). Handled in float64 and normalised
        internally, so units and large coordinate offsets do not matter.
    refine : bool
        ``True`` (default): NGL's normals refined by GVO on every point (each point's plane fit
        scale chosen by the network), keeping NGL's orientation. ``False``: NGL's normals alone,
        about twice as fast, less accurate (README, "GVO").
    num_threads : int, optional
        Threads for the C++ core and onnxruntime; ``None`` uses every CPU available.
    seed : int
        Seeds the fit and the candidate sampler. The same seed, input and thread count give the
        same result.

    return_confidence : bool
        Also return a per-point confidence (needs ``refine``).

    Returns
    -------
    ndarray, shape (N, 3), float32
        Unit normals in input order; with ``return_confidence`` a tuple ``(normals,
        confidence)``, confidence of shape (N,), float32 in [0, 1], higher = more likely right.

    The model is loaded once per (num_threads, seed, refine) and reused; for many clouds,
    :class:`NormalEstimator` makes that explicit.
    """
    return _estimator(num_threads, seed, refine).estimate(points, return_confidence=return_confidence)
