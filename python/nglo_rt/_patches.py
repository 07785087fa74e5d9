"""Which neighbours make a GVO patch (shared by training and inference)."""

from __future__ import annotations

import numpy as np


def patch_ranks(near: int, far: int, reach: int) -> np.ndarray:
    """Neighbour ranks of a patch: the ``near`` nearest (rank 0 = the point itself), then ``far``
    ranks spread evenly over the rest of the ``reach`` nearest. The dense core keeps detail, the
    sparse ring gives the lever arm that noisy clouds need, at the cost of near + far points."""
    if near < 1 or far < 0 or reach < near + far:
        raise ValueError(f"need near >= 1, far >= 0 and reach >= near + far, got {near}, {far}, {reach}")
    ring = np.round(np.linspace(near, reach - 1, far)).astype(np.int64) if far else np.empty(0, np.int64)
    ranks = np.concatenate([np.arange(near, dtype=np.int64), ring])
    if np.any(np.diff(ranks) <= 0):
        raise ValueError("patch ranks collide; increase reach")
    return ranks
