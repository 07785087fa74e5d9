"""Share of outward-facing normals (NGL, and NGL + GVO) on every closed benchmark shape without noise."""

from __future__ import annotations

import numpy as np

from ..estimate import estimate
from . import datasets


def run(*, n_points: int = 100_000, threads: int = 2, threshold: float = 0.95) -> str:
    """Markdown table: per closed shape, the share of points whose normal has n . n_true > 0, for
    NGL alone and for the default pipeline (GVO keeps NGL's side, but turns normals near the
    tangent plane)."""
    lines = ["| shape | NGL outward | NGL + GVO outward |", "|---|---|---|"]
    passed, total = np.zeros(2, int), 0
    for shape in datasets.list_shapes():
        cloud = datasets.load_cloud(shape, "no_noise", n_points=n_points)
        if not cloud.closed:
            continue
        shares = [float(((estimate(cloud.points, refine=r, num_threads=threads) * cloud.normals)
                          .sum(1) > 0).mean()) for r in (False, True)]
        lines.append(f"| {shape} | " + " | ".join(f"{100 * x:.1f} %" for x in shares) + " |")
        total += 1
        passed += [x > threshold for x in shares]
    lines += ["", f"Above {100 * threshold:.0f} % outward: NGL {passed[0]} of {total}, NGL + GVO "
              f"{passed[1]} of {total} closed shapes ({n_points} points, no noise, {threads} threads)."]
    return "\n".join(lines)
