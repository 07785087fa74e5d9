"""``nglo-rt estimate IN -o OUT``: oriented normals for a point-cloud file.

Reads PLY, XYZ/TXT/CSV, NPY or LAS/LAZ, writes the same kinds with ``nx ny nz`` (and optionally
``confidence``) added to the input's per-point attributes. Errors are one ``nglo-rt: error:``
line on stderr and a non-zero exit status; the output is replaced only once fully written. The
output may not be the input file, nor a write-protected file; a symbolic link is written through.
LAS/LAZ to LAS/LAZ keeps the input's header, VLRs and EVLRs. See docs/cli.md.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Iterator, Sequence
from typing import TextIO

import numpy as np

from . import fileio
from .estimate import NormalEstimator

PROG = "nglo-rt estimate"


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of argparse's usage block
        raise _UsageError(f"{message} (see '{PROG} --help')")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG,
        description="Estimate oriented unit normals for a point cloud file and write them out.",
        epilog="Formats (from the extension): .ply .xyz .txt .csv .npy, and .las .laz with the "
               "optional laspy package. Other per-point attributes are kept, and LAS/LAZ to "
               "LAS/LAZ keeps the header, VLRs and EVLRs. OUT may not be IN nor a write-protected "
               "file; a symbolic link OUT is written through.",
    )
    p.add_argument("input", metavar="IN", help="input point cloud")
    p.add_argument("-o", "--output", metavar="OUT", required=True,
                   help="output file; its extension picks the format")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="threads to use (default: every CPU available)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="random seed; the same seed, input and threads give the same normals")
    p.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                   help="refine NGL's normals with GVO (needs 512 points; default). --no-refine: "
                        "NGL alone, about twice as fast, less accurate (see README)")
    p.add_argument("--confidence", action="store_true",
                   help="also write a per-point 'confidence' in [0, 1] (GVO's: not with --no-refine)")
    p.add_argument("--ascii", action="store_true", help="write ASCII rather than binary PLY")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or notes on stderr")
    return p


class Progress:
    """Stage lines on stderr (``nglo-rt: reading a.ply ... 400 points, 0.01 s``) and notes.

    Stage lines appear only when ``enabled`` (a terminal, not ``--quiet``); notes unless quiet.
    """

    def __init__(self, stream: TextIO, *, enabled: bool, quiet: bool = False):
        self.stream, self.enabled, self.quiet = stream, enabled, quiet

    @contextlib.contextmanager
    def stage(self, text: str) -> Iterator[list[str]]:
        """Time the block; strings it appends to the yielded list are shown before the time."""
        details: list[str] = []
        if self.enabled:
            self.stream.write(f"nglo-rt: {text} ... ")
            self.stream.flush()
        start = time.perf_counter()
        try:
            yield details
        except BaseException:
            if self.enabled:
                self.stream.write("failed\n")
            raise
        if self.enabled:
            details.append(f"{time.perf_counter() - start:.2f} s")
            self.stream.write(", ".join(details) + "\n")
            self.stream.flush()

    def note(self, text: str) -> None:
        if not self.quiet:
            self.stream.write(f"nglo-rt: note: {text}\n")


def _estimate(args: argparse.Namespace, points: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(normals (N, 3) float32, confidence (N,) float32 or None)."""
    try:
        est = NormalEstimator(num_threads=args.threads, seed=args.seed, refine=args.refine)
    except FileNotFoundError as exc:  # the GVO model is not installed
        raise fileio.CloudFileError(f"{exc} (run with --no-refine)") from None
    try:
        if args.confidence:
            normals, confidence = est.estimate(points, return_confidence=True)
            return normals, confidence
        return est.estimate(points), None
    except ValueError as exc:  # the library's messages name the argument, e.g. "points: ..."
        message = str(exc).removeprefix("points: ").replace("refine=False needs only", "with --no-refine it needs only")
        raise fileio.CloudFileError(f"{args.input}: {message}") from None


def _run(args: argparse.Namespace, progress: Progress) -> None:
    fileio.format_of(args.input)  # unknown formats fail before any work
    # The input is never overwritten, nor a write-protected file: checked before reading.
    fileio.check_writable(args.output, source=args.input)
    if args.ascii and fileio.format_of(args.output) != "ply":
        progress.note("--ascii only applies to .ply output; ignored")

    with progress.stage(f"reading {args.input}") as details:
        cloud = fileio.read_cloud(args.input)
        details.append(f"{len(cloud.points)} points")
    for note in cloud.notes:
        progress.note(note)
    bad = np.flatnonzero(~np.isfinite(cloud.points).all(axis=1))
    if bad.size:
        raise fileio.CloudFileError(f"{args.input}: {bad.size} point(s) have NaN or infinite "
                                    f"coordinates, the first is point {bad[0]}")

    mode = "refined" if args.refine else "no refinement"
    with progress.stage(f"estimating normals ({mode})"):
        normals, confidence = _estimate(args, cloud.points)

    # New normals (and confidence) replace any the input had, then the other attributes follow.
    replaced = {"nx", "ny", "nz"} | ({"confidence"} if confidence is not None else set())
    if {"nx", "ny", "nz"} & cloud.attributes.keys():
        progress.note("the input's normals (nx ny nz) are replaced")
    attributes = {"nx": normals[:, 0], "ny": normals[:, 1], "nz": normals[:, 2]}
    if confidence is not None:
        attributes["confidence"] = np.asarray(confidence, dtype=np.float32)
    attributes.update((k, v) for k, v in cloud.attributes.items() if k not in replaced)
    out = fileio.PointCloud(cloud.points, attributes, cloud.coord_dtype, las=cloud.las)

    with progress.stage(f"writing {args.output}"):
        try:
            notes = fileio.write_cloud(args.output, out, ascii=args.ascii)
        except OSError as exc:  # e.g. a full disk; the old output, if any, is left as it was
            raise fileio.CloudFileError(
                f"{args.output}: cannot write ({exc.strerror or exc})") from None
    for note in notes:
        progress.note(note)


def _os_message(exc: OSError) -> str:
    if exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return exc.strerror or str(exc)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``nglo-rt estimate`` with ``argv`` (default ``sys.argv[2:]``); returns the exit code."""
    argv = list(sys.argv[2:] if argv is None else argv)

    def error(message: str) -> None:
        sys.stderr.write(f"nglo-rt: error: {message}\n")

    parser = _parser()
    try:
        args = parser.parse_args(argv)
        if args.confidence and not args.refine:  # the confidence is GVO's verdict on its normals
            parser.error("--confidence needs the GVO refinement: drop --no-refine")
    except _UsageError as exc:
        error(str(exc))
        return 2
    tty = getattr(sys.stderr, "isatty", lambda: False)()
    progress = Progress(sys.stderr, enabled=tty and not args.quiet, quiet=args.quiet)
    try:
        _run(args, progress)
    except ValueError as exc:  # CloudFileError, and the library's own validation
        error(" ".join(str(exc).split()))
    except OSError as exc:
        error(_os_message(exc))
    except MemoryError:
        error("out of memory")
    except KeyboardInterrupt:
        error("interrupted")
        return 130
    else:
        return 0
    return 1
