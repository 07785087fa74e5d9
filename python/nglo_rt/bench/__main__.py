"""``python -m nglo_rt.bench`` / ``nglo-rt bench``: the project's benchmarks."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="nglo-rt bench", description="nglo_rt benchmarks")
    sub = p.add_subparsers(dest="which", required=True)
    k = sub.add_parser("knn", help="kNN wall time beside cKDTree and pykdtree")
    k.add_argument("--points", type=int, default=100_000)
    k.add_argument("--threads", type=int, default=2)
    k.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    if args.which == "knn":
        from .knn_bench import run

        print(run(n=args.points, threads=args.threads, repeats=args.repeats))
    return 0


if __name__ == "__main__":
    sys.exit(main())
