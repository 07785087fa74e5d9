"""Input validation shared by the public functions: clear errors before anything reaches C++."""

from __future__ import annotations

import operator
from typing import Any

import numpy as np


def as_points(array: Any, name: str = "points") -> np.ndarray:
    """Return ``array`` as a C-contiguous float64 ``(N, 3)`` array with N >= 1, all finite.

    Raises ``ValueError`` naming what was wrong (shape, dtype, emptiness, non-finite values).
    """
    try:
        a = np.asarray(array)
    except (ValueError, TypeError) as exc:  # ragged nested sequences and the like
        raise ValueError(f"{name} must be an (N, 3) array of real numbers: {exc}") from None
    if a.dtype.kind not in "iuf":
        raise ValueError(
            f"{name} must hold real numbers (integer or floating dtype), got dtype {a.dtype}"
        )
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got shape {a.shape}")
    if a.shape[0] == 0:
        raise ValueError(f"{name} is empty: shape {a.shape}; at least one point is needed")
    a = np.ascontiguousarray(a, dtype=np.float64)  # a float64 memory map stays one (no copy)
    count, first = nonfinite_rows(a)
    if count:
        raise ValueError(
            f"{name} contains non-finite values (NaN or inf) in {count} row(s), "
            f"first at row {first}"
        )
    return a


CHECK_ROWS = 1 << 20  # rows checked at a time: the check's temporaries stay a few MB


def nonfinite_rows(a: np.ndarray) -> tuple[int, int]:
    """``(rows holding a NaN or inf, the first of them or -1)`` of an ``(N, k)`` array, a block
    of rows at a time (so that a memory-mapped cloud is never copied whole)."""
    count, first = 0, -1
    for lo in range(0, a.shape[0], CHECK_ROWS):
        bad = np.flatnonzero(~np.isfinite(a[lo:lo + CHECK_ROWS]).all(axis=1))
        if bad.size and first < 0:
            first = lo + int(bad[0])
        count += int(bad.size)
    return count, first


def as_count(value: Any, name: str, *, low: int, high: int | None = None) -> int:
    """Return ``value`` as a Python int in ``[low, high]`` or raise a named error."""
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    try:
        v = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}") from None
    if v < low or (high is not None and v > high):
        bounds = f"[{low}, {high}]" if high is not None else f">= {low}"
        raise ValueError(f"{name} must be {bounds}, got {v}")
    return v


def as_bool(value: Any, name: str) -> bool:
    """Return ``value`` if it is a bool (or numpy bool); anything else (``"no"``, 0) is refused."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise TypeError(f"{name} must be True or False, got {value!r}")


MAX_THREADS = 256  # the C++ core's nglo::kMaxThreads


def resolve_threads(num_threads: int | None) -> int:
    """``None`` means every CPU this process may use; otherwise an int in [1, 256]."""
    if num_threads is None:
        import os

        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # not on Linux
            return max(1, os.cpu_count() or 1)
    return as_count(num_threads, "num_threads", low=1, high=MAX_THREADS)


def as_tile_points(value: Any, default: int, low: int) -> int:
    """``tile_points``: ``None`` means ``default``; else 0 (never tile) or an int >= ``low``."""
    if value is None:
        return default
    v = as_count(value, "tile_points", low=0, high=2**63 - 1)
    if 0 < v < low:
        raise ValueError(f"tile_points must be 0 (never tile) or at least {low}, got {v}")
    return v
