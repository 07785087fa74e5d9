"""GVO's selection step compared: the score-weighted plane alone, the least-squares solve over a
few candidates' predicted angles, and the published argmin over many random candidates.

Each variant runs on the same patches (the 5000 evaluation points of each cloud, NGL's normals
as the side) with the shipped model; times are the selection's own cost per point, scaled to
100k points (the shared NGL + patch + encoder cost is reported separately).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .. import _core
from .._select import argmin_candidate, solve_from_angles, weighted_plane_normals
from ..gvo import GvoRefiner, load_card
from ..ngl import ngl_normals
from .datasets import load_cloud
from .metrics import angular_errors, rmse

SHAPES = ("fertility", "fox", "box_union", "star_prism")
CANDIDATES_PER_CALL = 1 << 17
CATEGORIES = ("no_noise", "noise_med", "density_gradient")
# (label, selection, candidates, cap half-angle in degrees)
VARIANTS = (
    ("NGL normal (no GVO)", "ngl", 0, 0.0),
    ("weighted plane (0 candidates)", "plane", 0, 0.0),
    ("solve, 8 candidates, 30 deg cap", "solve", 8, 30.0),
    ("solve, 16 candidates, 30 deg cap", "solve", 16, 30.0),
    ("solve, 32 candidates, 30 deg cap", "solve", 32, 30.0),
    ("argmin, 16 candidates, 30 deg cap", "argmin", 16, 30.0),
    ("argmin, 500 candidates, 30 deg cap", "argmin", 500, 30.0),
    ("argmin, 4000 candidates, 90 deg cap (published)", "argmin", 4000, 90.0),
)


def run(*, n_points: int = 100_000, threads: int = 2) -> str:
    card = load_card()
    refiner = GvoRefiner(num_threads=threads)
    per = {v[0]: ([], [], []) for v in VARIANTS}
    shared = []
    for shape in SHAPES:
        for category in CATEGORIES:
            cloud = load_cloud(shape, category, n_points=n_points)
            rows = cloud.eval_idx.astype(np.int64)
            coarse, _ = ngl_normals(cloud.points, num_threads=threads, seed=0)
            t0 = time.perf_counter()
            builder = _core.PatchBuilder(_core.KnnIndex(cloud.points), card["shape"]["counts"],
                                         card["shape"]["factors"])
            patches, features, frames = builder.build(rows, coarse, threads)
            code, scores = refiner.encode(features)
            plane = weighted_plane_normals(patches, scores, card["runtime"]["score_power"])
            shared.append((time.perf_counter() - t0) / len(rows))
            truth = cloud.normals[rows]
            for label, selection, k, spread in VARIANTS:
                t0 = time.perf_counter()
                if selection == "ngl":
                    world = coarse[rows]
                else:
                    local = plane
                    if selection != "plane":
                        pick = solve_from_angles if selection == "solve" else argmin_candidate
                        step = max(1, CANDIDATES_PER_CALL // k)  # bounds onnxruntime's memory
                        local = np.concatenate([
                            pick(cand, refiner.angles(code[b:b + step], cand))
                            for b in range(0, len(rows), step)
                            for cand in [_core.cap_candidates(plane[b:b + step], k,
                                                              math.radians(spread), b, threads)]])
                    world = np.einsum("pji,pj->pi", frames, local)
                    side = np.sign(np.einsum("pi,pi->p", world, coarse[rows]))
                    world = world * np.where(side == 0, 1.0, side)[:, None]
                seconds = (time.perf_counter() - t0) / len(rows)
                per[label][0].append(rmse(angular_errors(world, truth, oriented=False)))
                per[label][1].append(rmse(angular_errors(world, truth, oriented=True)))
                per[label][2].append(seconds)
    n_clouds = len(SHAPES) * len(CATEGORIES)
    lines = [f"GVO selection on {n_clouds} clouds ({', '.join(SHAPES)} x {', '.join(CATEGORIES)}), "
             f"{n_points} points, 5000 evaluation points each, {threads} threads. Shared cost "
             f"(patches + encoder + weighted plane): {np.mean(shared) * 1e5:.2f} s per 100k points.",
             "", "| selection | RMSE_U | RMSE_O | extra s per 100k points |", "|---|---|---|---|"]
    for label, *_ in VARIANTS:
        u, o, s = per[label]
        lines.append(f"| {label} | {np.mean(u):.2f} | {np.mean(o):.2f} | {np.mean(s) * 1e5:.2f} |")
    return "\n".join(lines)
