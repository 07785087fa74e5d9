"""Two GVO models side by side, on the same candidates (development only).

    python -m export.gvo_compare --old OLD.pt --new export/runs/gvo/gvo.pt --bench --out cmp.md
    python -m export.gvo_compare --bunny          # the installed pipeline on the real bunny views
    python -m export.gvo_compare --sphere         # ... on noisy unit spheres, against PCA

Model mode (``--old``/``--new``, PyTorch weights as written by ``export.gvo_train``; the ONNX
graph is exported from them and matches them, tests/test_gvo_runtime.py): unoriented RMSE (deg)
of the runtime's blend on the held-out examples of the training cache (closed clouds of the
held-out meshes per category, their virtual scans and the held-out terrains per scan
category; ``export.gvo_train.validate``) and, with ``--bench``, on the 5000 evaluation points of
every benchmark cloud (mean of cloud RMSEs per category, as ``nglo-rt bench normals`` averages;
the candidates are the fits inference computes, guided by NGL's directions, so these are the
full pipeline's RMSE_U up to float rounding); with ``--scans``, on every point of the scan
benchmark's clouds that have a truth (``nglo-rt bench scans``'s "nglo_rt full" RMSE_U, the same
way).

Bunny mode (``--bunny``): ``nglo_rt.estimate(points)`` of whatever nglo_rt is importable (run it
once per installed model) on each of the four Stanford bunny range images of the scan folder,
every point, truth the nearest ``bun_zipper.ply`` triangle's normal (as ``nglo-rt bench scans``
places and scores them); prints one JSON line per view.

Sphere mode (``--sphere``): ``nglo_rt.estimate(points)`` of whatever nglo_rt is importable on
20k points of the unit sphere with Gaussian noise sigma (0.005, 0.01, 0.02; seeds 2 and 0, the
cloud of tests/test_gvo_runtime.py's check at sigma 0.01, seed 2) against the best of
``nglo_rt.pca_normals`` at k = 16 ... 128; prints one JSON line per cloud.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from nglo_rt.bench import datasets

from .gvo_data import (FEATURES_VERSION, FIELDS, SCAN_CATEGORIES, ScaleSet, add_examples, cached,
                       cached_scale_set)
from .gvo_export import load_net
from .gvo_train import split_held_out, validate


def held_out_table(nets: dict, cache: Path, threads: int) -> tuple[list[str], dict]:
    data = cached_scale_set(cache, per_cloud=1200, seed=0, mesh_dir=None, threads=threads, scans=True)
    _, val = split_held_out(data)
    res = {name: validate(net, val, limit=None) for name, net in nets.items()}
    cats = [c for c in (*datasets.CATEGORIES, *SCAN_CATEGORIES) if c in next(iter(res.values()))["per_category"]]
    counts = {c: int((val.category() == c).sum()) for c in cats}
    first = next(iter(res.values()))["per_category"]
    lines = ["| held-out | points | NGL's normal | " + " | ".join(nets) + " |",
             "|---|---|---|" + "---|" * len(nets)]
    for c in cats:
        lines.append(f"| {c} | {counts[c]} | {first[c]['ngl']:.2f} | "
                     + " | ".join(f"{res[n]['per_category'][c]['blend']:.2f}" for n in nets) + " |")
    for prefix, label in (("val", "mean, closed categories"), ("scan_val", "mean, scan categories")):
        key = f"{prefix}_rmse_blend"
        if all(key in r for r in res.values()):
            lines.append(f"| **{label}** |  | {next(iter(res.values()))[f'{prefix}_rmse_ngl']:.2f} | "
                         + " | ".join(f"**{res[n][key]:.2f}**" for n in nets) + " |")
    return lines, res


def load_bench_set(threads: int, cache: Path | None):
    """The candidates at the benchmark's evaluation points (``gvo_ablation.bench_set``), through
    an .npz cache when ``cache`` is given (keyed by FEATURES_VERSION and the benchmark's
    GENERATOR_VERSION)."""
    from .gvo_ablation import bench_set

    if cache is None:
        return bench_set(threads)
    return cached(cache, FEATURES_VERSION + datasets.GENERATOR_VERSION, lambda: bench_set(threads))


@torch.no_grad()
def bench_table(nets: dict, threads: int, cache: Path | None = None) -> tuple[list[str], dict]:
    from .gvo_ablation import category_rmse, variant_errors

    bench = load_bench_set(threads, cache)
    res = {name: category_rmse(variant_errors(net, bench, "blend"), bench) for name, net in nets.items()}
    res["NGL's normal"] = category_rmse(bench.ngl_errors(), bench)
    cats = list(datasets.CATEGORIES)
    lines = ["| benchmark (120 clouds), RMSE_U | " + " | ".join(cats) + " | avg |",
             "|---|" + "---|" * (len(cats) + 1)]
    for name in ["NGL's normal", *nets]:
        r = res[name]
        lines.append(f"| {name} | " + " | ".join(f"{r[c]:.2f}" for c in cats)
                     + f" | {np.mean([r[c] for c in cats]):.2f} |")
    return lines, res


def scan_set(threads: int) -> ScaleSet:
    """Every point of every scan-benchmark cloud with a truth (``nglo_rt.bench.scans``, full
    configuration) with the candidates inference computes; names are "group: cloud"."""
    from nglo_rt.bench import scans

    out = {k: [] for k in FIELDS}
    names = []
    for c in scans.build_clouds()[0]:
        if c.normals is None:
            continue
        add_examples(out, c.points, np.arange(c.n_points), c.normals, threads)
        out["cloud"].append(np.full(c.n_points, len(names), np.int32))
        names.append(f"{c.group}: {c.name}")
    return ScaleSet(*(np.concatenate(out[k]) for k in FIELDS), names)


def load_scan_set(threads: int, cache: Path | None) -> ScaleSet:
    """``scan_set``, through an .npz cache when given (keyed by FEATURES_VERSION)."""
    if cache is None:
        return scan_set(threads)
    return cached(cache, FEATURES_VERSION + "scan-bench-1", lambda: scan_set(threads))


@torch.no_grad()
def scans_table(nets: dict, threads: int, cache: Path | None = None) -> tuple[list[str], dict]:
    """RMSE_U (deg, every point) of each model's blend per scan-benchmark cloud, averaged per
    group and over all clouds as ``nglo-rt bench scans`` averages (its "nglo_rt full" rows)."""
    from .gvo_ablation import cloud_rmse, variant_errors

    data = load_scan_set(threads, cache)
    res = {name: cloud_rmse(variant_errors(net, data, "blend"), data) for name, net in nets.items()}
    res["NGL's normal"] = cloud_rmse(data.ngl_errors(), data)
    groups = list(dict.fromkeys(n.split(": ")[0] for n in data.names))
    lines = [f"| scan benchmark ({len(data.names)} clouds), RMSE_U | " + " | ".join(groups) + " | all |",
             "|---|" + "---|" * (len(groups) + 1)]
    for name in ["NGL's normal", *nets]:
        r = res[name]
        cells = [np.mean([v for c, v in r.items() if c.startswith(g + ": ")]) for g in groups]
        lines.append(f"| {name} | " + " | ".join(f"{x:.3f}" for x in cells)
                     + f" | {np.mean(list(r.values())):.3f} |")
    return lines, res


def bunny(threads: int) -> int:
    import nglo_rt
    from nglo_rt.bench import metrics, scans

    folder = scans.default_scan_dir() / "stanford_bunny"
    clouds = scans._bunny_clouds(folder, {"bunny_view_points": 10 ** 9, "bunny_merged_points": 0}, 0, False)
    for c in clouds:
        if c.kind != "single":
            continue
        normals = nglo_rt.estimate(c.points, num_threads=threads, seed=0)
        m = metrics.cloud_metrics(np.asarray(normals, np.float64), c.normals)
        print(json.dumps({"view": c.name, "points": c.n_points, "rmse_u": round(m["rmse_u"], 3),
                          "model": str(Path(nglo_rt.__file__).parent)}), flush=True)
    return 0


def sphere(threads: int) -> int:
    import nglo_rt

    for sigma in (0.005, 0.01, 0.02):
        for seed in (2, 0):
            rng = np.random.default_rng(seed)  # as tests/test_gvo_runtime.py's _sphere
            truth = rng.normal(size=(20_000, 3))
            truth /= np.linalg.norm(truth, axis=1, keepdims=True)
            points = truth + sigma * rng.normal(size=truth.shape)

            def rmse(n):
                cos = np.abs((n * truth).sum(1)).clip(0, 1)
                return float(np.degrees(np.sqrt(np.mean(np.arccos(cos) ** 2))))

            pca = {k: rmse(nglo_rt.pca_normals(points, k=k)) for k in (16, 32, 64, 128)}
            best = min(pca, key=pca.get)
            print(json.dumps({"sigma": sigma, "seed": seed,
                              "rmse_u": round(rmse(nglo_rt.estimate(points, num_threads=threads)), 3),
                              "pca_best_k": best, "pca_rmse_u": round(pca[best], 3)}), flush=True)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--old", help="weights of the first model (.pt)")
    ap.add_argument("--new", default="export/runs/gvo/gvo.pt", help="weights of the second model")
    ap.add_argument("--data-cache", default="export/runs/examples.npz")
    ap.add_argument("--bench", action="store_true", help="also the 120 benchmark clouds' evaluation points")
    ap.add_argument("--bench-cache", default=None, help="an .npz cache of the benchmark candidates")
    ap.add_argument("--scans", action="store_true",
                    help="also every point of the scan benchmark's clouds with a truth")
    ap.add_argument("--scans-cache", default=None, help="an .npz cache of the scan candidates")
    ap.add_argument("--bunny", action="store_true", help="bunny mode (see above)")
    ap.add_argument("--sphere", action="store_true", help="sphere mode (see above)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the tables (markdown) and a .json beside")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.bunny:
        return bunny(args.threads)
    if args.sphere:
        return sphere(args.threads)
    nets = {"old": load_net(Path(args.old)), "new": load_net(Path(args.new))} if args.old else {
        "new": load_net(Path(args.new))}
    lines, res = held_out_table(nets, Path(args.data_cache), args.threads)
    out = {"held_out": res}
    if args.bench:
        more, out["bench"] = bench_table(nets, args.threads,
                                         Path(args.bench_cache) if args.bench_cache else None)
        lines += [""] + more
    if args.scans:
        more, out["scans"] = scans_table(nets, args.threads,
                                         Path(args.scans_cache) if args.scans_cache else None)
        lines += [""] + more
    text = "\n".join(lines)
    print(text, flush=True)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
        Path(args.out).with_suffix(".json").write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
