"""Does GVO's per-point confidence rank errors? Share of large errors among the least confident."""

from __future__ import annotations

import numpy as np

from ..estimate import NormalEstimator
from .datasets import load_cloud
from .metrics import angular_errors

SHAPES = ("fertility", "fox", "box_union", "star_prism")
CATEGORIES = ("no_noise", "noise_med", "density_gradient")
FRACTIONS = (0.05, 0.1, 0.2, 0.3, 0.5)


def run(*, n_points: int = 100_000, threads: int = 2, large_deg: float = 30.0) -> str:
    est = NormalEstimator(num_threads=threads, refine=True)
    errors, confidence = [], []
    for shape in SHAPES:
        for category in CATEGORIES:
            cloud = load_cloud(shape, category, n_points=n_points)
            normals, conf = est.estimate(cloud.points, return_confidence=True)
            e = cloud.eval_idx
            errors.append(angular_errors(normals[e], cloud.normals[e], oriented=False))
            confidence.append(conf[e])
    err, conf = np.concatenate(errors), np.concatenate(confidence)
    order = np.argsort(conf, kind="stable")  # least confident first
    large = err[order] > large_deg
    total = max(int(large.sum()), 1)
    lines = [f"Confidence on {len(errors)} clouds ({', '.join(SHAPES)} x {', '.join(CATEGORIES)}), "
             f"{n_points} points, evaluation points only, refined normals; large error = "
             f"unoriented error > {large_deg:g} deg ({large.mean():.1%} of points).", "",
             "| least confident share of points | share of all large errors in it |", "|---|---|"]
    for f in FRACTIONS:
        k = int(round(f * len(err)))
        lines.append(f"| {f:.0%} | {large[:k].sum() / total:.1%} |")
    return "\n".join(lines)
