"""``nglo-rt bench profile``: seconds per pipeline stage for a few cloud sizes (one process)."""

from __future__ import annotations

import statistics
import time

from ..estimate import NormalEstimator
from .latency import _cloud

# (EstimateInfo.seconds key, what it is)
STAGES = [
    ("index", "validation, scaling, kd-tree"),
    ("ngl_neighbours", "NGL: self-kNN pass (sigma, multi-scale PCA, parity rows)"),
    ("ngl_queries", "NGL: query pool and its kNN targets"),
    ("ngl_fit", "NGL: Adam steps"),
    ("ngl_field", "NGL: field gradient at the points"),
    ("ngl_side", "NGL: outward vote and ray-parity check"),
    ("gvo_fits", "GVO: multi-scale plane fits (512-NN)"),
    ("gvo_network", "GVO: network (onnxruntime) and blend"),
    ("side_rule", "side rule (open clouds: sheets, up, bulge, view)"),
]


def profile_table(*, sizes: list[int], threads: int, repeats: int) -> str:
    """A Markdown table: median seconds of each stage (rows) per cloud size (columns) on a warm
    estimator (NGL + GVO, noisy donut clouds), plus the total and the wall time of the call."""
    est = NormalEstimator(num_threads=threads)
    columns = []
    for n in sizes:
        runs = []
        for r in range(max(1, repeats) + 1):  # the first call warms up and is not counted
            pts = _cloud(n, r)
            t0 = time.perf_counter()
            _, info = est.estimate(pts, return_info=True)
            wall = time.perf_counter() - t0
            if r > 0 or repeats == 0:
                runs.append(dict(info.seconds, wall=wall))
        columns.append({k: statistics.median(run[k] for run in runs) for k in runs[0]})
    head = "| stage | " + " | ".join(f"{n:,} pts (s)" for n in sizes) + " |"
    lines = [f"Median of {max(1, repeats)} warm calls per size, {threads} threads, NGL + GVO "
             "(noisy donut clouds).", "", head, "|---|" + "---|" * len(sizes)]
    for key, label in STAGES + [("total", "total (C++)"), ("wall", "wall time of estimate()")]:
        cells = " | ".join(f"{c[key]:.3f}" for c in columns)
        lines.append(f"| {label} | {cells} |")
    if any(sum(c[key] for key, _ in STAGES) > 1.02 * c["total"] for c in columns):
        lines += ["", "Where the stages add up to more than the total, GVO ran on a thread of its "
                  "own beside NGL's fit (docs/design.md, \"Threads\"): its two rows are then "
                  "thread-seconds that overlap NGL's."]
    return "\n".join(lines)
