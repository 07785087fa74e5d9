"""Share of outward-facing NGL normals on every closed benchmark shape without noise."""

from __future__ import annotations

import numpy as np

from ..estimate import estimate
from . import datasets


def run(*, n_points: int = 100_000, threads: int = 2, threshold: float = 0.95) -> str:
    """Markdown table: per closed shape, the share of points whose normal has n . n_true > 0."""
    lines = ["| shape | outward |", "|---|---|"]
    passed = total = 0
    for shape in datasets.list_shapes():
        cloud = datasets.load_cloud(shape, "no_noise", n_points=n_points)
        if not cloud.closed:
            continue
        normals = estimate(cloud.points, refine=False, num_threads=threads)
        share = float(((normals * cloud.normals).sum(1) > 0).mean())
        lines.append(f"| {shape} | {100 * share:.1f} % |")
        total += 1
        passed += share > threshold
    lines += ["", f"{passed} of {total} closed shapes above {100 * threshold:.0f} % outward "
              f"({n_points} points, no noise, {threads} threads)."]
    return "\n".join(lines)
