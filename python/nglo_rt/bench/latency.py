"""Latency and throughput of a warm NormalEstimator, and peak memory of one large cloud."""

from __future__ import annotations

import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from ..estimate import NormalEstimator
from .shapes import PROCEDURAL_SHAPES


def _cloud(n: int, seed: int, shape: str = "donut") -> np.ndarray:
    rng = np.random.default_rng(seed)
    points, _ = PROCEDURAL_SHAPES[shape].sample(n, rng)
    return points + rng.normal(scale=0.002, size=points.shape)


def latency_table(*, n_points: int, threads: int, repeats: int, batch: int) -> str:
    rows = []
    for refine in (True, False):
        t0 = time.perf_counter()
        est = NormalEstimator(num_threads=threads, refine=refine)
        load = time.perf_counter() - t0
        clouds = [_cloud(n_points, s) for s in range(max(repeats, batch))]
        t0 = time.perf_counter()
        est.estimate(clouds[0])  # first call: warms caches and onnxruntime's arenas
        first = time.perf_counter() - t0
        times = []
        for c in clouds[:repeats]:
            t0 = time.perf_counter()
            est.estimate(c)
            times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        est.estimate_many(clouds[:batch])
        many = time.perf_counter() - t0
        rows.append((("NGL + GVO" if refine else "NGL only"), load, first, statistics.median(times),
                     min(times), batch / many))
    out = [f"{n_points} points per cloud, {threads} threads; warm = median of {repeats} calls "
           f"on a reused NormalEstimator; throughput = estimate_many over {batch} clouds", "",
           "| pipeline | model load (s) | first call (s) | warm call, median (s) | warm, best (s) | clouds/s |",
           "|---|---|---|---|---|---|"]
    for name, load, first, med, best, rate in rows:
        out.append(f"| {name} | {load:.3f} | {first:.3f} | {med:.3f} | {best:.3f} | {rate:.2f} |")
    return "\n".join(out)


def _peak_child(n_points: int, threads: int) -> dict:
    """Runs one estimate in a fresh interpreter and reports its peak resident memory."""
    code = (
        "import json, resource, time, numpy as np\n"
        "from nglo_rt.bench.latency import _cloud\n"
        "from nglo_rt import NormalEstimator\n"
        f"pts = _cloud({n_points}, 0)\n"
        "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        f"est = NormalEstimator(num_threads={threads})\n"
        "t = time.perf_counter(); n = est.estimate(pts); t = time.perf_counter() - t\n"
        "peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "print(json.dumps({'seconds': t, 'peak_mb': peak / 1024, 'input_mb': pts.nbytes / 2**20,"
        " 'before_mb': base / 1024}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def memory_table(*, sizes: list[int], threads: int) -> str:
    out = ["| points | estimate (s) | peak RSS (MB) | RSS before estimate (MB) | input array (MB) |",
           "|---|---|---|---|---|"]
    for n in sizes:
        r = _peak_child(n, threads)
        out.append(f"| {n} | {r['seconds']:.1f} | {r['peak_mb']:.0f} | {r['before_mb']:.0f} | {r['input_mb']:.0f} |")
    return "\n".join(out)
