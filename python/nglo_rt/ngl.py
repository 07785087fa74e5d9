"""NGL: the per-cloud neural gradient fit (C++ core) that gives consistently oriented normals.

Internal (not in ``nglo_rt.__all__``): NGL alone with adjustable :class:`NglSettings`, for the
ablation and the tests. The public way to get NGL's normals is ``estimate(points, refine=False)``,
which always uses the defaults.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from . import _core
from ._validate import as_count, as_points, resolve_threads

MIN_POINTS = 16


_D = _core.NGL_DEFAULTS  # one source for the defaults: the C++ core's NglOptions


@dataclasses.dataclass(frozen=True)
class NglSettings:
    """Fitting settings (chosen by the ablation in docs/benchmarks.md; see there before changing
    them).

    All lengths are in the normalised frame (bounding-box centre, largest extent 1), so none of
    these depends on the input's units. Defaults come from the C++ core, so the C API and Python
    give the same result.
    """

    width: int = _D["width"]  # hidden units per layer
    depth: int = _D["depth"]  # hidden layers
    steps: int = _D["steps"]  # Adam steps
    batch: int = _D["batch"]  # queries per step
    k_target: int = _D["k_target"]  # neighbours averaged into a query's target (paper: 64)
    k_sigma: int = _D["k_sigma"]  # jitter sigma = distance to this neighbour (paper: 50)
    queries_per_point: float = _D["queries_per_point"]  # query pool size relative to N
    learning_rate: float = _D["learning_rate"]  # cosine-decayed to 5 %
    init_radius: float = _D["init_radius"]  # geometric initialisation: f starts as |x| - r
    gradient_axis: bool = _D["gradient_axis"]  # True: raw gradient; False: PCA axis on its side
    ray_parity: bool = _D["ray_parity"]  # turn round patches that rays say face inward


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
    of the cloud's extreme points, see ``report["flipped"]`` and ``report["outward_vote"]``; then
    patches that ray parity says face inward are turned round, ``report["parity_flipped"]``).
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
