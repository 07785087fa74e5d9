"""Train GVO-lite on patches of the training meshes (CPU, resumable, seeded).

    python -m export.gvo_train --out export/runs/gvo --steps 6000 --seed 0

Writes OUT/checkpoint.pt every --checkpoint-every steps (resumed automatically when present),
OUT/log.jsonl (loss and validation numbers), OUT/gvo.pt (final weights + shape) and
OUT/record.json (data, command, seed, steps, wall time, metrics). Validation uses held-out
training meshes and the runtime's own candidate sampler and selection (nglo_rt._core,
nglo_rt._select), so its numbers are what inference does on those patches.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from nglo_rt import _core
from nglo_rt._select import argmin_candidate, solve_from_angles, weighted_plane_normals
from nglo_rt.bench import datasets

from .gvo_data import PatchSet, cached_patch_set
from .gvo_model import GvoNet, GvoShape

VAL_SHAPES = ("camel_b", "wingnut", "human_man")  # held out from training, used for validation
# Inference settings, single-sourced in the C++ core (GvoOptions); validation uses the same.
INFER_K = _core.GVO_DEFAULTS["candidates"]
INFER_SPREAD = math.radians(_core.GVO_DEFAULTS["spread_deg"])
INFER_SCORE_POWER = _core.GVO_DEFAULTS["score_power"]
SCORE_POWERS = (1, 2, 4)
PLANE_WEIGHT = 2.0  # the plane's angle (radians) is what inference uses: weigh it above the rest


def unoriented_angle(v: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """arcsin |v x n| for unit v (..., 3) and n broadcastable, computed stably."""
    dot = (v * n).sum(-1).abs()
    cross = torch.linalg.vector_norm(torch.cross(v, n.expand_as(v), dim=-1), dim=-1)
    return torch.atan2(cross, dot)


def random_unit(shape, gen) -> torch.Tensor:
    v = torch.randn(*shape, 3, generator=gen)
    return v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-12)


def cone_around(axis: torch.Tensor, max_angle: torch.Tensor, gen) -> torch.Tensor:
    """Unit vectors at angle max_angle (B, K) from axis (B, 3) in random directions."""
    b, k = max_angle.shape
    r = random_unit((b, k), gen)
    axis = axis.unsqueeze(1).expand(b, k, 3)
    tangent = r - (r * axis).sum(-1, keepdim=True) * axis
    tangent = tangent / torch.linalg.vector_norm(tangent, dim=-1, keepdim=True).clamp_min(1e-12)
    t = max_angle.unsqueeze(-1)
    return torch.cos(t) * axis + torch.sin(t) * tangent


def augment(patch: torch.Tensor, features: torch.Tensor, normal: torch.Tensor, gen):
    """Random turn about the patch normal and a random half-turn about x (z -> -z), applied to
    the patch, the features' coordinates and the normal alike."""
    b = patch.shape[0]
    phi = torch.rand(b, generator=gen) * 2 * math.pi
    c, s = torch.cos(phi), torch.sin(phi)
    flip = torch.where(torch.rand(b, generator=gen) < 0.5, -1.0, 1.0)
    rot = torch.zeros(b, 3, 3)
    rot[:, 0, 0], rot[:, 0, 1] = c, -s
    rot[:, 1, 0], rot[:, 1, 1] = s * flip, c * flip
    rot[:, 2, 2] = flip
    rt = rot.transpose(1, 2)
    features = torch.cat([features[..., :3] @ rt, features[..., 3:]], dim=-1)
    return patch @ rt, features, (rot @ normal.unsqueeze(-1)).squeeze(-1)


def candidates_for(normal: torch.Tensor, k: int, gen) -> torch.Tensor:
    """A sixth uniform, the rest half in a 45-degree cap about z (inference centres its cap on a
    plane normal near z) and half close to the true normal (where the angle must be precise)."""
    b = normal.shape[0]
    k1 = k // 6
    k2 = (k - k1) // 2
    k3 = k - k1 - k2
    uniform = random_unit((b, k1), gen)
    z = torch.tensor([0.0, 0.0, 1.0]).expand(b, 3)
    cap = torch.acos(1 - torch.rand(b, k2, generator=gen) * (1 - math.cos(math.radians(45))))
    near = (torch.randn(b, k3, generator=gen) * math.radians(10)).abs()
    return torch.cat([uniform, cone_around(z, cap, gen), cone_around(normal, near, gen)], dim=1)


def inlier_target(patch: torch.Tensor, normal: torch.Tensor, core: int) -> torch.Tensor:
    """exp(-d^2 / rho): d = distance of each patch point to the true tangent plane. The plane has
    the true normal and passes through the mean of the level-0 core along it: the query point
    itself is noisy, and a plane through it would teach the scores to favour near points even
    where noise calls for the wide ring."""
    h = (patch * normal.unsqueeze(1)).sum(-1)
    d2 = (h - h[:, :core].mean(dim=1, keepdim=True)) ** 2
    rho = torch.clamp(0.3 * d2.mean(dim=1, keepdim=True), min=0.05**2)
    return torch.exp(-d2 / rho)


def plane_normal(patch: torch.Tensor, weights: torch.Tensor, iterations: int = 8) -> torch.Tensor:
    """Differentiable weighted-plane normal (least-variance axis) by inverse power iteration from
    z: the training twin of nglo_rt._select.weighted_plane_normals (same fixed point)."""
    w = weights / weights.sum(dim=1, keepdim=True)
    mean = (w.unsqueeze(-1) * patch).sum(dim=1, keepdim=True)
    x = patch - mean
    cov = torch.einsum("pk,pki,pkj->pij", w, x, x)
    eps = 1e-6 * cov.diagonal(dim1=1, dim2=2).sum(-1).clamp_min(1e-12)
    cov = cov + eps[:, None, None] * torch.eye(3)
    n = torch.zeros(patch.shape[0], 3, 1)
    n[:, 2] = 1.0
    for _ in range(iterations):
        n = torch.linalg.solve(cov, n)
        n = n / torch.linalg.vector_norm(n, dim=1, keepdim=True).clamp_min(1e-12)
    return n.squeeze(-1)


def rmse_deg(pred: np.ndarray, truth: np.ndarray) -> float:
    cos = np.abs(np.einsum("pi,pi->p", pred, truth)).clip(0, 1)
    return float(np.degrees(np.sqrt(np.mean(np.arccos(cos) ** 2))))


@torch.no_grad()
def validate(net: GvoNet, val: PatchSet, threads: int, limit: int = 6000) -> dict:
    """Unoriented RMSE (deg) on held-out patches of the runtime's steps: the patch's PCA (z),
    the score-weighted plane, and the candidate solve / argmin around that plane's normal."""
    net.eval()
    idx = np.linspace(0, len(val) - 1, min(limit, len(val))).astype(int)
    patches, truth = val.patches[idx], val.normals[idx]
    z = np.tile(np.array([0, 0, 1], np.float32), (len(idx), 1))
    code, scores = net.encode(torch.from_numpy(val.features[idx]))
    scores = scores.numpy()
    out = {"val_rmse_pca": rmse_deg(z, truth)}
    for power in SCORE_POWERS:
        out[f"val_rmse_wplane{power}"] = rmse_deg(weighted_plane_normals(patches, scores, power), truth)
    centre = weighted_plane_normals(patches, scores, INFER_SCORE_POWER)
    cand = _core.cap_candidates(centre, INFER_K, INFER_SPREAD, 0, threads)
    ang = net.head(code, torch.from_numpy(cand)).numpy()
    out["val_rmse_solve"] = rmse_deg(solve_from_angles(cand, ang), truth)
    out["val_rmse_argmin"] = rmse_deg(argmin_candidate(cand, ang), truth)
    true_ang = unoriented_angle(torch.from_numpy(cand), torch.from_numpy(truth).unsqueeze(1)).numpy()
    out["val_angle_mae_deg"] = float(np.degrees(np.abs(ang - true_ang).mean()))
    net.train()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="export/runs/gvo")
    ap.add_argument("--counts", type=int, nargs="+", default=list(GvoShape.counts))
    ap.add_argument("--factors", type=int, nargs="+", default=list(GvoShape.factors))
    ap.add_argument("--no-distance-weights", action="store_true")
    ap.add_argument("--no-inlier-score", action="store_true")
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--candidates", type=int, default=24, help="training candidates per patch")
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--per-cloud", type=int, default=1600,
                    help="patches per 100k-point training cloud (20k-point clouds give a fifth)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--checkpoint-every", type=int, default=250)
    ap.add_argument("--mesh-dir", default=None)
    ap.add_argument("--patch-cache", default=None, help="default: OUT/../patches_NEAR_FAR_REACH.npz")
    ap.add_argument("--finalize", action="store_true",
                    help="write gvo.pt and record.json from the last checkpoint without training on "
                         "(for a run stopped early; the record says how far it got)")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shape = GvoShape(counts=tuple(args.counts), factors=tuple(args.factors), distance_weights=not args.no_distance_weights,
                     inlier_score=not args.no_inlier_score)
    tag = "_".join(map(str, shape.counts)) + "-" + "_".join(map(str, shape.factors))
    cache = Path(args.patch_cache) if args.patch_cache else out.parent / f"patches_{tag}.npz"
    t_data = time.time()
    data = cached_patch_set(cache, counts=shape.counts, factors=shape.factors, per_cloud=args.per_cloud, seed=args.seed,
                            mesh_dir=args.mesh_dir, threads=args.threads)
    shape_of = np.array([n.split("/")[0] for n in data.names])  # names: shape/category/size
    is_val = np.isin(shape_of[data.cloud], VAL_SHAPES)
    train, val = data.subset(~is_val), data.subset(is_val)
    print(f"patches: {len(train)} train, {len(val)} val (held out: {', '.join(VAL_SHAPES)}), "
          f"{time.time() - t_data:.0f} s", flush=True)

    net = GvoNet(shape)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    gen = torch.Generator().manual_seed(args.seed)
    step, wall = 0, 0.0
    ckpt = out / "checkpoint.pt"
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        if state["args"] != {k: v for k, v in vars(args).items() if k not in ("checkpoint_every", "finalize")}:
            print("checkpoint was made with other arguments; starting over", flush=True)
        else:
            net.load_state_dict(state["model"])
            opt.load_state_dict(state["opt"])
            gen.set_state(state["gen"])
            step, wall = state["step"], state["wall"]
            print(f"resumed at step {step}", flush=True)
    run_args = {k: v for k, v in vars(args).items() if k not in ("checkpoint_every", "finalize")}
    sched = lambda s: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * s / args.steps))
    patches_t = torch.from_numpy(train.patches)
    features_t = torch.from_numpy(train.features)
    normals_t = torch.from_numpy(train.normals)
    log = open(out / "log.jsonl", "a")
    t0 = time.time() - wall
    running = []
    if args.finalize and step == 0:
        raise SystemExit("--finalize: no matching checkpoint in " + str(out))
    while step < args.steps and not args.finalize:
        for g in opt.param_groups:
            g["lr"] = args.lr * sched(step)
        pick = torch.randint(len(train), (args.batch,), generator=gen)
        patch, features, normal = augment(patches_t[pick], features_t[pick], normals_t[pick], gen)
        cand = candidates_for(normal, args.candidates, gen)
        pred, score = net(features, cand)
        target = unoriented_angle(cand, normal.unsqueeze(1))
        loss_angle = (pred - target).abs().mean()
        loss_score = ((score - inlier_target(patch, normal, shape.counts[0])) ** 2).mean()
        plane = plane_normal(patch, score**INFER_SCORE_POWER)
        loss_plane = unoriented_angle(plane, normal).mean()
        loss = 0.5 * loss_angle + loss_score + PLANE_WEIGHT * loss_plane
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        running.append((loss_angle.item(), loss_score.item(), loss_plane.item()))
        if step % args.checkpoint_every == 0 or step == args.steps:
            wall = time.time() - t0
            rec = {"step": step, "wall_s": round(wall, 1),
                   "angle_l1_deg": math.degrees(np.mean([r[0] for r in running])),
                   "score_mse": float(np.mean([r[1] for r in running])),
                   "plane_deg": math.degrees(np.mean([r[2] for r in running]))}
            running.clear()
            rec.update(validate(net, val, args.threads))
            print(json.dumps(rec), flush=True)
            log.write(json.dumps(rec) + "\n")
            log.flush()
            tmp = out / "checkpoint.tmp"
            torch.save({"model": net.state_dict(), "opt": opt.state_dict(), "gen": gen.get_state(),
                        "step": step, "wall": wall, "args": run_args}, tmp)
            tmp.replace(ckpt)
    final = validate(net, val, args.threads, limit=len(val))
    torch.save({"model": net.state_dict(), "shape": shape.to_dict()}, out / "gvo.pt")
    record = {
        "command": "python -m export.gvo_train " + " ".join(
            a for a in (sys.argv[1:] if argv is None else argv) if a != "--finalize"),
        "stopped_early": bool(args.finalize and step < args.steps),
        "args": run_args, "shape": shape.to_dict(), "seed": args.seed, "steps": step,
        "steps_planned": args.steps, "wall_s": round(wall if args.finalize else time.time() - t0, 1), "torch": torch.__version__,
        "machine": f"{platform.machine()}, {args.threads} threads",
        "data": {"train_clouds": sorted({train.names[c] for c in np.unique(train.cloud)}),
                 "val_shapes": list(VAL_SHAPES), "train_patches": len(train),
                 "val_patches": len(val), "categories": list(datasets.CATEGORIES),
                 "points_per_cloud": [100_000, 20_000]},
        "validation": final,
    }
    (out / "record.json").write_text(json.dumps(record, indent=1))
    print(json.dumps(final), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
