"""GVO ablation: variants trained like the shipped model (same data, seed and steps), scored on
held-out training meshes and on the benchmark's evaluation points (unoriented RMSE; the
candidates are the same fits, guided by the same NGL directions, the runtime computes; no NGL
fit is needed, since the guided fits ignore the signs).

    python -m export.gvo_ablation --out bench_out/gvo_ablation.md

Rows: NGL's own normal (its multi-scale PCA rule, no network), the best single fit per category (an oracle
no single setting reaches), the shipped design, and one change each: argmin of the predicted
angles instead of the blend, no jets (plane fits only: the design before jets), fewer scales
(largest 256 or 128 neighbours, with the jets among them), no agreement features between
candidates, no context (each candidate judged alone), the angle loss alone, and the plane kinds
alone (plain fits and jets: the design before guided fits; guided fits and jets).
The guides are NGL's normal directions (its multi-scale PCA axis), as in training and at
inference.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from nglo_rt import _core
from nglo_rt.bench import datasets

from .gvo_data import (FIELDS, SCAN_CATEGORIES, ScaleSet, add_examples, cached_scale_set,
                       cached_smooth_set, joined)
from .gvo_model import GvoNet, GvoShape
from .gvo_train import VAL_SHAPES, fit, split_held_out

S = len(_core.GVO_DEFAULTS["scales"])
JETS = tuple(_core.GVO_DEFAULTS["jet_scales"])
OWN = _core.GVO_DEFAULTS["features"] - _core.GVO_DEFAULTS["candidates"] + 1  # before the pairwise terms
BOTH = "both"
# (label, scales kept, kinds, agreement features, context, loss weights, selection, jets)
VARIANTS = (
    ("shipped: 6 scales (16-512) x plain + guided, 4 jets (32-256), blend", 6, BOTH, True, True, (0.5, 1.0, 1.0), "blend", True),
    ("argmin of predicted angles", 6, BOTH, True, True, (0.5, 1.0, 1.0), "argmin", True),
    ("no jets (plane fits only)", 6, BOTH, True, True, (0.5, 1.0, 1.0), "blend", False),
    ("plain fits and jets only (no guides)", 6, "plain", True, True, (0.5, 1.0, 1.0), "blend", True),
    ("guided fits and jets only", 6, "guided", True, True, (0.5, 1.0, 1.0), "blend", True),
    ("5 scales (16-256)", 5, BOTH, True, True, (0.5, 1.0, 1.0), "blend", True),
    ("4 scales (16-128, NGL's)", 4, BOTH, True, True, (0.5, 1.0, 1.0), "blend", True),
    ("no agreement features", 6, BOTH, False, True, (0.5, 1.0, 1.0), "blend", True),
    ("no context (candidates judged alone)", 6, BOTH, True, False, (0.5, 1.0, 1.0), "blend", True),
    ("angle loss only", 6, BOTH, True, True, (1.0, 0.0, 0.0), "blend", True),
)


def kept_jets(scales: int, jets: bool) -> tuple:
    """The jet scales within the first ``scales`` scales (none without jets)."""
    return tuple(k for k in JETS if jets and k <= GvoShape.scales[scales - 1])


def keep(ss: ScaleSet, scales: int, kinds: str, agreement: bool, jets: bool = True) -> ScaleSet:
    """The candidates of the first ``scales`` scales of the given kinds (plain, guided or both)
    and the jets among those scales (or none), with the pairwise agreement terms among them kept
    or dropped; plain-only drops the guide features too (the design without guides)."""
    plain, guided = list(range(scales)), list(range(S, S + scales))
    cands = {"plain": plain, "guided": guided, BOTH: plain + guided}[kinds]
    cands += [2 * S + JETS.index(k) for k in kept_jets(scales, jets)]
    own = list(range(5)) if kinds == "plain" else list(range(OWN))
    cols = []
    for c in cands:  # candidate c's block lists the other candidates t != c in order
        pair = [OWN + (t if t < c else t - 1) for t in cands if t != c] if agreement else []
        cols.append(own + pair)
    f = np.stack([ss.features[:, c, col] for c, col in zip(cands, cols)], axis=1)
    return ScaleSet(np.ascontiguousarray(ss.axes[:, cands]), np.ascontiguousarray(f), ss.normals,
                    ss.ngl_axes, ss.cloud, ss.names)


def bench_set(threads: int) -> ScaleSet:
    """The candidates at the 5000 evaluation points of every benchmark cloud."""
    out = {k: [] for k in FIELDS}
    names = []
    for shape in datasets.list_shapes():
        for category in datasets.CATEGORIES:
            cloud = datasets.load_cloud(shape, category)
            add_examples(out, cloud.points, cloud.eval_idx, cloud.normals, threads)
            out["cloud"].append(np.full(len(cloud.eval_idx), len(names), np.int32))
            names.append(f"{shape}/{category}/100000")
    return ScaleSet(*(np.concatenate(out[k]) for k in FIELDS), names)


def cloud_rmse(err: np.ndarray, ss: ScaleSet) -> dict:
    """Each cloud's RMSE (deg) of the per-point errors (radians), by cloud name."""
    return {ss.names[c]: float(np.degrees(np.sqrt(np.mean(err[ss.cloud == c] ** 2))))
            for c in np.unique(ss.cloud)}


def category_rmse(err: np.ndarray, ss: ScaleSet) -> dict:
    """Mean over clouds of each cloud's RMSE (deg), per category, as the benchmark averages."""
    per_cloud = cloud_rmse(err, ss)
    out = {}
    for cat in datasets.CATEGORIES:
        vals = [v for k, v in per_cloud.items() if k.split("/")[1] == cat]
        if vals:
            out[cat] = float(np.mean(vals))
    return out


@torch.no_grad()
def variant_errors(net: GvoNet, ss: ScaleSet, selection: str) -> np.ndarray:
    angles, weights = net(torch.from_numpy(ss.features))
    if selection == "argmin":
        return ss.errors()[np.arange(len(ss)), angles.numpy().argmin(1)]
    normals = _core.blend_axes(ss.axes, weights.numpy(), None)
    return np.arccos(np.clip(np.abs((normals * ss.normals).sum(1)), 0, 1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="bench_out/gvo_ablation.md")
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--data-cache", default="export/runs/examples.npz")
    ap.add_argument("--scan-weight", type=float, default=6.0,
                    help="chance of a scan example in a batch (the shipped model's, 6)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cache = Path(args.data_cache)
    data = cached_scale_set(cache, per_cloud=1200, seed=args.seed, mesh_dir=None,
                            threads=args.threads, scans=True)
    data = joined(data, cached_smooth_set(cache.with_name(cache.stem + "_smooth.npz"), per_cloud=1200,
                                          seed=args.seed, threads=args.threads))
    train_all, val_all = split_held_out(data)  # the held-out column: their closed clouds
    t = time.time()
    bench_all = bench_set(args.threads)
    print(f"benchmark candidates: {len(bench_all)} points, {time.time() - t:.0f} s", flush=True)

    rows = []
    def add(label, val_err, bench_err):
        v, b = category_rmse(val_err, val_all), category_rmse(bench_err, bench_all)
        rows.append((label, float(np.mean(list(v.values()))), b))
        print(label, rows[-1][1], np.mean(list(b.values())), flush=True)

    add("NGL's own normal (multi-scale PCA, no network)", val_all.ngl_errors(), bench_all.ngl_errors())
    for label, scales, kinds, agreement, context, weights, selection, jets in VARIANTS:
        train, val, bench = (keep(s, scales, kinds, agreement, jets) for s in (train_all, val_all, bench_all))
        shape = GvoShape(scales=GvoShape.scales[:scales], guided=kinds == BOTH, jets=kept_jets(scales, jets),
                         features=train.features.shape[-1], context=context)
        flat = train.features.reshape(-1, shape.features).astype(np.float64)
        torch.manual_seed(args.seed)
        net = GvoNet(shape, mean=flat.mean(0), std=flat.std(0) + 1e-6)
        opt = torch.optim.Adam(net.parameters(), lr=2e-3)
        gen = torch.Generator().manual_seed(args.seed)
        scan = np.where(np.isin(train.category(), SCAN_CATEGORIES), args.scan_weight, 1.0)
        fit(net, opt, gen, train, steps=args.steps, batch=512, lr=2e-3, loss_weights=weights,
            sample_weights=scan)
        net.eval()
        add(label, variant_errors(net, val, selection), variant_errors(net, bench, selection))

    cats = list(datasets.CATEGORIES)
    best_fixed = {c: min(category_rmse(bench_all.errors()[:, s], bench_all)[c]
                         for s in range(bench_all.axes.shape[1])) for c in cats}
    lines = [f"GVO ablation: unoriented RMSE (deg); held-out = {', '.join(VAL_SHAPES)} (training "
             f"split, not trained on), bench = the 5000 evaluation points of the {len(bench_all.names)} "
             f"benchmark clouds (mean of cloud RMSEs per category, then over categories); "
             f"{args.steps} steps, seed {args.seed}.", "",
             "| variant | held-out | bench | " + " | ".join(cats) + " |",
             "|---|---|---|" + "---|" * len(cats)]
    for label, v, b in rows:
        lines.append(f"| {label} | {v:.2f} | {np.mean([b[c] for c in cats]):.2f} | "
                     + " | ".join(f"{b[c]:.2f}" for c in cats) + " |")
    lines.append("| best single fit (one scale, plain, guided or jet) per category (oracle) |  | "
                 f"{np.mean(list(best_fixed.values())):.2f} | "
                 + " | ".join(f"{best_fixed[c]:.2f}" for c in cats) + " |")
    text = "\n".join(lines)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
