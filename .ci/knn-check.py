"""Checks builds of libnglo_rt through the C API: usage knn-check.py LIB [LIB ...].

Each library's kNN must equal brute force exactly (self first, then ascending distance, ties by
index) on random, tied (grid) and duplicated clouds, and all libraries must return the same
bits for kNN, PCA and NGL normals (e.g. builds against different nanoflann versions).
"""

from __future__ import annotations

import ctypes
import hashlib
import sys

import numpy as np

P = ctypes.c_void_p


def load(path: str) -> ctypes.CDLL:
    lib = ctypes.CDLL(path)
    lib.nglo_version.restype = ctypes.c_char_p
    lib.nglo_last_error.restype = ctypes.c_char_p
    lib.nglo_knn.argtypes = [P, ctypes.c_size_t, P, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_int, P, P]
    lib.nglo_pca_normals.argtypes = [P, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_int, P]
    lib.nglo_ngl_normals.argtypes = [P, ctypes.c_size_t, ctypes.c_uint64, ctypes.c_int, P]
    return lib


def call(lib, name, *args):
    status = getattr(lib, name)(*args)
    if status != 0:
        raise RuntimeError(f"{name}: status {status}: {lib.nglo_last_error().decode()}")


def knn(lib, pts: np.ndarray, k: int, threads: int = 2):
    n = len(pts)
    idx = np.empty((n, k), np.int64)
    dist = np.empty((n, k), np.float32)
    call(lib, "nglo_knn", pts.ctypes.data, n, None, n, k, threads, idx.ctypes.data, dist.ctypes.data)
    return idx, dist


def brute_force(pts: np.ndarray, k: int) -> np.ndarray:
    """Row i: i, then the others by (squared distance, index)."""
    n = len(pts)
    out = np.empty((n, k), np.int64)
    order = np.arange(n)
    for i in range(n):
        d2 = ((pts - pts[i]) ** 2).sum(axis=1)
        d2[i] = -1.0  # self first
        out[i] = np.lexsort((order, d2))[:k]
    return out


def clouds() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    g = np.arange(12, dtype=np.float64)
    grid = np.stack(np.meshgrid(g, g, g[:8], indexing="ij"), axis=-1).reshape(-1, 3)
    dup = np.repeat(rng.random((300, 3)), 4, axis=0)
    return {"random": rng.random((1500, 3)), "grid": grid, "duplicates": dup,
            "offset": rng.normal(size=(1000, 3)) * [3, 2, 0.01] + [6e6, -4e5, 120.0]}


def main(paths: list[str]) -> int:
    libs = [(p, load(p)) for p in paths]
    digests: dict[str, set[str]] = {}
    for name, pts in clouds().items():
        pts = np.ascontiguousarray(pts, dtype=np.float64)
        for k in (1, 8, 27, 64):
            ref = brute_force(pts, k)
            for path, lib in libs:
                idx, dist = knn(lib, pts, k)
                if not np.array_equal(idx, ref):
                    rows = np.flatnonzero((idx != ref).any(axis=1))
                    print(f"FAIL {path}: {name} k={k}: {len(rows)} rows differ from brute force "
                          f"(first: row {rows[0]})")
                    return 1
                h = hashlib.sha1(idx.tobytes() + dist.tobytes()).hexdigest()
                digests.setdefault(f"knn {name} k={k}", set()).add(h)
    rng = np.random.default_rng(2)
    sphere = rng.normal(size=(4000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    sphere = np.ascontiguousarray(sphere * [2.0, 1.0, 0.5] + rng.normal(scale=0.003, size=sphere.shape))
    for path, lib in libs:
        pca = np.empty((len(sphere), 3), np.float32)
        call(lib, "nglo_pca_normals", sphere.ctypes.data, len(sphere), 16, 2, pca.ctypes.data)
        ngl = np.empty((len(sphere), 3), np.float32)
        call(lib, "nglo_ngl_normals", sphere.ctypes.data, len(sphere), 3, 2, ngl.ctypes.data)
        if (np.einsum("ij,ij->i", ngl, sphere) > 0).mean() < 0.99:
            print(f"FAIL {path}: NGL normals on an ellipsoid do not face outward")
            return 1
        digests.setdefault("pca normals", set()).add(hashlib.sha1(pca.tobytes()).hexdigest())
        digests.setdefault("ngl normals", set()).add(hashlib.sha1(ngl.tobytes()).hexdigest())
    differ = [what for what, hs in digests.items() if len(hs) > 1]
    if differ:
        print("FAIL: the libraries disagree on " + ", ".join(differ))
        return 1
    versions = ", ".join(f"{lib.nglo_version().decode()} ({path})" for path, lib in libs)
    print(f"knn-check ok: {len(digests)} results exact and identical across {versions}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
