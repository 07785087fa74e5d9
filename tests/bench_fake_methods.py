"""Test-only benchmark methods for tests/test_bench_runner.py.

Loaded by the benchmark's worker processes as ``<this file>.py:<function>``
targets (see :mod:`nglo_rt.bench.methods`); every function has the method
signature ``f(points, threads) -> (N,3) normals``.
"""

import os
import time

import numpy as np

_calls = {"n": 0}


def hang_on_flat(points, threads):
    """Never returns on flat clouds (like Open3D's MST on some planar shapes);
    +z normals on the others."""
    extent = points.max(axis=0) - points.min(axis=0)
    if extent.min() < 0.5 * extent.max():
        while True:
            time.sleep(60)
    out = np.zeros((len(points), 3))
    out[:, 2] = 1.0
    return out


def boom(points, threads):
    raise RuntimeError("deliberate failure")


def crash(points, threads):
    """Kills its own worker process without a word."""
    os._exit(3)


def not_implemented(points, threads):
    raise NotImplementedError("deliberately unavailable")


def fail_first(points, threads):
    """Raises on the worker's first call, then returns +z normals."""
    _calls["n"] += 1
    if _calls["n"] == 1:
        raise ValueError("first call fails")
    out = np.zeros((len(points), 3))
    out[:, 2] = 1.0
    return out


def wrong_shape(points, threads):
    return np.ones((len(points), 2))
