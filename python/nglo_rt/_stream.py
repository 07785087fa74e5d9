"""Streamed files for ``nglo-rt estimate``: the input's records are never all held in memory.

:func:`open_streamed` reads only what the estimate needs, a chunk at a time: x, y, z as float64
(and the ``--sensor-dims`` attributes). :meth:`Streamed.write` then writes the output by reading
the input's records again, a chunk at a time, with the new attributes (``nx ny nz``, and
``confidence``) added exactly as :func:`fileio.write_cloud` adds them to a whole cloud: the same
bytes. It applies to LAS/LAZ to LAS/LAZ (laspy's chunked reader and writer), binary PLY to binary
PLY and NPY to NPY (memory maps, one chunk mapped at a time); other pairs, and the rare layouts
named in :func:`open_streamed`, take the whole-cloud path of :mod:`fileio`.

Given a :class:`~nglo_rt._spill.Spill`, a cloud of more than its ``above`` points has its
coordinates (and sensors) written to temporary files as they are read and memory-mapped, not
held in memory: the out-of-core estimate (``Streamed.spilled``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator

import numpy as np

from . import fileio
from ._spill import Spill
from ._ply_elements import stamp_of
from .fileio import CloudFileError, PointCloud, _fail, _first_line

CHUNK = 1_000_000  # points a chunk (a multiple of LAZ's 50,000-point chunks)
ENABLED = True  # tests switch it off to compare with the whole-cloud path


@dataclass
class Streamed:
    """A cloud whose records stay in the file: its coordinates, and how to write it again."""

    path: Path
    points: np.ndarray  # (N, 3) float64 (a read-only memory map when spilled)
    attribute_names: list[str]
    sensors: np.ndarray | None = None  # (N, 3) float64 when sensor_dims were asked for
    notes: list[str] = field(default_factory=list)
    # (output file, its path, the new attributes) -> notes: writes the whole output
    _write: Callable[[BinaryIO, Path, dict[str, np.ndarray]], list[str]] | None = None

    @property
    def spilled(self) -> bool:
        """Whether the coordinates are in a spill file (memory-mapped) rather than memory."""
        return isinstance(self.points, np.memmap)

    def write(self, output: str | os.PathLike, new: dict[str, np.ndarray]) -> list[str]:
        """Write ``output`` atomically: the input's records, a chunk at a time, with ``new``
        (name -> (N,) values, in order) added before the input's other attributes, as
        :func:`fileio.write_cloud` would; returns its notes."""
        return fileio.write_atomically(output, lambda f, path: self._write(f, path, new))


def open_streamed(path: str | os.PathLike, output: str | os.PathLike, new_names: list[str],
                  sensor_dims: tuple[str, str, str] | None, *, ascii: bool = False,
                  spill: Spill | None = None) -> Streamed | None:
    """The input read for streaming, or ``None`` where the whole-cloud path applies: another
    output format, ASCII input or output, a Fortran-ordered or long double NPY, a LAS input
    whose existing ``nx ny nz`` (or ``confidence``) is not a plain float extra dimension, or
    whose extra dimension is named x, y or z. ``new_names``: the attributes the output adds
    (they replace the input's of those names). ``spill``: where a cloud of more than ``spill.above`` points keeps its coordinates
    and sensors (files, memory-mapped). Raises CloudFileError as :func:`fileio.read_cloud`
    would."""
    if not ENABLED:
        return None
    fmt, out_fmt = fileio.format_of(path), fileio.format_of(output)
    if fmt != out_fmt or fmt == "xyz":
        return None
    path = Path(path)
    try:
        if not path.is_file():
            return None  # read_cloud gives its error
        if fmt == "las":
            return _open_las(path, new_names, sensor_dims, spill)
        if fmt == "ply":
            return None if ascii else _open_ply(path, new_names, sensor_dims, spill)
        return _open_npy(path, sensor_dims, spill)
    except OSError as exc:
        raise _fail(path, exc.strerror or _first_line(exc)) from None


def _check_sensor_names(path: Path, names: list[str], sensor_dims) -> None:
    """The command line's error for a --sensor-dims name the input lacks, before any reading."""
    if sensor_dims is None:
        return
    missing = [n for n in sensor_dims if n not in names]
    if missing:
        have = ", ".join(names) or "none"
        raise CloudFileError(f"{path}: --sensor-dims: no per-point attribute {missing[0]!r}; "
                             f"the attributes are: {have}")


def _ranges(count: int) -> Iterator[tuple[int, int]]:
    for start in range(0, count, CHUNK):
        yield start, min(start + CHUNK, count)


class _Rows:
    """An (N, 3) float64 array filled in order, a chunk at a time: in memory (``preallocate``:
    one array, else the chunks joined at the end), or in a spill file when ``spill`` takes a
    cloud of ``count`` points (then memory-mapped once complete)."""

    def __init__(self, count: int, spill: Spill | None, name: str, *, preallocate: bool = True):
        self._file = spill.rows(name, count) if spill is not None and spill.wants(count) else None
        self._array = np.empty((count, 3)) if self._file is None and preallocate else None
        self._parts: list[np.ndarray] = []
        self._done = 0

    def put(self, block: np.ndarray) -> None:
        if self._file is not None:
            self._file.put(block)
        elif self._array is not None:
            self._array[self._done:self._done + len(block)] = block
        else:
            self._parts.append(np.asarray(block, dtype=np.float64))
        self._done += len(block)

    def array(self) -> np.ndarray:
        if self._file is not None:
            return self._file.mapped()
        if self._array is not None:
            return self._array
        return np.concatenate(self._parts) if len(self._parts) != 1 else self._parts[0]


# ---------------------------------------------------------------------------------------- LAS

def _open_las(path: Path, new_names: list[str], sensor_dims, spill: Spill | None
              ) -> Streamed | None:
    laspy = fileio._laspy(path, "reading")
    fileio._check_las_vlr_counts(path)
    try:
        with laspy.open(path, laz_backend=fileio._laz_reader_backend(laspy)) as reader:
            header = reader.header
            fileio._check_las_count(path, header)
            fmt = header.point_format
            dims = {d.name: d for d in fmt.dimensions}
            if {"x", "y", "z"} & dims.keys():
                return None  # the whole-cloud path says why LAS cannot be written
            for name in new_names:
                d = dims.get(name)
                if d is not None and (d.is_standard or d.kind.name != "FloatingPoint"
                                      or d.num_elements != 1 or d.scales is not None
                                      or d.offsets is not None):
                    return None  # replaced by another type, with a note: whole-cloud path
            names = [n for n in fmt.dimension_names
                     if n not in ("X", "Y", "Z") and dims[n].num_elements == 1]
            _check_sensor_names(path, names, sensor_dims)  # a missing name fails first
            count = header.point_count
            # A compressed file's count is not bounded by its size: no array of it up front.
            point_rows = _Rows(count, spill, "points",
                               preallocate=not header.are_points_compressed)
            sensor_rows = None if sensor_dims is None else _Rows(count, spill, "sensors",
                                                                  preallocate=False)
            done = 0
            for chunk in reader.chunk_iterator(CHUNK):
                m = min(len(chunk), count - done)
                point_rows.put(np.column_stack([np.asarray(chunk.x)[:m],
                                                np.asarray(chunk.y)[:m], np.asarray(chunk.z)[:m]]))
                if sensor_rows is not None:
                    sensor_rows.put(np.column_stack(
                        [np.asarray(chunk[n], dtype=np.float64)[:m] for n in sensor_dims]))
                done += m
                if done == count:
                    break
            if done < count:
                raise _fail(path, f"truncated LAS file: {done} of {count} points present")
        unkept = fileio._keep_raw_records(laspy, path, header)
    except (OSError, CloudFileError, KeyboardInterrupt, SystemExit):
        raise
    except BaseException as exc:  # as fileio._read_las: laspy's and lazrs's assorted errors
        raise _fail(path, f"unreadable LAS file ({_first_line(exc)})") from None
    points = point_rows.array()
    sensors = None if sensor_rows is None else sensor_rows.array()

    def write(f: BinaryIO, out: Path, new: dict[str, np.ndarray]) -> list[str]:
        return _write_las(laspy, path, header, unkept, f, out, new)

    return Streamed(path, points, names, sensors, [], write)


def _write_las(laspy: Any, path: Path, header: Any, unkept: list[str], f: BinaryIO, out: Path,
               new: dict[str, np.ndarray]) -> list[str]:
    """fileio._write_las on the input's records, a chunk at a time: the header copied, the new
    dimensions added as float32 extra bytes (or written into the input's float extra dimension
    of that name), the records copied field by field, the EVLRs after the points."""
    out_header = header.copy()
    have = set(out_header.point_format.dimension_names)
    extras = [n for n in new if n not in have]
    try:
        if extras:
            out_header.add_extra_dims([laspy.ExtraBytesParams(n, type=fileio._las_type(new[n].dtype))
                                       for n in extras])
        out_fmt = out_header.point_format
        count = len(next(iter(new.values())))
        with laspy.open(path, laz_backend=fileio._laz_reader_backend(laspy)) as reader:
            if reader.header.point_count != count:
                raise _fail(path, "changed while it was being estimated: its point count is "
                                  f"now {reader.header.point_count}, was {count}")

            def chunks():
                done = 0
                for chunk in reader.chunk_iterator(CHUNK):
                    m = min(len(chunk), count - done)
                    src = chunk.array[:m]
                    rec = laspy.PackedPointRecord.zeros(m, out_fmt)
                    dst = rec.array
                    for name in src.dtype.names:  # every raw field, bit fields included
                        dst[name] = src[name]
                    for name, values in new.items():
                        dst[name] = values[done:done + m].astype(dst.dtype[name])
                    yield rec
                    done += m
                    if done == count:
                        return
                raise _fail(path, f"truncated LAS file: {done} of {count} points present (it "
                                  "changed while it was being estimated)")

            fileio.write_las_records(laspy, f, out_header, chunks(), out.suffix.lower() == ".laz")
    except (OSError, CloudFileError, KeyboardInterrupt, SystemExit):
        raise
    except BaseException as exc:  # a damaged input met again, or what LAS cannot hold
        raise _fail(out, f"cannot write LAS ({_first_line(exc)})") from None
    return list(unkept)


# ---------------------------------------------------------------------------------------- PLY

def _open_ply(path: Path, new_names: list[str], sensor_dims, spill: Spill | None
              ) -> Streamed | None:
    with open(path, "rb") as f:
        fmt, elements, _, comments = fileio._read_ply_header(f, path)
        endian = fileio._PLY_ENDIAN[fmt]
        names = [el.name for el in elements]
        if endian is None or "vertex" not in names:
            return None  # ASCII, or the whole-cloud reader's error
        vertex = elements[names.index("vertex")]
        props = [p for p, _, _ in vertex.props]
        if (not {"x", "y", "z"} <= set(props) or len(set(props)) != len(props)
                or any(c is not None for _, _, c in vertex.props) or vertex.count == 0):
            return None  # the whole-cloud reader's error
        blocks, start, notes = fileio._binary_blocks(f, path, fmt, elements, vertex,
                                                     stamp_of(path))
        size = os.fstat(f.fileno()).st_size
    dtype = np.dtype([(p, endian + code) for p, code, _ in vertex.props])
    left = max(size - start, 0)
    if left < vertex.count * dtype.itemsize:  # as fileio._read_ply
        raise _fail(path, f"truncated PLY file: {left // dtype.itemsize} of {vertex.count} "
                          "vertices present")
    codes = {p: code for p, code, _ in vertex.props}
    attr_names = [p for p in props if p not in ("x", "y", "z")]
    coord = np.dtype(np.float32 if codes["x"] == "f4" else np.float64)
    count = vertex.count

    def rows(lo: int, hi: int) -> np.ndarray:  # one chunk mapped, read, unmapped
        mm = np.memmap(path, dtype, mode="r", offset=start + lo * dtype.itemsize,
                       shape=(hi - lo,))
        try:
            return {p: np.array(mm[p]).astype(codes[p]) for p in props}  # native order
        finally:
            del mm

    _check_sensor_names(path, attr_names, sensor_dims)
    point_rows = _Rows(count, spill, "points")
    sensor_rows = None if sensor_dims is None else _Rows(count, spill, "sensors")
    for lo, hi in _ranges(count):
        cols = rows(lo, hi)
        point_rows.put(np.column_stack([cols[c].astype(np.float64) for c in "xyz"]))
        if sensor_rows is not None:
            sensor_rows.put(np.column_stack([cols[n].astype(np.float64) for n in sensor_dims]))
    points = point_rows.array()
    sensor = None if sensor_rows is None else sensor_rows.array()

    def write(f: BinaryIO, out: Path, new: dict[str, np.ndarray]) -> list[str]:
        for lo, hi in _ranges(count):
            cols = rows(lo, hi)
            pts = np.column_stack([cols[c].astype(np.float64) for c in "xyz"])
            attributes = {k: v[lo:hi] for k, v in new.items()}
            attributes.update((k, cols[k]) for k in attr_names if k not in new)
            part = PointCloud(pts, attributes, coord, comments=comments, ply_elements=blocks)
            fileio._write_ply_part(f, part, count, lo == 0)
        fileio._write_ply_elements(f, part, False, False)
        return []

    return Streamed(path, points, attr_names, sensor, notes, write)


# ---------------------------------------------------------------------------------------- NPY

def _open_npy(path: Path, sensor_dims, spill: Spill | None) -> Streamed | None:
    with open(path, "rb") as f:
        if f.read(6) != b"\x93NUMPY":
            return None  # the whole-cloud reader's error
    try:  # the header and the size checked as fileio._read_npy does
        a = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception:
        return None  # the whole-cloud reader names the problem
    if (not isinstance(a, np.memmap) or a.dtype.kind not in "iuf" or a.ndim != 2
            or a.shape[1] < 3 or a.shape[0] == 0 or (a.dtype.kind == "f" and a.dtype.itemsize > 8)
            or not a.flags.c_contiguous):
        return None
    dtype, (count, ncols), offset = a.dtype, a.shape, a.offset
    del a
    names = [f"field{i}" for i in range(3, ncols)]
    coord = np.dtype(np.float32 if dtype == np.float32 else np.float64)

    def rows(lo: int, hi: int) -> np.ndarray:
        mm = np.memmap(path, dtype, mode="r", offset=offset + lo * ncols * dtype.itemsize,
                       shape=(hi - lo, ncols))
        try:
            return np.array(mm)
        finally:
            del mm

    _check_sensor_names(path, names, sensor_dims)
    point_rows = _Rows(count, spill, "points")
    sensor_rows = None if sensor_dims is None else _Rows(count, spill, "sensors")
    for lo, hi in _ranges(count):
        r = rows(lo, hi)
        point_rows.put(r[:, :3])
        if sensor_rows is not None:
            sensor_rows.put(r[:, [names.index(n) + 3 for n in sensor_dims]])
    points = point_rows.array()
    sensor = None if sensor_rows is None else sensor_rows.array()

    def write(f: BinaryIO, out: Path, new: dict[str, np.ndarray]) -> list[str]:
        for lo, hi in _ranges(count):
            r = rows(lo, hi)
            attributes = {k: v[lo:hi] for k, v in new.items()}
            attributes.update((n, r[:, i + 3]) for i, n in enumerate(names) if n not in new)
            fileio._write_npy_part(f, PointCloud(np.asarray(r[:, :3], np.float64), attributes,
                                                 coord), count, lo == 0)
        return []

    return Streamed(path, points, names, sensor, [], write)
