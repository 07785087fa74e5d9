"""Train GVO on the training meshes (CPU, resumable, seeded).

    python -m export.gvo_train --out export/runs/gvo --steps 6000 --seed 0 --scan-weight 6 --torch-threads 1

The examples include virtual scans of the training meshes and procedural aerial scans
(export/gvo_data.py, ``--scans``, the default; ``--no-scans``: without them) and smooth noisy
ellipsoids (``--smooth``, the default, cached beside the others in ``<data cache>_smooth.npz``;
``--no-smooth``: without them). Writes OUT/checkpoint.pt every --checkpoint-every steps (resumed automatically when present),
OUT/log.jsonl (loss and validation numbers), OUT/gvo.pt (final weights + shape) and
OUT/record.json (data, command, seed, steps, wall time, metrics). Validation uses held-out
training meshes (their closed clouds and their scans) and held-out terrains, and the runtime's
own fits (nglo_rt._core.scale_fits) and blend (nglo_rt._core.blend_axes), so its numbers are
what inference does at those points: ``val_rmse_*`` the mean over the six closed categories
(the held-out meshes' closed clouds), ``scan_val_rmse_*`` the mean over the scan categories.

Loss: 0.5 L1(predicted angle, true unoriented angle) per candidate (the angle head) + the
expected angle under the blend weights (teaches the weights to prefer good candidates) + the
blend's own angle (what inference returns); ``--loss rms`` takes the root mean square of the
last two instead (a batch's RMSE, the benchmark's measure). ``--hidden`` and ``--head`` set the
network's widths.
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

from . import gvo_data
from .gvo_data import SCAN_CATEGORIES, ScaleSet, cached_scale_set
from .gvo_model import GvoNet, GvoShape, blend

VAL_SHAPES = ("camel_b", "wingnut", "human_man")  # held out from training, used for validation
VAL_TERRAINS = ("terrain2", "city2")  # procedural aerial scans held out the same way
HELD_OUT = VAL_SHAPES + VAL_TERRAINS


def split_held_out(data: ScaleSet) -> tuple[ScaleSet, ScaleSet]:
    """(training examples, held-out examples: every cloud of the HELD_OUT shapes)."""
    shape_of = np.array([n.split("/")[0] for n in data.names])
    is_val = np.isin(shape_of[data.cloud], HELD_OUT)
    return data.subset(~is_val), data.subset(is_val)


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
    the predicted angles, NGL's own normal, each fixed scale and the per-point oracle.
    ``val_rmse_*``: mean over the closed categories; ``scan_val_rmse_*``: over the scan
    categories (when there are scan points). ``limit``: at most that many points of each
    (evenly spaced)."""
    net.eval()
    cats_all = val.category()
    out, per = {}, {}
    for prefix, group in (("val", datasets.CATEGORIES), ("scan_val", SCAN_CATEGORIES)):
        where = np.flatnonzero(np.isin(cats_all, group))
        if not len(where):
            continue
        if limit is not None and len(where) > limit:
            where = where[np.linspace(0, len(where) - 1, limit).astype(int)]
        sub = val.subset(where)
        axes, feats, truth = sub.axes, sub.features, sub.normals
        err = sub.errors()
        angles, weights = net(torch.from_numpy(feats))
        blended = _core.blend_axes(axes, weights.numpy(), None)
        e_blend = np.arccos(np.clip(np.abs((blended * truth).sum(1)), 0, 1))
        rows = np.arange(len(sub))
        e_argmin = err[rows, angles.numpy().argmin(1)]
        e_ngl = sub.ngl_errors()
        cats = sub.category()
        group_per = {}
        for c in group:
            m = cats == c
            if not m.any():
                continue
            group_per[c] = {"blend": rmse_deg(e_blend[m]), "argmin": rmse_deg(e_argmin[m]),
                            "ngl": rmse_deg(e_ngl[m]), "oracle": rmse_deg(err[m].min(1)),
                            "fixed": [round(rmse_deg(err[m, s]), 3) for s in range(err.shape[1])]}
        for key in ("blend", "argmin", "ngl", "oracle"):
            out[f"{prefix}_rmse_{key}"] = float(np.mean([p[key] for p in group_per.values()]))
        out[f"{prefix}_angle_mae_deg"] = float(np.degrees(np.abs(angles.numpy() - err).mean()))
        per.update(group_per)
    out["per_category"] = per
    net.train()
    return out


def fit(net: GvoNet, opt, gen, train: ScaleSet, *, steps: int, batch: int, lr: float,
        start: int = 0, wall: float = 0.0, every: int = 500, on_checkpoint=None,
        loss_weights: tuple = (0.5, 1.0, 1.0), sample_weights: np.ndarray | None = None,
        loss: str = "mean") -> float:
    """Adam with a cosine schedule from step ``start`` to ``steps``; calls
    ``on_checkpoint(step, wall_s, mean losses in degrees)`` every ``every`` steps and at the end.
    Returns the wall time. ``loss_weights``: (angle L1, expected angle, blend angle);
    ``sample_weights``: (P,) relative chance of each example in a batch (None: uniform);
    ``loss``: "mean" (the choice and blend terms are mean angles) or "rms" (root mean squares,
    the benchmark's RMSE: large errors weigh more)."""
    sched = lambda s: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * s / steps))
    axes_t, feats_t = torch.from_numpy(train.axes), torch.from_numpy(train.features)
    normals_t, err_t = torch.from_numpy(train.normals), torch.from_numpy(train.errors())
    draw = None if sample_weights is None else torch.as_tensor(sample_weights, dtype=torch.float64)
    t0 = time.time() - wall
    running = []
    for step in range(start, steps):
        for g in opt.param_groups:
            g["lr"] = lr * sched(step)
        if draw is None:
            pick = torch.randint(len(train), (batch,), generator=gen)
        else:
            pick = torch.multinomial(draw, batch, replacement=True, generator=gen)
        angles, weights = net(feats_t[pick])
        err = err_t[pick]
        blended = unoriented_angle(blend(axes_t[pick], weights), normals_t[pick])
        if loss == "rms":
            parts = ((angles - err).abs().mean(), (weights * err.square()).sum(1).mean().sqrt(),
                     blended.square().mean().sqrt())
        else:
            parts = ((angles - err).abs().mean(), (weights * err).sum(1).mean(), blended.mean())
        total = sum(w * x for w, x in zip(loss_weights, parts))
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        running.append([x.item() for x in parts])
        if on_checkpoint and ((step + 1) % every == 0 or step + 1 == steps):
            on_checkpoint(step + 1, time.time() - t0, np.degrees(np.mean(running, axis=0)))
            running.clear()
    return time.time() - t0


def scan_record(scans: bool, train: ScaleSet, val: ScaleSet) -> dict | None:
    """What the scan examples were (None without them): settings and counts."""
    if not scans:
        return None
    in_train = np.isin(train.category(), SCAN_CATEGORIES)
    in_val = np.isin(val.category(), SCAN_CATEGORIES)
    g = gvo_data
    return {"version": g.SCANS_VERSION, "scanner": "nglo_rt.bench.virtual_scans (Open3D ray casting)",
            "meshes": "split train (never bench)", "single_views": [list(v) for v in g.SINGLE_VIEWS],
            "single_points": g.SINGLE_POINTS, "merged_views": g.MERGED_VIEWS,
            "merged_points": g.MERGED_POINTS, "merged_noise": g.MERGED_NOISE,
            "registration_rot_deg_trans": list(g.REGISTRATION), "noise_a_b": g.SCAN_NOISE,
            "sensor_distance_diagonals": list(g.SENSOR_DISTANCE), "fov_deg": g.FOV_DEG,
            "terrains_per_kind": g.TERRAINS, "aerial_noise_a_b_m": [list(a) for a in g.AERIAL_NOISE],
            "aerial_spacing_m": g.AERIAL_SPACING, "rows_per_point_vs_closed": g.SCAN_ROWS,
            "val_terrains": list(VAL_TERRAINS),
            "train_scan_clouds": int(len(np.unique(train.cloud[in_train]))),
            "train_scan_points": int(in_train.sum()),
            "val_scan_clouds": sorted({val.names[c] for c in np.unique(val.cloud[in_val])}),
            "val_scan_points": int(in_val.sum())}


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
    ap.add_argument("--torch-threads", type=int, default=None,
                    help="threads of the network training (default: --threads); the examples use "
                         "--threads (part of their cache key)")
    ap.add_argument("--checkpoint-every", type=int, default=500)
    ap.add_argument("--mesh-dir", default=None)
    ap.add_argument("--data-cache", default=None, help="default: OUT/../examples.npz")
    ap.add_argument("--scan-weight", type=float, default=1.0,
                    help="chance of a scan example in a batch relative to a closed-cloud example")
    ap.add_argument("--hidden", type=int, default=GvoShape.hidden, help="width of the first layer")
    ap.add_argument("--head", type=int, default=GvoShape.head, help="width of the second layer")
    ap.add_argument("--loss", choices=("mean", "rms"), default="mean",
                    help="choice and blend terms as mean angles or as root mean squares")
    ap.add_argument("--smooth", action=argparse.BooleanOptionalAction, default=True,
                    help="also train on smooth closed shapes (random noisy ellipsoids, "
                         "export/gvo_data.py smooth_clouds)")
    ap.add_argument("--scans", action=argparse.BooleanOptionalAction, default=True,
                    help="also train on virtual scans of the training meshes and procedural aerial "
                         "scans (default; --no-scans: closed clouds only)")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.torch_threads or args.threads)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shape = GvoShape(hidden=args.hidden, head=args.head)
    if (list(shape.scales) != list(_core.GVO_DEFAULTS["scales"])
            or list(shape.jets) != list(_core.GVO_DEFAULTS["jet_scales"])
            or shape.candidates != _core.GVO_DEFAULTS["candidates"]
            or shape.features != _core.GVO_DEFAULTS["features"]):
        raise SystemExit(f"model shape {shape} differs from the core's {_core.GVO_DEFAULTS}")
    cache = Path(args.data_cache) if args.data_cache else out.parent / "examples.npz"
    t_data = time.time()
    data = cached_scale_set(cache, per_cloud=args.per_cloud, seed=args.seed, mesh_dir=args.mesh_dir,
                            threads=args.threads, scans=args.scans)
    if args.smooth:
        data = gvo_data.joined(data, gvo_data.cached_smooth_set(
            cache.with_name(cache.stem + "_smooth.npz"), per_cloud=args.per_cloud, seed=args.seed,
            threads=args.threads))
    train, val = split_held_out(data)
    print(f"examples: {len(train)} train, {len(val)} val (held out: {', '.join(HELD_OUT)}), "
          f"{time.time() - t_data:.0f} s", flush=True)

    flat = train.features.reshape(-1, train.features.shape[-1]).astype(np.float64)
    net = GvoNet(shape, mean=flat.mean(0), std=flat.std(0) + 1e-6)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    gen = torch.Generator().manual_seed(args.seed)
    run_args = {k: v for k, v in vars(args).items() if k != "checkpoint_every"}
    data_key = (gvo_data.FEATURES_VERSION + (gvo_data.SCANS_VERSION if args.scans else "")
                + (gvo_data.SMOOTH_VERSION if args.smooth else ""))
    step, wall = 0, 0.0
    ckpt = out / "checkpoint.pt"
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        if state["args"] != run_args or state.get("data") != data_key:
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
                    "step": step, "wall": wall, "args": run_args, "data": data_key}, tmp)
        tmp.replace(ckpt)

    weights = None
    if args.scan_weight != 1.0:
        weights = np.where(np.isin(train.category(), SCAN_CATEGORIES), args.scan_weight, 1.0)
    wall = fit(net, opt, gen, train, steps=args.steps, batch=args.batch, lr=args.lr, start=step,
               wall=wall, every=args.checkpoint_every, on_checkpoint=checkpoint, sample_weights=weights,
               loss=args.loss)
    final = validate(net, val, limit=None)
    torch.save({"model": net.state_dict(), "shape": shape.to_dict()}, out / "gvo.pt")
    record = {
        "command": "python -m export.gvo_train " + " ".join(sys.argv[1:] if argv is None else argv),
        "args": run_args, "shape": shape.to_dict(), "seed": args.seed, "steps": args.steps,
        "wall_s": round(wall, 1), "torch": torch.__version__,
        "machine": f"{platform.machine()}, {args.threads} threads "
                   f"({args.torch_threads or args.threads} for the network)",
        "data": {"train_clouds": sorted({train.names[c] for c in np.unique(train.cloud)}),
                 "val_shapes": list(VAL_SHAPES), "train_points": len(train),
                 "val_points": len(val), "categories": list(datasets.CATEGORIES),
                 "points_per_cloud": [100_000, 20_000], "scans": scan_record(args.scans, train, val),
                 "smooth": {"version": gvo_data.SMOOTH_VERSION, "shapes": gvo_data.SMOOTH_SHAPES,
                            "kind": "ellipsoids, axes 1 x U(0.35, 1) x U(0.35, 1), area-uniform",
                            "noise_of_diagonal": list(gvo_data.SMOOTH_NOISE),
                            "rows_per_point": gvo_data.SMOOTH_ROWS,
                            "examples": int(np.isin(train.category(), ["smooth"]).sum())}
                 if args.smooth else None},
        "validation": final,
    }
    (out / "record.json").write_text(json.dumps(record, indent=1))
    print(json.dumps({k: x for k, x in final.items() if k != "per_category"}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
