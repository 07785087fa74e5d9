"""``nglo-rt demo``: the main job on an embedded default shape, no input needed.

Samples a known shape (exact outward normals), estimates normals, writes a PLY with them and a
PNG (left: coloured by normal, right: by angular error), and prints the accuracy.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import _picture
from . import _shapes as shapes
from .estimate import NormalEstimator
from .fileio import PointCloud, write_cloud


def _errors_deg(pred: np.ndarray, truth: np.ndarray, *, oriented: bool) -> np.ndarray:
    cos = np.einsum("ij,ij->i", pred.astype(np.float64), truth)
    return np.degrees(np.arccos(np.clip(cos if oriented else np.abs(cos), -1.0, 1.0)))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="nglo-rt demo", description=__doc__.splitlines()[0])
    p.add_argument("--shape", default="donut", choices=sorted(shapes.PROCEDURAL_SHAPES),
                   help="embedded shape (default donut)")
    p.add_argument("--points", type=int, default=100_000)
    p.add_argument("--noise", type=float, default=0.0012,
                   help="Gaussian noise std as a fraction of the bounding-box diagonal (default 0.0012)")
    p.add_argument("--out", default="nglo_rt_demo", help="output prefix (default nglo_rt_demo)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                   help="refine NGL's normals with GVO (default; see docs/design.md)")
    args = p.parse_args(argv)

    rng = np.random.default_rng(0)
    points, truth = shapes.PROCEDURAL_SHAPES[args.shape].sample(args.points, rng)
    diagonal = float(np.linalg.norm(points.max(0) - points.min(0)))
    noisy = points + rng.normal(scale=args.noise * diagonal, size=points.shape)

    t0 = time.perf_counter()
    estimator = NormalEstimator(num_threads=args.threads, refine=args.refine)
    t1 = time.perf_counter()
    normals = estimator.estimate(noisy)
    t2 = time.perf_counter()

    err_o = _errors_deg(normals, truth, oriented=True)
    err_u = _errors_deg(normals, truth, oriented=False)
    out = Path(args.out)
    write_cloud(out.with_suffix(".ply"), PointCloud(
        noisy, {"nx": normals[:, 0], "ny": normals[:, 1], "nz": normals[:, 2],
                "error_deg": err_o.astype(np.float32)}))
    left = _picture.render(noisy, (normals + 1) / 2, normals=truth)
    right = _picture.render(noisy, _picture.error_colours(err_o), normals=truth)
    _picture.write_png(out.with_suffix(".png"), np.concatenate([left, right], axis=1))

    print(f"nglo-rt demo: {args.shape}, {len(noisy)} points, noise {args.noise:.2%} of the diagonal, "
          f"{estimator.num_threads} threads, {'NGL + GVO' if args.refine else 'NGL'}")
    print(f"  model load {t1 - t0:.2f} s, estimate {t2 - t1:.2f} s")
    print(f"  RMSE oriented {np.sqrt(np.mean(err_o**2)):.2f} deg, unoriented "
          f"{np.sqrt(np.mean(err_u**2)):.2f} deg, facing outward {np.mean(err_o < 90):.1%}")
    print(f"  wrote {out.with_suffix('.ply')} (x y z nx ny nz error_deg) and {out.with_suffix('.png')} "
          "(left: normal as colour, right: error, blue 0 to red 30+ deg)")
    return 0
