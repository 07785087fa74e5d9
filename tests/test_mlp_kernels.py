"""NGL's MLP kernel sets give fixed bits: the baseline set equals the plain one-sample-at-a-time
float32 loops exactly, and the AVX2 and AVX-512 sets (which fuse the same products) agree bit for
bit, on the whole fit too. Each kernel set is picked once per process (NGLO_RT_KERNELS), so each
runs in a child process."""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np
import pytest
from kernel_sets import run_capped

from nglo_rt import _core

SHAPES = [(64, 3), (24, 2), (20, 2), (7, 1)]  # multiples of 16, 8 and 4 lanes, and none

CHILD = r"""
import sys
import numpy as np
from nglo_rt import _core
from nglo_rt.ngl import NglSettings, ngl_normals

out = {}
for width, depth in [(64, 3), (24, 2), (20, 2), (7, 1)]:
    rng = np.random.default_rng(width + depth)
    p = _core.mlp_initial_parameters(width, depth, 0.3, 1)
    p = p + rng.normal(0, 0.05, p.shape).astype(np.float32)
    q = rng.uniform(-0.6, 0.6, (301, 3)).astype(np.float32)  # a partial chunk and lane group
    t = rng.normal(0, 0.05, (301, 3)).astype(np.float32)
    f, g = _core.mlp_eval(width, depth, p, q)
    loss, grad = _core.mlp_loss_and_gradient(width, depth, p, q, t)
    out[f"{width}x{depth}"] = np.concatenate([f.ravel(), g.ravel(), grad.ravel(),
                                              np.array([loss], np.float32)])
rng = np.random.default_rng(0)
d = rng.normal(size=(3000, 3))
pts = d / np.linalg.norm(d, axis=1, keepdims=True) * [1.0, 0.7, 0.5]
normals, report = ngl_normals(pts + rng.normal(0, 0.004, pts.shape), num_threads=2,
                              settings=NglSettings(steps=60, gradient_axis=True))
out["fit"] = np.concatenate([normals.ravel(), np.float32([report["last_loss"]])])
np.savez(sys.argv[1], **out)
"""


def _run(tmp_path: Path, kernels: str | None) -> dict:
    return run_capped(CHILD, tmp_path / f"{kernels}.npz", kernels)


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def _plain_eval(width: int, depth: int, p: np.ndarray, x: np.ndarray):
    """f and grad f one product and one add at a time in float32, in the C++ loops' order."""
    def split(layer):
        off = 0
        for ll in range(depth + 1):
            n_in, n_out = (3 if ll == 0 else width), (1 if ll == depth else width)
            w = p[off:off + n_out * n_in].reshape(n_out, n_in)
            b = p[off + n_out * n_in:off + n_out * n_in + n_out]
            off += n_out * n_in + n_out
            if ll == layer:
                return w, b
        raise AssertionError

    def matmul(a, bmat, bias=None):  # out[r, c] = bias[c] + sum_j a[r, j] * bmat[j, c], j in order
        acc = np.zeros((a.shape[0], bmat.shape[1]), np.float32)
        if bias is not None:
            acc += bias
        for j in range(a.shape[1]):
            acc = acc + a[:, j:j + 1] * bmat[j]
        return acc

    acts = [x]
    for ll in range(depth):
        w, b = split(ll)
        acts.append(np.maximum(matmul(acts[-1], w.T, b), np.float32(0)))
    w_out, b_out = split(depth)
    f = matmul(acts[-1], w_out.T, b_out)[:, 0]
    e = np.broadcast_to(w_out, acts[-1].shape)
    for ll in range(depth, 0, -1):
        s = np.where(acts[ll] > 0, e, np.float32(0))
        e = matmul(s, split(ll - 1)[0])
    return f, e


def test_baseline_kernels_are_the_plain_float32_loops(tmp_path):
    got = _run(tmp_path, "baseline")
    for width, depth in SHAPES:
        rng = np.random.default_rng(width + depth)
        p = _core.mlp_initial_parameters(width, depth, 0.3, 1)
        p = p + rng.normal(0, 0.05, p.shape).astype(np.float32)
        q = rng.uniform(-0.6, 0.6, (301, 3)).astype(np.float32)
        f, g = _plain_eval(width, depth, p, q)
        row = got[f"{width}x{depth}"]
        np.testing.assert_array_equal(row[:301], f)
        np.testing.assert_array_equal(row[301:301 + 903].reshape(301, 3), g)


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64")
                    or "avx512f" not in _cpu_flags(),
                    reason="needs an x86-64 CPU with AVX-512 (where two fused kernel sets run)")
def test_avx2_and_avx512_kernels_give_the_same_bits(tmp_path):
    avx2, best = _run(tmp_path, "avx2"), _run(tmp_path, None)
    for key in best:
        assert np.array_equal(avx2[key].view(np.uint32), best[key].view(np.uint32)), key
