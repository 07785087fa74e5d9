"""kNN wall time: nglo_rt.knn beside scipy's cKDTree and pykdtree, in one run (tree build included)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np

import nglo_rt

KS = (16, 64, 700)


def _clouds(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    # A surface-sampled cloud: a torus (R = 1, r = 0.35), uniform by area via rejection on the
    # tube angle, the case that matters for normal estimation (points on a 2-D manifold).
    u = rng.uniform(0, 2 * np.pi, 4 * n)
    v = rng.uniform(0, 2 * np.pi, 4 * n)
    keep = rng.uniform(0, 1.35, 4 * n) < 1 + 0.35 * np.cos(v)
    u, v = u[keep][:n], v[keep][:n]
    w = 1 + 0.35 * np.cos(v)
    torus = np.stack([w * np.cos(u), w * np.sin(u), 0.35 * np.sin(v)], 1)
    return {"uniform cube": rng.random((n, 3)), "torus surface": torus}


def _peers(threads: int) -> dict[str, Callable[[np.ndarray, int], object]]:
    methods: dict[str, Callable[[np.ndarray, int], object]] = {
        "nglo_rt.knn": lambda p, k: nglo_rt.knn(p, k, num_threads=threads),
    }
    try:
        from scipy.spatial import cKDTree

        methods[f"scipy cKDTree(workers={threads})"] = (
            lambda p, k: cKDTree(p).query(p, k, workers=threads)
        )
    except ImportError:
        pass
    try:
        from pykdtree.kdtree import KDTree  # threads from OMP_NUM_THREADS, set by run()

        methods["pykdtree"] = lambda p, k: KDTree(p).query(p, k)
    except ImportError:
        pass
    return methods


def _best_time(fn: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(*, n: int = 100_000, threads: int = 2, repeats: int = 3, seed: int = 0) -> str:
    """Time every method on each cloud and k; returns a Markdown table (seconds, ratio to ours)."""
    os.environ["OMP_NUM_THREADS"] = str(threads)  # pykdtree (OpenMP) reads it at first use
    methods = _peers(threads)
    ours = "nglo_rt.knn"
    rows = []
    for cloud_name, pts in _clouds(n, seed).items():
        for k in KS:
            times = {m: _best_time(lambda f=f: f(pts, k), repeats) for m, f in methods.items()}
            fastest_peer = min((t for m, t in times.items() if m != ours), default=float("nan"))
            rows.append((cloud_name, k, times, fastest_peer / times[ours]))
    names = list(methods)
    head = ["cloud", "k", *[f"{m} (s)" for m in names], "fastest peer / nglo_rt"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for cloud_name, k, times, ratio in rows:
        cells = [cloud_name, str(k), *[f"{times[m]:.3f}" for m in names], f"{ratio:.2f}x"]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        f"{n} points, {threads} threads, best of {repeats}; times include building the tree."
    )
    return "\n".join(lines)
