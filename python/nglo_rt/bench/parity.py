"""What NGL's ray-parity side check does: RMSE_O with and without it, per category.

The check's constants were chosen with this on the training split (``--split train``); on the
benchmark split it is a measurement, not a choice.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import _core
from ..ngl import DEFAULT_SETTINGS, ngl_normals
from . import datasets
from .metrics import cloud_metrics

CATEGORIES = ("no_noise", "noise_med", "noise_high", "density_gradient")


def run(*, split: str = "train", categories=CATEGORIES, n_points: int = 100_000,
        threads: int = 2) -> str:
    """Markdown table: mean RMSE_O (as predicted) without / with the check, per category."""
    without = dataclasses.replace(DEFAULT_SETTINGS, ray_parity=False)
    rows = {c: [] for c in categories}
    for shape in datasets.list_shapes(split=split):
        for cat in categories:
            cloud = datasets.load_cloud(shape, cat, n_points=n_points, split=split)
            before, _ = ngl_normals(cloud.points, num_threads=threads, settings=without)
            after, turned = _core.turn_inward_patches(cloud.points, before, num_threads=threads)
            scores = [cloud_metrics(n, cloud.normals, cloud.eval_idx)["rmse_o"]
                      for n in (before, after)]
            rows[cat].append((*scores, turned / len(cloud.points)))
    lines = ["| category | clouds | RMSE_O without | RMSE_O with | better / worse (> 0.05 deg) "
             "| turned, mean share |", "|---|---|---|---|---|---|"]
    for cat, v in rows.items():
        if not v:
            continue
        a = np.array(v)
        lines.append(f"| {cat} | {len(a)} | {a[:, 0].mean():.2f} | {a[:, 1].mean():.2f} | "
                     f"{int((a[:, 1] < a[:, 0] - 0.05).sum())} / {int((a[:, 1] > a[:, 0] + 0.05).sum())} "
                     f"| {100 * a[:, 2].mean():.1f} % |")
    lines += ["", f"{split} split, {n_points} points per cloud, {threads} threads; RMSE_O on each "
              "cloud's evaluation points."]
    return "\n".join(lines)
