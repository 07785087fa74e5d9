"""Turning predicted candidate angles into a normal (shared by inference and training checks)."""

from __future__ import annotations

import numpy as np


def solve_from_angles(candidates: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Least-squares unit normal n with v_j . n ~ cos(angle_j) for each patch.

    candidates: (P, K, 3) unit vectors in a cap around the expected normal (so v_j . n > 0);
    angles: (P, K) predicted unoriented angles in radians. Cos of the angle is linear in n, so
    a few well-spread candidates determine it (3 unknowns) instead of an argmin over thousands.
    Returns (P, 3) float32 unit normals on the cap's side; falls back to the best-scored
    candidate where the system is degenerate.
    """
    v = candidates.astype(np.float64)
    c = np.cos(np.clip(angles.astype(np.float64), 0.0, np.pi / 2))
    a = np.einsum("pki,pkj->pij", v, v)
    b = np.einsum("pki,pk->pi", v, c)
    a += 1e-6 * np.eye(3)  # a tiny ridge keeps a near-degenerate cap solvable
    n = np.linalg.solve(a, b[..., None])[..., 0]
    length = np.linalg.norm(n, axis=1)
    best = argmin_candidate(candidates, angles).astype(np.float64)
    bad = ~(length > 1e-3) | ~np.isfinite(length)
    n[bad] = best[bad]
    length[bad] = 1.0
    n /= length[:, None]
    # Keep the cap's side (the solve is unoriented only through noise in the angles).
    flip = np.einsum("pi,pi->p", n, v[:, 0]) < 0
    n[flip] = -n[flip]
    return n.astype(np.float32)


def argmin_candidate(candidates: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The candidate with the smallest predicted angle (the published selection), (P, 3)."""
    j = np.argmin(angles, axis=1)
    return candidates[np.arange(len(candidates)), j].astype(np.float32)
