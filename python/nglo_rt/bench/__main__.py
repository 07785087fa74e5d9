"""``python -m nglo_rt.bench`` / ``nglo-rt bench``: the project's benchmarks."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="nglo-rt bench", description="nglo_rt benchmarks")
    sub = p.add_subparsers(dest="which", required=True)
    k = _sized(sub, "knn", "kNN wall time beside cKDTree and pykdtree")
    k.add_argument("--repeats", type=int, default=3)
    _add_normals_parser(sub)
    _add_scans_parser(sub)
    a = _sized(sub, "ngl-ablation", "NGL fit settings varied one at a time (Markdown table)")
    a.add_argument("--shapes", nargs="+", default=None, help="default: fertility fox box_union star_prism")
    a.add_argument("--categories", nargs="+", default=None,
                   help="default: no_noise noise_med density_stripe")
    a.add_argument("--variants", nargs="+", default=None, help="labels to run (default: all)")
    _sized(sub, "outward", "share of outward NGL normals on closed no-noise shapes")
    par = _sized(sub, "parity", "NGL's RMSE_O without and with its ray-parity side check")
    par.add_argument("--split", choices=("train", "bench"), default="train",
                     help="mesh split (default train: the one the check's constants were chosen on)")
    lat = _sized(sub, "latency", "warm NormalEstimator latency and throughput on small clouds",
                 points=5000)
    lat.add_argument("--repeats", type=int, default=5)
    lat.add_argument("--batch", type=int, default=100, help="clouds for the throughput figure")
    mem = sub.add_parser("memory", help="peak memory of estimate() on large clouds (fresh process each)")
    mem.add_argument("--sizes", type=_int_list, default=[100_000, 2_000_000], metavar="N,N,...")
    mem.add_argument("--threads", type=int, default=2)
    prof = sub.add_parser("profile", help="seconds per pipeline stage for several cloud sizes")
    prof.add_argument("--sizes", type=_int_list, default=[5000, 100_000, 1_000_000], metavar="N,N,...")
    prof.add_argument("--threads", type=int, default=2)
    prof.add_argument("--repeats", type=int, default=3, help="warm calls per size (median)")
    _sized(sub, "gvo-selection", "GVO selection variants: accuracy vs candidates vs time")
    _sized(sub, "confidence", "how well GVO's confidence ranks large errors")
    dk = sub.add_parser("dask", help="many files on a Dask LocalCluster beside one process "
                                     "(needs nglo_rt[dask]); outputs checked against the serial run")
    dk.add_argument("--files", type=int, default=20)
    dk.add_argument("--points", type=int, default=100_000, help="points per file")
    dk.add_argument("--workers", type=int, default=2, help="single-threaded Dask worker processes")
    dk.add_argument("--threads", type=int, default=2, help="threads of the serial run")
    dk.add_argument("--seed", type=int, default=0)
    dk.add_argument("--repeats", type=int, default=1,
                    help="rounds, serial and Dask in alternating order (medians are shown)")
    dk.add_argument("--tmp", default=None, help="where the files are written (default: the "
                                                "system's temporary directory)")
    dk.add_argument("--tiled", action="store_true",
                    help="instead: one cloud of --points points in tiles of --tile-points, in "
                         "this process and as tasks (nglo_rt.dask.estimate_tiled)")
    dk.add_argument("--tile-points", type=int, default=500_000, metavar="N",
                    help="tile limit of --tiled (default 500000)")
    dk.add_argument("--shape", default="donut", help="procedural shape of --tiled (default donut)")
    sc = sub.add_parser("scale", help="time, peak memory and accuracy from 100k points to "
                                      "millions (tiled above --tile-points; fresh process each)")
    sc.add_argument("--sizes", type=_int_list, default=[100_000, 1_000_000, 2_000_000],
                    metavar="N,N,...", help="cloud sizes (e.g. add 10000000 where memory and "
                                           "time allow)")
    sc.add_argument("--tile-points", type=int, default=None, metavar="N",
                    help="tile limit of the size runs (default: the library's, 2,000,000)")
    sc.add_argument("--compare", type=_int_list, default=[2_000_000], metavar="N,N,...",
                    help="sizes run both untiled and tiled (0: none)")
    sc.add_argument("--compare-tile-points", type=int, default=1_000_000, metavar="N",
                    help="tile limit of the tiled run of --compare")
    sc.add_argument("--shape", default="donut", help="procedural shape (default donut)")
    sc.add_argument("--threads", type=int, default=2)
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument("--out-of-core", type=int, default=0, metavar="N",
                    help="instead: nglo-rt estimate on an N-point LAS file (needs laspy), in "
                         "memory against out of core, with --tile-points (default 500000)")
    sc.add_argument("--refine", action=argparse.BooleanOptionalAction, default=False,
                    help="--out-of-core runs with GVO (default: --no-refine)")
    sc.add_argument("--tmp", default=None, help="where --out-of-core writes its files (default: "
                                                "the system's temporary directory)")
    args = p.parse_args(argv)
    if args.which == "scale" and args.out_of_core:
        from . import out_of_core

        print(out_of_core.run(points=args.out_of_core, tile_points=args.tile_points or 500_000,
                              threads=args.threads, refine=args.refine, shape=args.shape,
                              seed=args.seed, folder=args.tmp))
    elif args.which == "scale":
        from . import scale

        print(scale.run(sizes=args.sizes, compare=[n for n in args.compare if n > 0],
                        compare_tile_points=args.compare_tile_points,
                        tile_points=args.tile_points, shape=args.shape, threads=args.threads,
                        seed=args.seed))
    elif args.which == "dask":
        from . import dask_bench

        if args.tiled:
            print(dask_bench.run_tiled(points=args.points, tile_points=args.tile_points,
                                       workers=args.workers, seed=args.seed, shape=args.shape,
                                       threads=args.threads))
        else:
            print(dask_bench.run(files=args.files, points=args.points, workers=args.workers,
                                 threads=args.threads, seed=args.seed, repeats=args.repeats,
                                 folder=args.tmp))
    elif args.which == "confidence":
        from . import confidence

        print(confidence.run(n_points=args.points, threads=args.threads))
    elif args.which == "gvo-selection":
        from . import gvo_selection

        print(gvo_selection.run(n_points=args.points, threads=args.threads))
    elif args.which == "latency":
        from .latency import latency_table

        print(latency_table(n_points=args.points, threads=args.threads, repeats=args.repeats,
                            batch=args.batch))
    elif args.which == "profile":
        from .profile import profile_table

        print(profile_table(sizes=args.sizes, threads=args.threads, repeats=args.repeats))
    elif args.which == "memory":
        from .latency import memory_table

        print(memory_table(sizes=args.sizes, threads=args.threads))
    elif args.which == "knn":
        from .knn_bench import run

        print(run(n=args.points, threads=args.threads, repeats=args.repeats))
    elif args.which == "normals":
        return _run_normals(args)
    elif args.which == "scans":
        return _run_scans(args)
    elif args.which == "parity":
        from . import parity

        print(parity.run(split=args.split, n_points=args.points, threads=args.threads))
    elif args.which == "outward":
        from . import outward

        print(outward.run(n_points=args.points, threads=args.threads))
    elif args.which == "ngl-ablation":
        from . import ngl_ablation

        print(ngl_ablation.run(
            shapes=args.shapes or ngl_ablation.SHAPES,
            categories=args.categories or ngl_ablation.CATEGORIES,
            variants=args.variants, n_points=args.points, threads=args.threads,
        ))
    return 0


def _sized(sub, name: str, help: str, *, points: int = 100_000):
    """A benchmark subcommand with the usual --points and --threads."""
    q = sub.add_parser(name, help=help)
    q.add_argument("--points", type=int, default=points)
    q.add_argument("--threads", type=int, default=2)
    return q


def _int_list(text: str) -> list[int]:
    try:
        return [int(t) for t in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers separated by commas, got {text!r}") from None


def _add_normals_parser(sub) -> None:
    from .methods import (
        DEFAULT_JET_K, DEFAULT_MST_K_ORIENTS, DEFAULT_MST_TIMEOUT, DEFAULT_PCA_KS, DEFAULT_PEER_K,
    )
    from .runner import (
        DEFAULT_TIMEOUT, QUICK_CATEGORIES, QUICK_POINTS, QUICK_SHAPES, REDUCED_CATEGORIES, REDUCED_SHAPES,
    )

    n = sub.add_parser(
        "normals",
        help="normal-estimation accuracy, time and memory of nglo_rt beside installed peers",
        description=(
            "Run every method (nglo_rt PCA at several k, nglo_rt.estimate when present, and the "
            "installed peers: Open3D, CGAL, pymeshlab, point-cloud-utils) on every benchmark cloud, "
            "each method in its own worker process with a per-cloud timeout. Writes table.md "
            "(also printed), results.json (every per-cloud number), pgp.png, pgp_u.png and "
            "errors.png to --out (and records.jsonl, each record as it comes, and logs/). The "
            "default run is the full protocol, all 20 shapes x 6 categories at 100k points: about "
            "2 hours on 2 idle cores (Open3D's three MST rows take over half of it, timeouts "
            "included); --reduced took 33 minutes on a shared 2-core machine, --quick takes a "
            "few minutes."
        ),
    )
    n.add_argument("--shapes", nargs="+", metavar="SHAPE",
                   help="shape names (default: every benchmark shape; see --list)")
    n.add_argument("--categories", nargs="+", metavar="CAT", help="categories (default: all six)")
    n.add_argument("--methods", nargs="+", metavar="SUBSTR",
                   help="keep only methods whose name contains one of these (case-insensitive)")
    n.add_argument("--points", type=int, default=None,
                   help=f"points per cloud (default 100000; {QUICK_POINTS} with --quick)")
    n.add_argument("--eval-points", type=int, default=5000, help="evaluation points per cloud (default 5000)")
    n.add_argument("--threads", type=int, default=2,
                   help="threads per method, also OMP_NUM_THREADS etc. of its worker (default 2)")
    n.add_argument("--timeout", type=float, default=None,
                   help=f"seconds per method and cloud (default {DEFAULT_TIMEOUT:g}; 30 with --quick)")
    n.add_argument("--mst-timeout", type=float, default=DEFAULT_MST_TIMEOUT,
                   help=f"seconds per cloud for the Open3D PCA+MST rows (default {DEFAULT_MST_TIMEOUT:g}): "
                        "Open3D's Delaunay-based MST takes 30 to 800+ s on noise-free clouds with planar "
                        "or cylindrical parts, against 4-10 s per 100k points elsewhere")
    n.add_argument("--out", default="bench_out",
                   help="output folder (default bench_out, under the current directory)")
    subset = n.add_mutually_exclusive_group()
    subset.add_argument("--reduced", action="store_true",
                        help=f"shapes {', '.join(REDUCED_SHAPES)} (meshes replaced by procedural shapes "
                             f"when absent), categories {', '.join(REDUCED_CATEGORIES)}, 100000 points")
    subset.add_argument("--quick", action="store_true",
                   help=f"smoke run: shapes {', '.join(QUICK_SHAPES)} (meshes replaced by procedural "
                        f"shapes when absent), categories {', '.join(QUICK_CATEGORIES)}, "
                        f"{QUICK_POINTS} points")
    n.add_argument("--pca-k", type=_int_list, default=list(DEFAULT_PCA_KS), metavar="K,K,...",
                   help="neighbourhood sizes of the nglo_rt PCA rows "
                        f"(default {','.join(map(str, DEFAULT_PCA_KS))})")
    n.add_argument("--peer-k", type=int, default=DEFAULT_PEER_K,
                   help=f"neighbourhood size of Open3D PCA, pcu PCA and MeshLab (default {DEFAULT_PEER_K})")
    n.add_argument("--mst-k", type=_int_list, default=list(DEFAULT_MST_K_ORIENTS), metavar="K,K,...",
                   help="k_orient values of the Open3D PCA+MST rows "
                        f"(default {','.join(map(str, DEFAULT_MST_K_ORIENTS))})")
    n.add_argument("--jet-k", type=int, default=DEFAULT_JET_K,
                   help=f"k of CGAL jet fitting and MST (default {DEFAULT_JET_K})")
    n.add_argument("--extra-method", action="append", default=[], metavar="NAME=TARGET",
                   help="add a method: TARGET is module:function or path/file.py:function of "
                        "f(points, threads) -> (N,3) normals (repeatable)")
    n.add_argument("--seed", type=int, default=0, help="cloud generation seed (default 0)")
    n.add_argument("--list", action="store_true", help="list shapes and methods, then exit")
    n.add_argument("--quiet", action="store_true", help="no per-cloud progress lines on stderr")


def _run_normals(args) -> int:
    from pathlib import Path

    from .datasets import CATEGORIES
    from .methods import Method, default_methods, select_methods
    from .report import markdown_report, write_outputs
    from .runner import (
        DEFAULT_TIMEOUT, QUICK_CATEGORIES, QUICK_POINTS, REDUCED_CATEGORIES, resolve_shapes, run_benchmark,
    )

    methods = default_methods(pca_ks=args.pca_k, peer_k=args.peer_k, mst_k_orients=args.mst_k,
                              jet_k=args.jet_k, mst_timeout=args.mst_timeout)
    for spec in args.extra_method:
        name, sep, target = spec.partition("=")
        if not sep or not name or not target:
            print(f"--extra-method expects NAME=TARGET, got {spec!r}", file=sys.stderr)
            return 2
        methods.append(Method(name, target))
    methods = select_methods(methods, args.methods)
    subset = "quick" if args.quick else "reduced" if args.reduced else "full"
    shapes = resolve_shapes(args.shapes, subset=subset)
    default_categories = {"quick": QUICK_CATEGORIES, "reduced": REDUCED_CATEGORIES, "full": CATEGORIES}
    categories = list(args.categories or default_categories[subset])
    points = args.points or (QUICK_POINTS if args.quick else 100_000)
    timeout = args.timeout or (30.0 if args.quick else DEFAULT_TIMEOUT)
    if args.list:
        print("shapes:", " ".join(shapes))
        print("categories:", " ".join(categories))
        print("methods:")
        for m in methods:
            print(f"  {m.name}  ({m.target} {m.params})")
        return 0
    if not methods:
        print("no method matches --methods", file=sys.stderr)
        return 2
    out = Path(args.out)
    print(f"nglo-rt bench normals: {len(shapes)} shapes x {len(categories)} categories, {points} points, "
          f"{len(methods)} methods, {args.threads} threads, timeout {timeout:g} s -> {out}/",
          file=sys.stderr, flush=True)
    result = run_benchmark(shapes=shapes, categories=categories, methods=methods, n_points=points,
                           n_eval=args.eval_points, threads=args.threads, timeout=timeout,
                           seed=args.seed, log_dir=out / "logs", progress_path=out / "records.jsonl",
                           quiet=args.quiet)
    paths = write_outputs(result, out)
    print(markdown_report(result))
    print("wrote " + ", ".join(str(p) for p in paths.values()), file=sys.stderr)
    return 0


def _add_scans_parser(sub) -> None:
    from .scans import DEFAULT_TIMEOUT, GROUPS, MST_TIMEOUT

    n = sub.add_parser(
        "scans",
        help="normals on virtual and real range scans and aerial LiDAR, nglo_rt beside peers",
        description=(
            "Virtual single-view and merged scans of the bench meshes, aerial scans of procedural "
            "terrain and buildings, and the real scans of the scan folder (Stanford bunny range "
            "images, LAS/LAZ files); nglo_rt with orient='auto' and with the per-point sensors as "
            "viewpoint, beside Open3D PCA + camera orientation, Open3D PCA + MST and CGAL PCA / jet "
            "+ MST. Writes table.md (also printed), results.json, records.jsonl and logs/ to --out. "
            "The full run takes about 40 minutes on 2 cores, --quick a few."),
    )
    n.add_argument("--methods", nargs="+", metavar="SUBSTR",
                   help="keep only methods whose name contains one of these (case-insensitive)")
    n.add_argument("--shapes", nargs="+", metavar="MESH", help="bench meshes to scan (default: all)")
    n.add_argument("--groups", nargs="+", metavar="GROUP", choices=GROUPS,
                   help="cloud groups (default all): " + ", ".join(f"'{g}'" for g in GROUPS))
    n.add_argument("--quick", action="store_true",
                   help="smoke run: three meshes with one view each, one terrain of each kind, one bunny "
                        "view and the merged bunny, smaller clouds")
    n.add_argument("--threads", type=int, default=2, help="threads per method (default 2)")
    n.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT,
                   help=f"seconds per method and cloud (default {DEFAULT_TIMEOUT:g}; Open3D's MST rows: "
                        f"{MST_TIMEOUT:g})")
    n.add_argument("--mesh-dir", default=None, help="mesh folder with bench/ (default as bench normals)")
    n.add_argument("--scan-dir", default=None,
                   help="real scans folder (default $NGLO_RT_SCANS or ../shared/data/scans; absent: skipped)")
    n.add_argument("--seed", type=int, default=0, help="virtual scan seed (default 0)")
    n.add_argument("--out", default="bench_scans_out", help="output folder (default bench_scans_out)")
    n.add_argument("--list", action="store_true", help="list clouds and methods, then exit")
    n.add_argument("--quiet", action="store_true", help="no per-cloud progress lines on stderr")


def _run_scans(args) -> int:
    from pathlib import Path

    from .methods import select_methods
    from .scans import build_clouds, markdown_report, run_scans, scan_methods, write_outputs

    methods = select_methods(scan_methods(), args.methods)
    if not methods:
        print("no method matches --methods", file=sys.stderr)
        return 2
    try:
        clouds, notes = build_clouds(quick=args.quick, shapes=args.shapes, groups=args.groups,
                                     mesh_dir=args.mesh_dir, scan_dir=args.scan_dir, seed=args.seed)
    except ImportError as exc:
        print(f"nglo-rt bench scans needs Open3D for its virtual scanner (pip install open3d): {exc}",
              file=sys.stderr)
        return 2
    for note in notes:
        print("note: " + note, file=sys.stderr)
    if args.list:
        for c in clouds:
            print(f"  {c.group}: {c.name} ({c.n_points} points)")
        for m in methods:
            print(f"  {m.name}  ({m.target} {m.params})")
        return 0
    out = Path(args.out)
    print(f"nglo-rt bench scans: {len(clouds)} clouds, {len(methods)} methods, {args.threads} threads, "
          f"timeout {args.timeout:g} s -> {out}/", file=sys.stderr, flush=True)
    result = run_scans(clouds, methods, threads=args.threads, timeout=args.timeout, log_dir=out / "logs",
                       progress_path=out / "records.jsonl", notes=notes, quiet=args.quiet)
    paths = write_outputs(result, out)
    print(markdown_report(result))
    print("wrote " + ", ".join(str(p) for p in paths.values()), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
