"""NGL: the per-cloud neural gradient fit (C++ core) that gives consistently oriented normals."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from . import _core
from ._validate import as_count, as_points, resolve_threads

MIN_POINTS = 16


@dataclasses.dataclass(frozen=True)
class NglSettings:
    """Fitting settings (chosen by the ablation in README.md; see there before changing them).

    All lengths are in the normalised frame (bounding-box centre, largest extent 1), so none of
    these depends on the input's units.
    """

    width: int = 64  # hidden units per layer
    depth: int = 3  # hidden layers
    steps: int = 600  # Adam steps
    batch: int = 2048  # queries per step
    k_target: int = 64  # neighbours averaged into a query's target vector (paper: 64)
    k_sigma: int = 50  # jitter sigma = distance to this neighbour (paper: 50)
    queries_per_point: float = 1.0  # size of the precomputed query pool relative to N
    learning_rate: float = 3e-3  # cosine-decayed to 5 %
    init_radius: float = 0.3  # geometric initialisation: f starts as |x| - r


DEFAULT_SETTINGS = NglSettings()


def ngl_normals(
    points: Any,
    *,
    num_threads: int | None = None,
    seed: int = 0,
    settings: NglSettings = DEFAULT_SETTINGS,
) -> tuple[np.ndarray, dict]:
    """Fit NGL to one cloud; return ``(normals (N, 3) float32, report dict)``.

    ``normals`` are grad f / |grad f| at the points, facing outward (the side is chosen by a vote
    of the cloud's extreme points, see ``report["flipped"]`` and ``report["outward_vote"]``).
    """
    pts = as_points(points, "points")
    if pts.shape[0] < MIN_POINTS:
        raise ValueError(
            f"points: NGL needs at least {MIN_POINTS} points, got {pts.shape[0]}"
        )
    seed = as_count(seed, "seed", low=0, high=2**63 - 1)
    return _core.ngl_normals(
        pts, **dataclasses.asdict(settings), seed=seed, num_threads=resolve_threads(num_threads)
    )
