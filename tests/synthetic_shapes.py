"""Closed test shapes with exact outward normals, sampled uniformly by area."""

from __future__ import annotations

import numpy as np


def torus(n, rng, R=1.0, r=0.4):
    u, v = rng.uniform(0, 2 * np.pi, (2, 4 * n))
    keep = rng.uniform(0, 1 + r / R, 4 * n) < 1 + (r / R) * np.cos(v)  # uniform by area
    u, v = u[keep][:n], v[keep][:n]
    ring = np.stack([np.cos(u), np.sin(u), np.zeros_like(u)], 1)
    normal = np.cos(v)[:, None] * ring + np.sin(v)[:, None] * np.array([0, 0, 1.0])
    return R * ring + r * normal, normal


def box(n, rng, half=(1.0, 0.6, 0.3)):
    half = np.asarray(half)
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]] * 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    axis, sign = face % 3, np.where(face < 3, 1.0, -1.0)
    p = rng.uniform(-1, 1, (n, 3)) * half
    p[np.arange(n), axis] = sign * half[axis]
    normal = np.zeros((n, 3))
    normal[np.arange(n), axis] = sign
    return p, normal
