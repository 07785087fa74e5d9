"""Exact k-nearest-neighbour search (kd-tree in the C++ core)."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _core
from ._validate import as_count, as_points, resolve_threads


def knn(
    points: Any,
    k: int,
    *,
    queries: Any = None,
    num_threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest points of each query, exactly.

    Parameters
    ----------
    points : array_like, shape (N, 3), any real dtype
        The point set searched. Computed in float64, centred first, so large offsets are fine.
    k : int
        Neighbours per query, ``1 <= k <= N``.
    queries : array_like, shape (M, 3), optional
        Query positions. ``None`` (default) queries the points themselves; each point is then
        first in its own row, even when other points coincide with it.
    num_threads : int, optional
        Threads for the search; ``None`` uses every CPU available to the process.

    Returns
    -------
    indices : ndarray, shape (M, k), int64
        Row ``i`` lists indices into ``points``, nearest first; ties are ordered by index.
    distances : ndarray, shape (M, k), float32
        The matching Euclidean distances, ascending.
    """
    pts = as_points(points, "points")
    k = as_count(k, "k", low=1, high=pts.shape[0])
    threads = resolve_threads(num_threads)
    index = _core.KnnIndex(pts)
    if queries is None:
        return index.query_self(k, threads)
    return index.query(as_points(queries, "queries"), k, threads)
