"""``nglo-rt bench scale``: time, peak memory and accuracy from 100k to millions of points, tiled
above ``tile_points``, and tiled against untiled on the same cloud; with ``--out-of-core N``,
``nglo-rt estimate`` on an N-point LAS file in memory against out of core (:mod:`.out_of_core`).

Every run is a fresh interpreter, so its peak resident memory (``ru_maxrss``) is that run's
alone; the cloud (a noisy procedural shape with exact normals) is generated in the child.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

_CHILD = r"""
import json, resource, sys, time
import numpy as np
from nglo_rt import NormalEstimator
from nglo_rt.bench.metrics import angular_errors, rmse
from nglo_rt.bench.shapes import PROCEDURAL_SHAPES
n, shape, threads, tile_points, seed, out = json.loads(sys.argv[1])
rng = np.random.default_rng(seed)
pts, truth = PROCEDURAL_SHAPES[shape].sample(n, rng)
pts = pts + rng.normal(scale=0.002, size=pts.shape)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
est = NormalEstimator(num_threads=threads, tile_points=tile_points)
t = time.perf_counter()
normals, info = est.estimate(pts, return_info=True)
t = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if out:
    np.save(out, normals)
print(json.dumps({
    "seconds": t, "peak_mb": peak / 1024, "before_mb": before / 1024,
    "arrays_mb": (pts.nbytes + normals.nbytes + truth.nbytes) / 2**20,
    "tiles": info.tiles, "largest_tile": info.largest_tile, "side": info.side,
    "rmse_u": rmse(angular_errors(normals, truth, oriented=False)),
    "rmse_o": rmse(angular_errors(normals, truth, oriented=True)),
    "outward": float(np.mean(np.einsum("ij,ij->i", normals, truth) > 0)),
}))
"""


def _child(n: int, shape: str, threads: int, tile_points: int, seed: int,
           out: str = "") -> dict:
    arg = json.dumps([n, shape, threads, tile_points, seed, out])
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, arg], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{n} points, tile_points={tile_points}: {proc.stderr.strip()}")
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    r["wall"] = time.perf_counter() - t
    return r


def run(*, sizes: list[int], compare: list[int], compare_tile_points: int, tile_points: int,
        shape: str = "donut", threads: int = 2, seed: int = 0, log=print) -> str:
    from ..estimate import DEFAULT_TILE_POINTS

    limit = DEFAULT_TILE_POINTS if tile_points is None else tile_points
    started = time.perf_counter()
    out = [f"Shape {shape} (noise 0.002 of its extent), {threads} threads, seed {seed}, "
           f"tile_points {limit}; one fresh process per run; peak = the process's maximum "
           "RSS (the cloud and its exact normals, 48 bytes a point, are in memory before the "
           "call; the output adds 12); errors in degrees over all points.", "",
           "| points | tiles | largest tile (with margin) | time (s) | s per 1M points | "
           "peak RSS (MB) | peak - RSS before the call (MB) | RMSE_U | RMSE_O | side |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for n in sizes:
        r = _child(n, shape, threads, limit, seed)
        log(f"  {n} points: {r['seconds']:.1f} s, peak {r['peak_mb']:.0f} MB, "
            f"{r['tiles']} tile(s)", file=sys.stderr)
        extra = r["peak_mb"] - r["before_mb"]
        out.append(f"| {n:,} | {r['tiles']} | {r['largest_tile']:,} | {r['seconds']:.1f} | "
                   f"{r['seconds'] / n * 1e6:.1f} | {r['peak_mb']:.0f} | {extra:.0f} | "
                   f"{r['rmse_u']:.2f} | {r['rmse_o']:.2f} | {r['side']} |")
    if compare:
        out += ["", f"Tiled (tile_points {compare_tile_points}) against untiled (tile_points 0) "
                "on the same cloud:", "",
                "| points | tiles | RMSE_U untiled / tiled | RMSE_O untiled / tiled | "
                "same side | time untiled / tiled (s) | peak RSS untiled / tiled (MB) |",
                "|---|---|---|---|---|---|---|"]
    for n in compare:
        with tempfile.TemporaryDirectory() as tmp:
            a_path, b_path = os.path.join(tmp, "whole.npy"), os.path.join(tmp, "tiled.npy")
            a = _child(n, shape, threads, 0, seed, a_path)
            b = _child(n, shape, threads, compare_tile_points, seed, b_path)
            same = float(np.mean(np.einsum("ij,ij->i", np.load(a_path), np.load(b_path)) > 0))
        log(f"  {n} points compared: same side {same:.4f}", file=sys.stderr)
        out.append(f"| {n:,} | {b['tiles']} | {a['rmse_u']:.2f} / {b['rmse_u']:.2f} | "
                   f"{a['rmse_o']:.2f} / {b['rmse_o']:.2f} | {100 * same:.2f} % | "
                   f"{a['seconds']:.1f} / {b['seconds']:.1f} | "
                   f"{a['peak_mb']:.0f} / {b['peak_mb']:.0f} |")
    out += ["", f"Bench wall time {time.perf_counter() - started:.0f} s."]
    return "\n".join(out)
