"""Exact k-nearest-neighbour search (kd-tree in the C++ core).

:func:`knn` builds, queries and drops a tree in one call; :class:`KDTree` keeps one for many
queries. Both return ``(distances, indices)``, in that order, as ``scipy.spatial.KDTree.query``
does.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _core
from ._validate import as_count, as_points, resolve_threads


class KDTree:
    """An exact kd-tree over a point set, built once and queried many times.

    Parameters
    ----------
    points : array_like, shape (N, 3), any real dtype
        The point set searched (N >= 1). Computed in float64, centred first, so large offsets
        are fine. The tree keeps its own copy: later changes to ``points`` do not affect it.

    Attributes
    ----------
    n : int
        The number of points indexed (also ``len(tree)``).

    The tree is read-only once built: :meth:`query` and :meth:`query_self` may run from several
    Python threads at once (the search releases the GIL). Results are those of :func:`knn` on
    the same points, bit for bit.
    """

    def __init__(self, points: Any):
        pts = as_points(points, "points")
        self.n: int = int(pts.shape[0])
        self._index = _core.KnnIndex(pts)

    def __len__(self) -> int:
        return self.n

    def __repr__(self) -> str:
        return f"nglo_rt.KDTree(<{self.n} points>)"

    def query(
        self, x: Any, k: int, *, num_threads: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest indexed points of each query position, exactly.

        Parameters
        ----------
        x : array_like, shape (M, 3), any real dtype
            Query positions (M >= 1, finite).
        k : int
            Neighbours per query, ``1 <= k <= n``.
        num_threads : int, optional
            Threads for the search (1 ... 256); ``None`` uses every CPU available to the
            process. The result does not depend on it.

        Returns
        -------
        distances : ndarray, shape (M, k), float32
            Euclidean distances, ascending along each row.
        indices : ndarray, shape (M, k), int64
            Row ``i`` lists indices into the indexed points, nearest first; ties are ordered by
            index.
        """
        if x is None:
            raise TypeError("x must be an (M, 3) array of query positions; "
                            "for the indexed points themselves use query_self(k)")
        queries = as_points(x, "x")
        k = as_count(k, "k", low=1, high=self.n)
        indices, distances = self._index.query(queries, k, resolve_threads(num_threads))
        return distances, indices

    def query_self(
        self, k: int, *, num_threads: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest indexed points of every indexed point (the point itself included).

        Each point is first in its own row, even when other points coincide with it; the rest
        of the row is ordered by distance, ties by index. ``k``, ``num_threads`` and the
        returned ``(distances, indices)``, shape (n, k), float32 and int64, are as for
        :meth:`query`.
        """
        k = as_count(k, "k", low=1, high=self.n)
        indices, distances = self._index.query_self(k, resolve_threads(num_threads))
        return distances, indices


def knn(
    points: Any,
    k: int,
    *,
    queries: Any = None,
    num_threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest points of each query, exactly: ``(distances, indices)``.

    A one-call form of :class:`KDTree`: ``knn(points, k)`` equals
    ``KDTree(points).query_self(k)`` and ``knn(points, k, queries=q)`` equals
    ``KDTree(points).query(q, k)``.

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
    distances : ndarray, shape (M, k), float32
        Euclidean distances, ascending along each row.
    indices : ndarray, shape (M, k), int64
        Row ``i`` lists indices into ``points``, nearest first; ties are ordered by index.
    """
    pts = as_points(points, "points")
    k = as_count(k, "k", low=1, high=pts.shape[0])
    threads = resolve_threads(num_threads)
    qs = None if queries is None else as_points(queries, "queries")
    index = _core.KnnIndex(pts)
    if qs is None:
        indices, distances = index.query_self(k, threads)
    else:
        indices, distances = index.query(qs, k, threads)
    return distances, indices
