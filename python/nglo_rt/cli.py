"""The ``nglo-rt`` command line (also ``python -m nglo_rt``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nglo-rt", description="Oriented point-cloud normals on the CPU.")
    p.add_argument("--version", action="store_true", help="print the version and exit")
    p.add_argument(
        "--cmake-dir", action="store_true",
        help="print the directory to pass to CMake as nglo_rt_DIR (find_package(nglo_rt CONFIG))",
    )
    p.add_argument("--include-dir", action="store_true", help="print the C/C++ header directory")
    p.add_argument("--library-dir", action="store_true", help="print the directory of libnglo_rt")
    p.add_argument("--model-dir", action="store_true",
                   help="print the GVO model folder (for nglo_estimator_create in C/C++)")
    p.add_argument("--onnxruntime-library", action="store_true",
                   help="print the onnxruntime library the C/C++ API can load (from the onnxruntime wheel)")
    sub = p.add_subparsers(dest="command")
    sub.add_parser("bench", help="run a benchmark (see `nglo-rt bench --help`)", add_help=False)
    sub.add_parser("estimate", help="normals for a point-cloud file (`nglo-rt estimate --help`)",
                   add_help=False)
    sub.add_parser("demo", help="estimate normals of an embedded shape, write PLY + PNG, print accuracy",
                   add_help=False)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "bench":  # the benchmark has its own parser
        from .bench.__main__ import main as bench_main

        return bench_main(argv[1:])
    if argv and argv[0] == "demo":
        from .demo import main as demo_main

        return demo_main(argv[1:])
    if argv and argv[0] == "estimate":  # so does the estimate command
        from .cli_estimate import main as estimate_main

        return estimate_main(argv[1:])
    args = _parser().parse_args(argv)
    from . import _paths

    if args.version:
        from . import __version__

        print(__version__)
    elif args.cmake_dir:
        print(_paths.cmake_dir())
    elif args.include_dir:
        print(_paths.include_dir())
    elif args.library_dir:
        print(_paths.library_dir())
    elif args.model_dir:
        from .gvo import MODELS_DIR

        print(MODELS_DIR)
    elif args.onnxruntime_library:
        from .gvo import onnxruntime_library

        print(onnxruntime_library())
    else:
        _parser().print_help()
    return 0
