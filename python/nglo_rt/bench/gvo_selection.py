"""GVO's selection compared: NGL's own normal (its multi-scale PCA rule, no network), the argmin
of the network's predicted angles, and its blend (the runtime's), with each stage's cost.

GVO's candidates are every point's weighted plane fits at 16 ... 512 neighbours, plain and guided
by NGL's normals (``_core.scale_fits``);
metrics are on the 5000 evaluation points of each cloud, NGL's normals giving the side. Times
are per 100k points, for the whole cloud (the runtime refines every point).
"""

from __future__ import annotations

import time

import numpy as np

from .. import _core
from ..gvo import GvoRefiner
from ..ngl import ngl_normals
from .datasets import load_cloud
from .metrics import angular_errors, rmse

SHAPES = ("fertility", "fox", "box_union", "star_prism")
CATEGORIES = ("no_noise", "noise_med", "density_gradient")
def run(*, n_points: int = 100_000, threads: int = 2) -> str:
    refiner = GvoRefiner(num_threads=threads)
    labels = ("NGL normal (multi-scale PCA rule, no network)", "GVO, argmin of predicted angles",
              "GVO, blend (runtime)")
    per = {k: ([], []) for k in labels}
    t_fit, t_net, t_blend = [], [], []
    for shape in SHAPES:
        for category in CATEGORIES:
            cloud = load_cloud(shape, category, n_points=n_points)
            coarse, _ = ngl_normals(cloud.points, num_threads=threads, seed=0)
            index = _core.KnnIndex(cloud.points)
            scale = 1e5 / cloud.n_points
            t0 = time.perf_counter()
            axes, features = _core.scale_fits(index, None, coarse, threads)
            t1 = time.perf_counter()
            angles, weights = refiner.score(features)
            t2 = time.perf_counter()
            blended = _core.blend_axes(axes, weights, coarse)
            t3 = time.perf_counter()
            t_fit.append((t1 - t0) * scale)
            t_net.append((t2 - t1) * scale)
            t_blend.append((t3 - t2) * scale)
            rows = cloud.eval_idx
            r = np.arange(len(rows))
            picks = {labels[0]: coarse[rows],
                     labels[1]: axes[rows][r, angles[rows].argmin(1)],
                     labels[2]: blended[rows]}
            truth = cloud.normals[rows]
            for label, n in picks.items():
                side = np.sign(np.einsum("pi,pi->p", n, coarse[rows]))
                n = n * np.where(side == 0, 1.0, side)[:, None]
                per[label][0].append(rmse(angular_errors(n, truth, oriented=False)))
                per[label][1].append(rmse(angular_errors(n, truth, oriented=True)))
    n_clouds = len(SHAPES) * len(CATEGORIES)
    lines = [f"GVO selection on {n_clouds} clouds ({', '.join(SHAPES)} x {', '.join(CATEGORIES)}), "
             f"{n_points} points, 5000 evaluation points each, {threads} threads. Cost per 100k "
             f"points: plane fits (6 scales x plain + guided) {np.mean(t_fit):.2f} s, "
             f"network {np.mean(t_net):.2f} s, "
             f"blend {np.mean(t_blend):.3f} s.",
             "", "| selection | candidates | RMSE_U | RMSE_O |", "|---|---|---|---|"]
    for label, k in zip(labels, (4, _core.GVO_DEFAULTS["candidates"], _core.GVO_DEFAULTS["candidates"])):
        u, o = per[label]
        lines.append(f"| {label} | {k} | {np.mean(u):.2f} | {np.mean(o):.2f} |")
    return "\n".join(lines)
