"""``nglo-rt estimate IN -o OUT``: oriented normals for a point-cloud file.

Reads PLY, XYZ/TXT/CSV, NPY or LAS/LAZ, writes the same kinds with ``nx ny nz`` (and optionally
``confidence``) added to the input's per-point attributes. Errors are one ``nglo-rt: error:``
line on stderr and a non-zero exit status; the output is replaced only once fully written. The
output may not be the input file, nor a write-protected file; a symbolic link is written through.
LAS/LAZ to LAS/LAZ keeps the input's header, VLRs and EVLRs. The side of the normals is chosen by
``--orient``, ``--viewpoint`` or ``--sensor-dims`` (per-point sensor positions from the input's
attributes); a note says which side rule was applied. See docs/cli.md.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from typing import TextIO

import numpy as np

from . import _stream, fileio
from ._spill import Spill
from ._validate import nonfinite_rows
from .estimate import DEFAULT_TILE_POINTS, NormalEstimator
from .estimate import NormalEstimator as _OwnEstimator  # whatever a test puts in its place
from .orient import EstimateInfo

PROG = "nglo-rt estimate"
ORIENT_WORDS = ("auto", "outward", "up")
VALUE_OPTIONS = ("--orient", "--viewpoint")  # options whose value may start with '-'
SCANS = "--viewpoint gives the most reliable side for scans"
OUT_OF_CORE_NOTE = ", out of core: coordinates and normals in temporary files"  # the tiles note's


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of argparse's usage block
        raise _UsageError(f"{message} (see '{PROG} --help')")


def _three_numbers(text: str) -> tuple[float, float, float]:
    """``"X,Y,Z"`` as three finite floats, or ValueError."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError
    values = tuple(float(p) for p in parts)  # float() allows surrounding spaces
    if not all(math.isfinite(v) for v in values):
        raise ValueError
    return values


def _tile_points_value(text: str) -> int:
    from .estimate import MIN_TILE_POINTS

    try:
        value = int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of points, got {text!r}") from None
    if value != 0 and not MIN_TILE_POINTS <= value < 2**63:
        raise argparse.ArgumentTypeError(
            f"expected 0 (never tile) or at least {MIN_TILE_POINTS} points, got {text!r}")
    return value


def _orient_value(text: str) -> str | tuple[float, float, float]:
    word = text.strip().lower()
    if word in ORIENT_WORDS:
        return word
    try:
        direction = _three_numbers(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected auto, outward, up or X,Y,Z (three finite numbers), got {text!r}") from None
    if not any(direction):
        raise argparse.ArgumentTypeError(f"a direction may not be zero, got {text!r}")
    return direction


def _viewpoint_value(text: str) -> tuple[float, float, float]:
    try:
        return _three_numbers(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected X,Y,Z (three finite numbers), got {text!r}") from None


def _sensor_dims_value(text: str) -> tuple[str, str, str]:
    names = tuple(n.strip() for n in text.split(","))
    if len(names) != 3 or not all(names):
        raise argparse.ArgumentTypeError(
            f"expected three attribute names NAME_X,NAME_Y,NAME_Z, got {text!r}")
    return names


def _join_values(argv: list[str]) -> list[str]:
    """``--orient -1,0,0`` as ``--orient=-1,0,0``: argparse takes a value starting with '-' that
    is not a single number for an option and would say 'expected one argument'."""
    out: list[str] = []
    for arg in argv:
        if out and out[-1] in VALUE_OPTIONS and len(arg) > 1 and arg[0] == "-" \
                and arg[1] in "0123456789.":
            out[-1] = f"{out[-1]}={arg}"
        else:
            out.append(arg)
    return out


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG,
        description="Estimate oriented unit normals for a point cloud file and write them out.",
        epilog="Formats (from the extension): .ply .xyz .txt .csv .npy, and .las .laz with the "
               "optional laspy package. Other per-point attributes are kept, and LAS/LAZ to "
               "LAS/LAZ keeps the header, VLRs and EVLRs. OUT may not be IN nor a write-protected "
               "file; a symbolic link OUT is written through.",
    )
    p.add_argument("input", metavar="IN", nargs="+",
                   help="input point cloud; several inputs are estimated one by one (or with "
                        "--dask) into the directory OUT")
    p.add_argument("-o", "--output", metavar="OUT", required=True,
                   help="output file; its extension picks the format. With several inputs or "
                        "--dask: a directory (created if missing), each output named as its input")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="threads to use (default: every CPU available)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="random seed; the same seed, input and threads give the same normals")
    p.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                   help="refine NGL's normals with GVO (needs 512 points; default). --no-refine: "
                        "NGL alone, about twice as fast, less accurate (docs/design.md)")
    p.add_argument("--tile-points", type=_tile_points_value, default=None, metavar="N",
                   help="clouds of more points are estimated in spatial tiles of at most N "
                        "points plus an overlap margin, memory bounded by the tile (default "
                        "2000000; 0: never tile; docs/design.md)")
    p.add_argument("--confidence", action="store_true",
                   help="also write a per-point 'confidence' in [0, 1] (GVO's: not with --no-refine)")
    p.add_argument("--ascii", action="store_true", help="write ASCII rather than binary PLY")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or notes on stderr")
    p.add_argument("--dask", nargs="?", const="", default=None, metavar="SCHEDULER_ADDRESS",
                   help="estimate the inputs as tasks on a Dask cluster (pip install "
                        "'nglo_rt[dask]'): the scheduler at SCHEDULER_ADDRESS (e.g. "
                        "tcp://host:8786), or without one a local cluster of --workers processes; "
                        "--threads is per task (default 1 with --dask). One input with an output "
                        "file: its spatial tiles are the tasks (--tile-points)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of --dask's local cluster (default: CPUs / threads)")
    section = p.add_argument_group(
        "orientation", "The side the normals face; at most one of these (default: --orient auto). "
                       "A note on stderr says which side rule was applied.")
    side = section.add_mutually_exclusive_group()
    # default None, not "auto": argparse lets a value equal to the default pass as not given
    side.add_argument("--orient", type=_orient_value,
                      metavar="auto|outward|up|X,Y,Z",
                      help="auto (default): closed clouds face outward, open terrain-like sheets "
                           "up (+z), other open surfaces the side they bulge to; outward: away "
                           "from the inside of a closed surface; up or a direction X,Y,Z: every "
                           "normal not seen at a grazing angle faces that way")
    side.add_argument("--viewpoint", type=_viewpoint_value, metavar="X,Y,Z",
                      help="the sensor position, in the cloud's units: each normal faces it (the "
                           "most reliable side for a scan)")
    side.add_argument("--sensor-dims", type=_sensor_dims_value, metavar="NAME_X,NAME_Y,NAME_Z",
                      help="per-point sensor positions from three per-point attributes of IN "
                           "(LAS/LAZ dimensions, PLY properties, NPY columns field3..., named "
                           "text columns): each normal faces its own sensor")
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

    def note(self, text: str, topic: str = "note") -> None:
        if not self.quiet:
            self.stream.write(f"nglo-rt: {topic}: {text}\n")


def _sensor_positions(cloud: fileio.PointCloud, names: Sequence[str], path: str) -> np.ndarray:
    """(N, 3) float64 sensor positions from three per-point attributes of ``cloud``."""
    missing = [n for n in names if n not in cloud.attributes]
    if missing:
        have = ", ".join(cloud.attributes) or "none"
        raise fileio.CloudFileError(f"{path}: --sensor-dims: no per-point attribute "
                                    f"{missing[0]!r}; the attributes are: {have}")
    sensors = np.column_stack([np.asarray(cloud.attributes[n], dtype=np.float64) for n in names])
    return _finite_sensors(sensors, path)


def _finite_sensors(sensors: np.ndarray, path: str) -> np.ndarray:
    count, first = nonfinite_rows(sensors)
    if count:
        raise fileio.CloudFileError(f"{path}: --sensor-dims: {count} point(s) have a NaN or "
                                    f"infinite sensor position, the first is point {first}")
    return sensors


def _side(args: argparse.Namespace, cloud: fileio.PointCloud | _stream.Streamed) -> dict:
    """The estimator's ``orient`` or ``viewpoint`` keyword for the command line's options."""
    if args.sensor_dims is not None and isinstance(cloud, _stream.Streamed):
        return {"viewpoint": _finite_sensors(cloud.sensors, args.input)}
    if args.sensor_dims is not None:
        return {"viewpoint": _sensor_positions(cloud, args.sensor_dims, args.input)}
    if args.viewpoint is not None:
        return {"viewpoint": np.array(args.viewpoint)}
    return {"orient": args.orient}


def _numbers(values: Sequence[float]) -> str:
    return ",".join(f"{v:g}" for v in values)


def _percent(share: float, digits: int = 0) -> str:
    return f"{100 * share:.{digits}f} %"


def _decided(info: EstimateInfo) -> str:
    return f"{_percent(info.rays_decided)} of rays decided"


def _side_note(info: EstimateInfo, args: argparse.Namespace) -> str:
    """Which side rule was applied, and why, e.g. ``up (open terrain-like sheet: ...)``."""
    turned = f"{_percent(info.turned, 1)} turned one by one"
    if info.side == "outward":
        decided = _decided(info)
        if args.orient == "outward":
            found = "closed" if info.closed else "no inside found"
            return f"outward (as asked; {found}: {decided})"
        if info.closed:
            return f"outward (closed: {decided})"
        return f"outward (too noisy for the ray check to tell closed from open; {SCANS})"
    if info.side == "up":  # chosen by auto
        vertical = f"{_percent(info.vertical_share)} of normals within 30 deg of vertical"
        if not info.parity_checked:
            return f"up (terrain-like, too noisy for the ray check: {vertical})"
        if info.rays_decided >= 0.5 and info.scattered:  # an inside not trusted
            return (f"up (terrain-like: {vertical}; {_decided(info)} but its points scatter "
                    f"off their surfaces, as the returns of leaves do)")
        if info.rays_decided >= 0.5:  # an inside the open sky overruled
            return (f"up (terrain-like: {vertical}; {_decided(info)} but its down-facing "
                    f"normals are open to the sky)")
        return f"up (open terrain-like sheet: {vertical})"
    if info.side == "inward":
        return (f"inward (a scene seen from within, as a street or a room without its ceiling: "
                f"{_decided(info)}, and the inside they found is open to the sky; {SCANS})")
    if info.side == "bulge":
        return f"bulge (open surface: faces the side it bulges to; {SCANS})"
    if info.side == "view":
        return (f"view (one open view of a scene: faces the side it was seen from; {turned}; "
                f"{SCANS})")
    if info.side == "direction":
        if args.orient == "up":
            return f"up (as asked: +z; {turned})"
        return f"direction {_numbers(args.orient)} (as asked; {turned})"
    if args.sensor_dims is not None:
        return f"viewpoint (per-point sensors from {','.join(args.sensor_dims)}; {turned})"
    if args.viewpoint is not None:
        return f"viewpoint (sensor at {_numbers(args.viewpoint)}; {turned})"
    return f"{info.side} ({turned})"


def _new_estimator(threads: int | None, seed: int, refine: bool) -> NormalEstimator:
    try:
        return NormalEstimator(num_threads=threads, seed=seed, refine=refine)
    except FileNotFoundError as exc:  # the GVO model is not installed
        raise fileio.CloudFileError(f"{exc} (run with --no-refine)") from None


def _estimate(args: argparse.Namespace, points: np.ndarray, side: dict,
              est: NormalEstimator | None = None) -> tuple[np.ndarray, np.ndarray | None, EstimateInfo]:
    """(normals (N, 3) float32, confidence (N,) float32 or None, what decided their side).

    ``est``: an estimator made with the same threads, seed and refine (default: a new one)."""
    if est is None:
        est = _new_estimator(args.threads, args.seed, args.refine)
    try:
        out = est.estimate(points, **side, return_confidence=args.confidence, return_info=True,
                           tile_points=getattr(args, "tile_points", None))
        if args.confidence:
            return out
        normals, info = out
        return normals, None, info
    except ValueError as exc:  # the library's messages name the argument, e.g. "points: ..."
        raise _file_error(args, exc) from None


def _file_error(args: argparse.Namespace, exc: ValueError) -> fileio.CloudFileError:
    message = str(exc).removeprefix("points: ").replace("refine=False needs only", "with --no-refine it needs only")
    return fileio.CloudFileError(f"{args.input}: {message}")


def _estimate_out_of_core(args: argparse.Namespace, points: np.ndarray, side: dict,
                          est: NormalEstimator, spill: Spill
                          ) -> tuple[np.ndarray, np.ndarray | None, EstimateInfo]:
    """:func:`_estimate` for spilled coordinates (a memory map): the tiles one at a time, each
    gathered from the map, the normals (and confidence) written into memory maps in ``spill``.
    The same bits as ``est.estimate(points, tile_points=...)``."""
    from .tiled import TiledEstimate

    n = points.shape[0]
    out = spill.array("normals", (n, 3))
    confidence_out = spill.array("confidence", (n,)) if args.confidence else None
    try:
        job = TiledEstimate(points, **side, seed=est.seed, return_confidence=args.confidence,
                            return_info=True, tile_points=args.tile_points, out=out,
                            confidence_out=confidence_out, _est=est)
        result = job.run()
    except ValueError as exc:
        raise _file_error(args, exc) from None
    return result if args.confidence else (result[0], None, result[1])


def _spills(estimator: object) -> bool:
    """Whether a big streamed cloud may go out of core with this estimator: this process's own
    NormalEstimator (``None``: one made here), not a cluster's (its tiles are Dask tasks)."""
    if estimator is None:
        return NormalEstimator is _OwnEstimator  # not a test's stand-in
    return isinstance(estimator, _OwnEstimator)


def _run(args: argparse.Namespace, progress: Progress,
         estimator: NormalEstimator | None = None) -> int:
    """Estimate ``args.input`` into ``args.output``; returns the number of points."""
    return _estimate_file(args, progress, estimator)[0]


def _estimate_file(args: argparse.Namespace, progress: Progress,
                   estimator: NormalEstimator | None = None,
                   temp_dir: str | os.PathLike | None = None) -> tuple[int, EstimateInfo, bool]:
    """Estimate ``args.input`` into ``args.output``: ``(points, info, out of core)``. A
    streamed cloud of more than the tile limit goes out of core: its temporary files are in
    ``temp_dir`` (default: beside the output) and removed however this ends."""
    fileio.format_of(args.input)  # unknown formats fail before any work
    # The input is never overwritten, nor a write-protected file: checked before reading.
    fileio.check_writable(args.output, source=args.input)
    if args.ascii and fileio.format_of(args.output) != "ply":
        progress.note("--ascii only applies to .ply output; ignored")
    limit = getattr(args, "tile_points", None)
    if limit is None:
        limit = int(getattr(estimator, "tile_points", DEFAULT_TILE_POINTS))
    with Spill(args.output, above=limit if _spills(estimator) else 0,
               directory=temp_dir) as spill:
        return _estimate_into(args, progress, estimator, spill)


def _estimate_into(args: argparse.Namespace, progress: Progress,
                   estimator: NormalEstimator | None, spill: Spill
                   ) -> tuple[int, EstimateInfo, bool]:
    new_names = ["nx", "ny", "nz"] + (["confidence"] if args.confidence else [])
    with progress.stage(f"reading {args.input}") as details:
        # Streamed where the formats allow: only x y z (and the sensor attributes) are read now,
        # the other records when the output is written (docs/cli.md, "Large files"); above the
        # tile limit into temporary files rather than memory (out of core).
        cloud = _stream.open_streamed(args.input, args.output, new_names, args.sensor_dims,
                                      ascii=args.ascii, spill=spill)
        if cloud is None:
            cloud = fileio.read_cloud(args.input)
            names = list(cloud.attributes)
        else:
            names = cloud.attribute_names
        details.append(f"{len(cloud.points)} points")
    for note in cloud.notes:
        progress.note(note)
    count, first = nonfinite_rows(cloud.points)
    if count:
        raise fileio.CloudFileError(f"{args.input}: {count} point(s) have NaN or infinite "
                                    f"coordinates, the first is point {first}")

    side = _side(args, cloud)  # a missing --sensor-dims attribute fails before the long work

    mode = "refined" if args.refine else "no refinement"
    out_of_core = isinstance(cloud, _stream.Streamed) and cloud.spilled
    with progress.stage(f"estimating normals ({mode}{', out of core' if out_of_core else ''})"):
        if out_of_core:
            est = estimator or _new_estimator(args.threads, args.seed, args.refine)
            normals, confidence, info = _estimate_out_of_core(args, cloud.points, side, est,
                                                              spill)
        else:
            normals, confidence, info = _estimate(args, cloud.points, side, estimator)
    progress.note(_side_note(info, args), topic="orientation")
    if info.tiles > 1:
        where = OUT_OF_CORE_NOTE if out_of_core else ""
        progress.note(f"estimated in {info.tiles} spatial tiles (the largest {info.largest_tile} "
                      f"points with its overlap margin; --tile-points){where}", topic="tiles")

    # New normals (and confidence) replace any the input had, then the other attributes follow.
    replaced = {"nx", "ny", "nz"} | ({"confidence"} if confidence is not None else set())
    if {"nx", "ny", "nz"} & set(names):
        progress.note("the input's normals (nx ny nz) are replaced")
    attributes = {"nx": normals[:, 0], "ny": normals[:, 1], "nz": normals[:, 2]}
    if confidence is not None:
        attributes["confidence"] = np.asarray(confidence, dtype=np.float32)

    with progress.stage(f"writing {args.output}"):
        try:
            if isinstance(cloud, _stream.Streamed):  # the input's other records, chunk by chunk
                notes = cloud.write(args.output, attributes)
            else:
                attributes.update((k, v) for k, v in cloud.attributes.items() if k not in replaced)
                out = fileio.PointCloud(cloud.points, attributes, cloud.coord_dtype, las=cloud.las,
                                        comments=cloud.comments,
                                        ply_elements=cloud.ply_elements)
                notes = fileio.write_cloud(args.output, out, ascii=args.ascii)
        except OSError as exc:  # e.g. a full disk; the old output, if any, is left as it was
            raise fileio.CloudFileError(
                f"{args.output}: cannot write ({exc.strerror or exc})") from None
    for note in notes:
        progress.note(note)
    return len(cloud.points), info, out_of_core


def error_line(exc: BaseException) -> str:
    """The one-line message of an error the command reports (file, OS and memory errors)."""
    if isinstance(exc, OSError):
        return _os_message(exc)
    if isinstance(exc, MemoryError):
        return "out of memory"
    return " ".join(str(exc).split())


def _os_message(exc: OSError) -> str:
    if exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return exc.strerror or str(exc)


def _names_a_file(output: str) -> bool:
    """Whether OUT names a point-cloud file (a known extension, not an existing directory)."""
    if os.path.isdir(output):
        return False
    try:
        fileio.format_of(output)
    except ValueError:
        return False
    return True


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``nglo-rt estimate`` with ``argv`` (default ``sys.argv[2:]``); returns the exit code."""
    argv = list(sys.argv[2:] if argv is None else argv)

    def error(message: str) -> None:
        sys.stderr.write(f"nglo-rt: error: {message}\n")

    parser = _parser()
    try:
        args = parser.parse_args(_join_values(argv))
        args.orient = "auto" if args.orient is None else args.orient
        if args.confidence and not args.refine:  # the confidence is GVO's verdict on its normals
            parser.error("--confidence needs the GVO refinement: drop --no-refine")
        many = len(args.input) > 1 or args.dask is not None or args.workers is not None
        if many:  # several inputs into a directory: nglo_rt.batch
            from . import batch

            batch.check_cli_args(args, parser.error)
        # One input with --dask and an output file: its tiles as tasks (nglo_rt.dask)
        one_on_dask = len(args.input) == 1 and args.dask is not None and _names_a_file(args.output)
        if one_on_dask or not many:
            args.input, many = args.input[0], False
    except _UsageError as exc:
        error(str(exc))
        return 2
    tty = getattr(sys.stderr, "isatty", lambda: False)()
    progress = Progress(sys.stderr, enabled=tty and not args.quiet, quiet=args.quiet)
    try:
        if many:
            return batch.cli_run(args, progress)
        if one_on_dask:
            from .dask import ClusterEstimator, _need_dask

            try:
                _need_dask()
            except ImportError as exc:
                error(f"--dask: {exc}")
                return 1
            _run(args, progress, ClusterEstimator(
                client=args.dask or None, n_workers=args.workers, num_threads=args.threads or 1,
                seed=args.seed, refine=args.refine))
        else:
            _run(args, progress)
    except (ValueError, OSError, MemoryError) as exc:  # CloudFileError, the library's validation
        error(error_line(exc))
    except KeyboardInterrupt:
        error("interrupted")
        return 130
    else:
        return 0
    return 1
