"""NGL ablation: the fit's settings varied one at a time on a few clouds, as a Markdown table."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np

from ..ngl import DEFAULT_SETTINGS, NglSettings, ngl_normals
from . import datasets, metrics

SHAPES = ("fertility", "fox", "box_union", "star_prism")
CATEGORIES = ("no_noise", "noise_med", "density_stripe")

# Each variant: a label and the changes from the defaults (see NglSettings).
VARIANTS: tuple[tuple[str, dict], ...] = (
    ("defaults", {}),
    ("raw gradient as the normal", {"gradient_axis": True}),
    ("600 steps x 2048", {"steps": 600, "batch": 2048}),
    ("2400 steps x 512", {"steps": 2400, "batch": 512}),
    ("300 steps x 1024", {"steps": 300}),
    ("width 32", {"width": 32}),
    ("depth 4", {"depth": 4}),
    ("k_target 64 (paper)", {"k_target": 64}),
    ("k_sigma 25", {"k_sigma": 25}),
    ("init radius 0.1", {"init_radius": 0.1}),
)


def run(
    *,
    shapes: Sequence[str] = SHAPES,
    categories: Sequence[str] = CATEGORIES,
    variants: Sequence[str] | None = None,
    n_points: int = 100_000,
    threads: int = 2,
    seed: int = 0,
) -> str:
    """Fit every variant on every cloud; return the table (means over the clouds)."""
    clouds = [datasets.load_cloud(s, c, n_points=n_points) for s in shapes for c in categories]
    rows = []
    for label, changes in VARIANTS:
        if variants is not None and label not in variants:
            continue
        settings: NglSettings = dataclasses.replace(DEFAULT_SETTINGS, **changes)
        o, u, t = [], [], []
        for cloud in clouds:
            t0 = time.perf_counter()
            normals, _ = ngl_normals(cloud.points, settings=settings, num_threads=threads, seed=seed)
            t.append(time.perf_counter() - t0)
            m = metrics.cloud_metrics(normals, cloud.normals, cloud.eval_idx)
            o.append(m["rmse_o"])
            u.append(m["rmse_u"])
        rows.append((label, np.mean(o), np.mean(u), np.mean(t), o))
    names = [c.name for c in clouds]
    lines = [
        f"NGL ablation on {len(clouds)} clouds ({', '.join(shapes)} x {', '.join(categories)}), "
        f"{n_points} points, {threads} threads, seed {seed}. Defaults: {DEFAULT_SETTINGS}.",
        "",
        "| variant | RMSE_O (no flip) | RMSE_U | s per cloud | RMSE_O per cloud |",
        "|---|---|---|---|---|",
    ]
    for label, o, u, t, per in rows:
        lines.append(f"| {label} | {o:.2f} | {u:.2f} | {t:.2f} | {' '.join(f'{x:.0f}' for x in per)} |")
    lines += ["", "Clouds, in order: " + ", ".join(names)]
    return "\n".join(lines)
