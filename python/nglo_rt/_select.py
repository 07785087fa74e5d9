"""Turning GVO's outputs into a normal (the C++ core's code; training validation uses it too)."""

from __future__ import annotations

import numpy as np

from . import _core


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def solve_from_angles(candidates: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Least-squares unit normal n with v_j . n ~ cos(angle_j) for each patch.

    candidates: (P, K, 3) unit vectors in a cap around the expected normal (so v_j . n > 0);
    angles: (P, K) predicted unoriented angles in radians. Cos of the angle is linear in n, so
    a few well-spread candidates determine it (3 unknowns) instead of an argmin over thousands.
    Returns (P, 3) float32 unit normals on candidate 0's side; degenerate systems fall back to
    the best-scored candidate.
    """
    return _core.solve_from_angles(_f32(candidates), _f32(angles), False)


def argmin_candidate(candidates: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The candidate with the smallest predicted angle (the published selection), (P, 3)."""
    return _core.solve_from_angles(_f32(candidates), _f32(angles), True)


def weighted_plane_normals(patches: np.ndarray, weights: np.ndarray, power: float = 1.0) -> np.ndarray:
    """Least-variance axis of each patch (P, m, 3) under per-point weights (P, m) >= 0 raised to
    ``power``: the normal of the weighted least-squares plane. Returned (P, 3) float32, unit, on
    the +z side (the patch frame's z faces the coarse normal)."""
    return _core.weighted_plane_normals(_f32(patches), _f32(weights), float(power))
