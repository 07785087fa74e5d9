"""Classical PCA normals (unoriented), the baseline every learned stage is measured against."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _core
from ._validate import as_count, as_points, resolve_threads


def pca_normals(points: Any, *, k: int = 16, num_threads: int | None = None) -> np.ndarray:
    """Unit normals from the least-variance axis of each point's ``k`` nearest neighbours.

    Parameters
    ----------
    points : array_like, shape (N, 3), any real dtype
    k : int
        Neighbourhood size including the point itself, ``3 <= k <= N``.
    num_threads : int, optional
        ``None`` uses every CPU available to the process.

    Returns
    -------
    ndarray, shape (N, 3), float32
        Unit normals in input order. **Unoriented**: the sign only follows a fixed rule (largest
        component positive); use :func:`nglo_rt.estimate` for oriented normals.
    """
    pts = as_points(points, "points")
    if pts.shape[0] < 3:
        raise ValueError(f"points: PCA normals need at least 3 points, got {pts.shape[0]}")
    k = as_count(k, "k", low=3, high=pts.shape[0])
    return _core.pca_normals(_core.KnnIndex(pts), k, resolve_threads(num_threads))
