"""Held-out comparison of GVO's weighted plane with NGL's own normal direction, per category.

    python -m export.gvo_heldout --weights export/runs/gvo3/gvo.pt

On the validation meshes of export/gvo_train.py (never trained on), 600 random points per
cloud: unoriented RMSE of NGL's multi-scale PCA axis (its output direction), of GVO's
score-weighted plane, of the head choosing between the two, and of an oracle that picks the
better of the two per point (what a perfect chooser could reach).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from nglo_rt import _core
from nglo_rt._select import argmin_candidate, weighted_plane_normals
from nglo_rt.bench import datasets
from nglo_rt.ngl import NglSettings, ngl_normals

from .gvo_export import load_net
from .gvo_train import INFER_SCORE_POWER, VAL_SHAPES


def _errors(local: np.ndarray, frames: np.ndarray, truth: np.ndarray) -> np.ndarray:
    world = np.einsum("pji,pj->pi", frames, local)
    cos = np.abs(np.einsum("pi,pi->p", world, truth)).clip(0, 1)
    return np.degrees(np.arccos(cos))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default="export/runs/gvo3/gvo.pt")
    ap.add_argument("--points-per-cloud", type=int, default=600)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    net = load_net(args.weights)
    rng = np.random.default_rng(1)
    rows_out: dict[str, dict[str, list[float]]] = {}
    for shape in VAL_SHAPES:
        for category in datasets.CATEGORIES:
            cloud = datasets.load_cloud(shape, category, split="train", n_eval=0)
            rows = np.sort(rng.choice(cloud.n_points, args.points_per_cloud, replace=False)).astype(np.int64)
            # One Adam step: the output direction is NGL's multi-scale PCA axis whatever the fit.
            coarse, _ = ngl_normals(cloud.points, num_threads=args.threads, settings=NglSettings(steps=1))
            builder = _core.PatchBuilder(_core.KnnIndex(cloud.points), list(net.shape.counts),
                                         list(net.shape.factors))
            patches, features, frames = builder.build(rows, coarse, args.threads)
            with torch.no_grad():
                code, scores = net.encode(torch.from_numpy(features))
            plane = weighted_plane_normals(patches, scores.numpy(), INFER_SCORE_POWER)
            axis = np.einsum("pij,pj->pi", frames, coarse[rows]).astype(np.float32)
            pair = np.ascontiguousarray(np.stack([axis, plane], axis=1))
            with torch.no_grad():
                angles = net.head(code, torch.from_numpy(pair)).numpy()
            truth = cloud.normals[rows]
            e_axis, e_plane = _errors(axis, frames, truth), _errors(plane, frames, truth)
            e_choose = _errors(argmin_candidate(pair, angles), frames, truth)
            for name, e in (("NGL axis", e_axis), ("GVO weighted plane", e_plane),
                            ("head chooses between them", e_choose),
                            ("oracle: better of the two", np.minimum(e_axis, e_plane))):
                rows_out.setdefault(name, {}).setdefault(category, []).append(float(np.sqrt(np.mean(e**2))))
    cats = list(datasets.CATEGORIES)
    print(f"Held-out meshes {', '.join(VAL_SHAPES)}, {args.points_per_cloud} points per cloud, RMSE_U (deg)\n")
    print("| normal | " + " | ".join(cats) + " | avg |")
    print("|---" * (len(cats) + 2) + "|")
    for name, per in rows_out.items():
        means = [np.mean(per[c]) for c in cats]
        print(f"| {name} | " + " | ".join(f"{m:.2f}" for m in means) + f" | {np.mean(means):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
