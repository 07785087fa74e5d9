"""The one-call API: oriented normals for a point cloud."""

from __future__ import annotations

from typing import Any

import numpy as np

from .ngl import ngl_normals


def estimate(
    points: Any,
    *,
    refine: bool = True,
    num_threads: int | None = None,
    seed: int = 0,
) -> np.ndarray:
    """Oriented, outward-facing unit normals for every point.

    Parameters
    ----------
    points : array_like, shape (N, 3), any real dtype
        The cloud (N >= 16). Handled in float64 and normalised internally, so units and large
        coordinate offsets do not matter.
    refine : bool
        ``True`` (default) adds the GVO refinement, which is not available in this release and
        raises ``NotImplementedError``; ``False`` returns the NGL normals.
    num_threads : int, optional
        Threads for the C++ core; ``None`` uses every CPU available to the process.
    seed : int
        Seeds the fit. The same seed and input give the same result for any thread count.

    Returns
    -------
    ndarray, shape (N, 3), float32
        Unit normals in input order.
    """
    if refine:
        raise NotImplementedError(
            "GVO refinement is not available in this release yet; "
            "call estimate(points, refine=False) for the NGL normals"
        )
    normals, _ = ngl_normals(points, num_threads=num_threads, seed=seed)
    return normals
