"""Train GVO on the training meshes (CPU, resumable, seeded).

    python -m export.gvo_train --out export/runs/gvo --steps 6000 --seed 0

Writes OUT/checkpoint.pt every --checkpoint-every steps (resumed automatically when present),
OUT/log.jsonl (loss and validation numbers), OUT/gvo.pt (final weights + shape) and
OUT/record.json (data, command, seed, steps, wall time, metrics). Validation uses held-out
training meshes and the runtime's own fits (nglo_rt._core.scale_fits) and blend
(nglo_rt._core.blend_axes), so its numbers are what inference does at those points.

Loss: 0.5 L1(predicted angle, true unoriented angle) per candidate (the angle head) + the
expected angle under the blend weights (teaches the weights to prefer good candidates) + the
blend's own angle (what inference returns).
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
from nglo_rt.bench import datasets

from .gvo_data import ScaleSet, cached_scale_set
from .gvo_model import GvoNet, GvoShape, blend

VAL_SHAPES = ("camel_b", "wingnut", "human_man")  # held out from training, used for validation


def unoriented_angle(v: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """arcsin |v x n| for unit v (..., 3) and n broadcastable, computed stably."""
    dot = (v * n).sum(-1).abs()
    cross = torch.linalg.vector_norm(torch.cross(v, n.expand_as(v), dim=-1), dim=-1)
    return torch.atan2(cross, dot)


def rmse_deg(err_rad: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean(np.square(err_rad)))))


@torch.no_grad()
def validate(net: GvoNet, val: ScaleSet, limit: int | None = 20000) -> dict:
    """Unoriented RMSE (deg) on held-out points per category: the runtime's blend, the argmin of
    the predicted angles, NGL's own normal, each fixed scale and the per-point oracle."""
    net.eval()
    idx = np.arange(len(val)) if limit is None else np.linspace(0, len(val) - 1, min(limit, len(val))).astype(int)
    sub = val.subset(idx)
    axes, feats, truth = sub.axes, sub.features, sub.normals
    err = sub.errors()
    angles, weights = net(torch.from_numpy(feats))
    blended = _core.blend_axes(axes, weights.numpy(), None)
    e_blend = np.arccos(np.clip(np.abs((blended * truth).sum(1)), 0, 1))
    rows = np.arange(len(idx))
    e_argmin = err[rows, angles.numpy().argmin(1)]
    e_ngl = sub.ngl_errors()
    cats = sub.category()
    out, per = {}, {}
    for c in datasets.CATEGORIES:
        m = cats == c
        if not m.any():
            continue
        per[c] = {"blend": rmse_deg(e_blend[m]), "argmin": rmse_deg(e_argmin[m]),
                  "ngl": rmse_deg(e_ngl[m]), "oracle": rmse_deg(err[m].min(1)),
                  "fixed": [round(rmse_deg(err[m, s]), 3) for s in range(err.shape[1])]}
    for key in ("blend", "argmin", "ngl", "oracle"):
        out[f"val_rmse_{key}"] = float(np.mean([p[key] for p in per.values()]))
    out["val_angle_mae_deg"] = float(np.degrees(np.abs(angles.numpy() - err).mean()))
    out["per_category"] = per
    net.train()
    return out


def fit(net: GvoNet, opt, gen, train: ScaleSet, *, steps: int, batch: int, lr: float,
        start: int = 0, wall: float = 0.0, every: int = 500, on_checkpoint=None,
        loss_weights: tuple = (0.5, 1.0, 1.0)) -> float:
    """Adam with a cosine schedule from step ``start`` to ``steps``; calls
    ``on_checkpoint(step, wall_s, mean losses in degrees)`` every ``every`` steps and at the end.
    Returns the wall time. ``loss_weights``: (angle L1, expected angle, blend angle)."""
    sched = lambda s: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * s / steps))
    axes_t, feats_t = torch.from_numpy(train.axes), torch.from_numpy(train.features)
    normals_t, err_t = torch.from_numpy(train.normals), torch.from_numpy(train.errors())
    t0 = time.time() - wall
    running = []
    for step in range(start, steps):
        for g in opt.param_groups:
            g["lr"] = lr * sched(step)
        pick = torch.randint(len(train), (batch,), generator=gen)
        angles, weights = net(feats_t[pick])
        err = err_t[pick]
        parts = ((angles - err).abs().mean(), (weights * err).sum(1).mean(),
                 unoriented_angle(blend(axes_t[pick], weights), normals_t[pick]).mean())
        loss = sum(w * x for w, x in zip(loss_weights, parts))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        running.append([x.item() for x in parts])
        if on_checkpoint and ((step + 1) % every == 0 or step + 1 == steps):
            on_checkpoint(step + 1, time.time() - t0, np.degrees(np.mean(running, axis=0)))
            running.clear()
    return time.time() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="export/runs/gvo")
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--per-cloud", type=int, default=1200,
                    help="points per 100k-point training cloud (20k-point clouds give a fifth)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--checkpoint-every", type=int, default=500)
    ap.add_argument("--mesh-dir", default=None)
    ap.add_argument("--data-cache", default=None, help="default: OUT/../examples.npz")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shape = GvoShape()
    if (list(shape.scales) != list(_core.GVO_DEFAULTS["scales"])
            or shape.candidates != _core.GVO_DEFAULTS["candidates"]
            or shape.features != _core.GVO_DEFAULTS["features"]):
        raise SystemExit(f"model shape {shape} differs from the core's {_core.GVO_DEFAULTS}")
    cache = Path(args.data_cache) if args.data_cache else out.parent / "examples.npz"
    t_data = time.time()
    data = cached_scale_set(cache, per_cloud=args.per_cloud, seed=args.seed, mesh_dir=args.mesh_dir,
                            threads=args.threads)
    shape_of = np.array([n.split("/")[0] for n in data.names])
    is_val = np.isin(shape_of[data.cloud], VAL_SHAPES)
    train, val = data.subset(~is_val), data.subset(is_val)
    print(f"examples: {len(train)} train, {len(val)} val (held out: {', '.join(VAL_SHAPES)}), "
          f"{time.time() - t_data:.0f} s", flush=True)

    flat = train.features.reshape(-1, train.features.shape[-1]).astype(np.float64)
    net = GvoNet(shape, mean=flat.mean(0), std=flat.std(0) + 1e-6)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    gen = torch.Generator().manual_seed(args.seed)
    run_args = {k: v for k, v in vars(args).items() if k != "checkpoint_every"}
    step, wall = 0, 0.0
    ckpt = out / "checkpoint.pt"
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        if state["args"] != run_args:
            print("checkpoint was made with other arguments; starting over", flush=True)
        else:
            net.load_state_dict(state["model"])
            opt.load_state_dict(state["opt"])
            gen.set_state(state["gen"])
            step, wall = state["step"], state["wall"]
            print(f"resumed at step {step}", flush=True)
    log = open(out / "log.jsonl", "a")

    def checkpoint(step: int, wall: float, losses: np.ndarray) -> None:
        rec = {"step": step, "wall_s": round(wall, 1), "angle_l1_deg": float(losses[0]),
               "choice_deg": float(losses[1]), "blend_deg": float(losses[2])}
        v = validate(net, val)
        rec.update({k: x for k, x in v.items() if k != "per_category"})
        print(json.dumps(rec), flush=True)
        log.write(json.dumps(rec) + "\n")
        log.flush()
        tmp = out / "checkpoint.tmp"
        torch.save({"model": net.state_dict(), "opt": opt.state_dict(), "gen": gen.get_state(),
                    "step": step, "wall": wall, "args": run_args}, tmp)
        tmp.replace(ckpt)

    wall = fit(net, opt, gen, train, steps=args.steps, batch=args.batch, lr=args.lr, start=step,
               wall=wall, every=args.checkpoint_every, on_checkpoint=checkpoint)
    final = validate(net, val, limit=None)
    torch.save({"model": net.state_dict(), "shape": shape.to_dict()}, out / "gvo.pt")
    record = {
        "command": "python -m export.gvo_train " + " ".join(sys.argv[1:] if argv is None else argv),
        "args": run_args, "shape": shape.to_dict(), "seed": args.seed, "steps": args.steps,
        "wall_s": round(wall, 1), "torch": torch.__version__,
        "machine": f"{platform.machine()}, {args.threads} threads",
        "data": {"train_clouds": sorted({train.names[c] for c in np.unique(train.cloud)}),
                 "val_shapes": list(VAL_SHAPES), "train_points": len(train),
                 "val_points": len(val), "categories": list(datasets.CATEGORIES),
                 "points_per_cloud": [100_000, 20_000]},
        "validation": final,
    }
    (out / "record.json").write_text(json.dumps(record, indent=1))
    print(json.dumps({k: x for k, x in final.items() if k != "per_category"}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
