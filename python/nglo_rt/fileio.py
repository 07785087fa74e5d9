"""Point-cloud files for the ``nglo-rt estimate`` command: PLY, XYZ/TXT/CSV, NPY and LAS/LAZ.

Only numpy and the standard library are needed; LAS/LAZ use the optional ``laspy`` package,
imported when such a file is met. Every problem with a file's content is raised as
:class:`CloudFileError`, whose message is one line naming the file.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import struct
import tempfile
import tokenize
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Callable

import numpy as np

from ._ply_elements import (ENDIAN, TYPE_NAMES, ElementError, PlyBlock, binary_length,
                            exact_format, stamp_of)

FORMATS = {".ply": "ply", ".xyz": "xyz", ".txt": "xyz", ".csv": "xyz", ".npy": "npy",
           ".las": "las", ".laz": "las"}

_LASPY_HINT = "pip install laspy (and pip install 'laspy[lazrs]' for .laz)"


class CloudFileError(ValueError):
    """A file that cannot be read or written as a point cloud; the message is one line."""


@dataclass
class PointCloud:
    """A cloud and its per-point attributes.

    points : (N, 3) float64 coordinates.
    attributes : name -> (N,) array of any numeric dtype, in file order; x, y, z excluded.
    coord_dtype : the dtype x, y, z had in the file (float32 is written back as float32).
    notes : what reading left out (e.g. PLY faces), to tell the user.
    las : a LAS input's point format, version, scales and offsets, reused when writing LAS.
    comments : a PLY input's ``comment`` and ``obj_info`` header lines, in order, written again
        into PLY output.
    ply_elements : a PLY input's other elements (faces, edges, ...), written again into PLY
        output in their places.
    """

    points: np.ndarray
    attributes: dict[str, np.ndarray] = field(default_factory=dict)
    coord_dtype: np.dtype = field(default_factory=lambda: np.dtype(np.float64))
    notes: list[str] = field(default_factory=list)
    las: dict[str, Any] | None = None
    comments: list[str] = field(default_factory=list)
    ply_elements: list[PlyBlock] = field(default_factory=list)


def _fail(path: Any, message: str) -> CloudFileError:
    return CloudFileError(f"{path}: {message}")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def format_of(path: str | os.PathLike) -> str:
    """``'ply'``, ``'xyz'``, ``'npy'`` or ``'las'`` from the file name's extension."""
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        known = " ".join(FORMATS)
        shown = ext or "(no extension)"
        raise _fail(path, f"unknown point-cloud format {shown!r}; use one of {known}")
    return FORMATS[ext]


def check_writable(path: str | os.PathLike, *, source: str | os.PathLike | None = None) -> None:
    """Fail early (before any long work) if ``path`` cannot or must not be written: unknown
    extension, missing directory, the input file itself (``source``), a write-protected file, a
    dangling symbolic link, or LAS/LAZ without laspy."""
    fmt = format_of(path)
    target = _write_target(Path(path))
    if source is not None and _same_file(target, Path(source)):
        raise _fail(path, f"is the same file as the input {source}; the input is never "
                          "overwritten: write the output to another path")
    if fmt == "las":
        _laspy(Path(path), "writing")


def _same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file: the same resolved path, or (hard links, bind mounts)
    the same device and inode."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return False


def _write_target(path: Path) -> Path:
    """The file a write to ``path`` replaces: a symbolic link is written through (the file it
    points to is replaced, the link stays), like ``cp``. Refuses what ``cp`` without ``-f``
    would not overwrite: a write-protected file, a dangling link; and directories."""
    target = Path(os.path.realpath(path))
    if path.is_symlink() and not target.exists():
        raise _fail(path, f"is a symbolic link to {target}, which does not exist; not writing "
                          "through a dangling link")
    if target.is_dir():
        raise _fail(path, "is a directory")
    if not target.parent.is_dir():
        raise _fail(path, "the output directory does not exist")
    if target.exists() and _write_protected(target):
        mode = stat.S_IMODE(target.stat().st_mode)
        raise _fail(path, f"is write-protected (mode {mode:04o}); not replacing it (make it "
                          "writable or remove it first)")
    return target


def _write_protected(path: Path) -> bool:
    # root passes os.access whatever the mode, so a file without any write bit counts too
    return not os.access(path, os.W_OK) or not path.stat().st_mode & 0o222


def read_cloud(path: str | os.PathLike) -> PointCloud:
    """Read a cloud; the format comes from the extension. Raises CloudFileError (naming the file)
    for every problem, including the operating system's (missing file, I/O error)."""
    readers = {"ply": _read_ply, "xyz": _read_text, "npy": _read_npy, "las": _read_las}
    reader = readers[format_of(path)]
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
        if stat.S_ISDIR(mode):
            raise _fail(path, "is a directory")
        if not stat.S_ISREG(mode):  # a device or pipe has no size to check counts against
            raise _fail(path, f"is not a regular file (it is {_file_kind(mode)})")
        return reader(path)
    except OSError as exc:
        raise _fail(path, exc.strerror or _first_line(exc)) from None


def _file_kind(mode: int) -> str:
    kinds = [(stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
             (stat.S_ISFIFO, "a pipe"), (stat.S_ISSOCK, "a socket")]
    return next((name for test, name in kinds if test(mode)), "not a plain file")


def write_cloud(path: str | os.PathLike, cloud: PointCloud, *, ascii: bool = False) -> list[str]:
    """Write ``cloud`` (x y z, then its attributes in order) to ``path``; returns notes.

    The data goes to a temporary file in the target's directory that replaces the target only
    once complete, so a failure never leaves a half-written file nor clobbers an existing one.
    A symbolic link is written through; a write-protected file is refused; a replaced file keeps
    its permission bits. ``ascii`` selects ASCII rather than binary little-endian PLY.
    """
    fmt = format_of(path)

    def body(f: BinaryIO, path: Path) -> list[str]:
        if fmt == "ply":
            return _write_ply(f, cloud, ascii)
        if fmt == "xyz":
            return _write_text(f, cloud, "," if path.suffix.lower() == ".csv" else " ")
        if fmt == "npy":
            return _write_npy(f, cloud)
        return _write_las(f, cloud, path)

    notes = write_atomically(path, body)
    if fmt != "las":
        notes += _las_losses(cloud, Path(path))
    if fmt != "ply" and cloud.comments:
        notes.append(f"the input's {len(cloud.comments)} PLY comment/obj_info line(s) are not "
                     f"kept in {Path(path).suffix.lower()} output; write .ply to keep them")
    if fmt != "ply":
        notes += [f"the input's PLY element '{b.name}' ({b.count} items) is not kept in "
                  f"{Path(path).suffix.lower()} output; write .ply to keep it"
                  for b in cloud.ply_elements]
    return notes


def write_atomically(path: str | os.PathLike,
                     body: Callable[[BinaryIO, Path], list[str]]) -> list[str]:
    """Run ``body(file, path)`` on a temporary file in the target's directory, then flush it to
    disk and rename it over the target (write_cloud's rules: a symbolic link written through, a
    write-protected file refused, the permission bits kept); on any failure the temporary file
    is removed and an existing target is left as it was. Returns ``body``'s notes."""
    path = Path(path)
    target = _write_target(path)
    mode = stat.S_IMODE(target.stat().st_mode) if target.exists() else _default_mode()
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            notes = body(f, path)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # mkstemp makes the file 0600
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return notes


def _default_mode() -> int:
    """The permission bits a newly created file gets (0666 less the umask)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


# ---------------------------------------------------------------- text tables (XYZ, ASCII PLY)

def _parse_table(lines: list[str], path: Path, first_line: int, delimiter: str | None,
                 comments: str | None) -> np.ndarray:
    """(rows, columns) float64 from text lines; blank lines (and comments) are skipped."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # loadtxt warns on empty input; callers check the size
        try:
            table = np.loadtxt(lines, dtype=np.float64, delimiter=delimiter, comments=comments,
                               ndmin=2)
        except ValueError:
            table = None
    if table is not None:
        _refuse_overflow(table, lines, path, first_line, delimiter, comments)
        return table
    # The fast parser failed: scan again only to name the first bad line.
    ncols = None
    for number, line in enumerate(lines, first_line):
        fields = _split(line, delimiter, comments)
        if not fields:
            continue
        if ncols is None:
            ncols = len(fields)
        elif len(fields) != ncols:
            raise _fail(path, f"line {number}: {len(fields)} columns where earlier lines have "
                              f"{ncols}")
        for token in fields:
            try:
                float(token)
            except ValueError:
                raise _fail(path, f"line {number}: {token[:40]!r} is not a number") from None
    raise _fail(path, "could not parse the numeric columns")


_NON_FINITE = {"inf", "+inf", "-inf", "infinity", "+infinity", "-infinity", "nan", "+nan", "-nan"}


def _refuse_overflow(table: np.ndarray, lines: list[str], path: Path, first_line: int,
                     delimiter: str | None, comments: str | None) -> None:
    """A number beyond float64's range (``1e400``) parses as inf without complaint: name it.
    Only a written ``inf`` or ``nan`` may become one."""
    bad_rows = np.flatnonzero(~np.isfinite(table).all(axis=1))
    if bad_rows.size == 0:
        return
    bad, last, row = set(bad_rows.tolist()), int(bad_rows[-1]), -1
    for number, line in enumerate(lines, first_line):
        fields = _split(line, delimiter, comments)
        if not fields:
            continue  # loadtxt skips blank and comment lines too
        row += 1
        if row in bad:
            for token in fields:
                if token.lower() not in _NON_FINITE and not np.isfinite(float(token)):
                    raise _fail(path, f"line {number}: {token[:40]!r} is beyond the range of "
                                      "float64 numbers")
        if row >= last:
            return


def _split(line: str, delimiter: str | None, comments: str | None = "#") -> list[str]:
    if comments:
        line = line.split(comments, 1)[0]
    if not line.strip():
        return []
    return [t.strip() for t in line.split(delimiter)]


def _is_number(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_MAX_LINE = 1 << 20  # a text line longer than this holds no x y z row (a binary file, say)


def _read_text(path: Path) -> PointCloud:
    """Columns x y z [extra ...], whitespace- or comma-separated, ``#`` comments allowed.

    Extra columns are named from a header (``# x y z intensity`` or a first line of names) when
    it has one name per column, else ``field3``, ``field4``, ... by column index.
    """
    with open(path, "rb") as f:
        head = f.read(_MAX_LINE + 1)  # a huge file without newlines fails before it is read
        if len(head) > _MAX_LINE and not re.search(b"[\r\n]", head):
            raise _fail(path, f"line 1 is over {_MAX_LINE} bytes long: not a text point table")
        raw = head + f.read()
    try:
        lines = raw.decode("utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise _fail(path, "not a text file (it is not UTF-8)") from None
    del raw
    long = next((i for i, line in enumerate(lines) if len(line) > _MAX_LINE), None)
    if long is not None:
        raise _fail(path, f"line {long + 1} is over {_MAX_LINE} characters long: not a text "
                          "point table")
    header, start = None, 0
    for start, line in enumerate(lines):
        stripped = line.strip()
        if stripped.startswith("#"):
            words = re.split(r"[,\s]+", stripped[1:].strip())
            if [w.lower() for w in words[:3]] == ["x", "y", "z"]:
                header = words
        elif stripped:
            break
    else:
        raise _fail(path, "no points in the file")
    delimiter = "," if "," in lines[start].split("#", 1)[0] else None
    first = _split(lines[start], delimiter)
    if not all(_is_number(t) for t in first):  # a line of column names, as CSV files have
        header, start = first, start + 1
    table = _parse_table(lines[start:], path, start + 1, delimiter, "#")
    if table.size == 0:
        raise _fail(path, "no points in the file")
    if table.shape[1] < 3:
        raise _fail(path, f"{table.shape[1]} column(s); at least 3 (x y z) are needed")
    names = [f"field{i}" for i in range(table.shape[1])]
    if (header and len(header) == table.shape[1] and len(set(header)) == len(header)
            and all(_NAME.fullmatch(h) for h in header)
            and not {"x", "y", "z"} & set(header[3:])):
        names = header
    attributes = {name: table[:, i].copy() for i, name in enumerate(names) if i >= 3}
    return PointCloud(np.ascontiguousarray(table[:, :3]), attributes)


def _text_formats(columns: list[tuple[str, np.ndarray]]) -> list[str]:
    """printf formats that write each column's values back exactly."""
    return [exact_format(a.dtype) for _, a in columns]


def _columns(cloud: PointCloud) -> list[tuple[str, np.ndarray]]:
    cd = cloud.coord_dtype
    cols = [(n, cloud.points[:, i].astype(cd)) for i, n in enumerate("xyz")]
    # PLY and text headers are whitespace-separated; LAS names may hold spaces
    return cols + [(re.sub(r"\s+", "_", n), np.asarray(a)) for n, a in cloud.attributes.items()]


def _write_rows(f: BinaryIO, columns: list[tuple[str, np.ndarray]], delimiter: str) -> None:
    table = np.column_stack([a.astype(np.float64) for _, a in columns])
    np.savetxt(f, table, fmt=_text_formats(columns), delimiter=delimiter)


def _write_text(f: BinaryIO, cloud: PointCloud, delimiter: str) -> list[str]:
    columns = _columns(cloud)
    names = delimiter.join(n for n, _ in columns)
    # A '#' header keeps plain readers (np.loadtxt) working; CSV takes a bare line of names.
    f.write(((names if delimiter == "," else "# " + names) + "\n").encode("utf-8"))
    _write_rows(f, columns, delimiter)
    return []


# ---------------------------------------------------------------------------------------- PLY

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}
_PLY_NAMES = TYPE_NAMES  # type code -> the PLY name written
_PLY_ENDIAN = {**ENDIAN, "ascii": None}


@dataclass
class _Element:
    name: str
    count: int
    # (name, value type code, list-count type code or None for a scalar)
    props: list[tuple[str, str, str | None]] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)  # its header lines (the words as spelled)


def _read_ply_header(f: BinaryIO, path: Path) -> tuple[str, list[_Element], int, list[str]]:
    """(format, elements, header line count, comment and obj_info lines), leaving ``f`` at the
    first data byte."""
    if f.readline(16).rstrip(b"\r\n") != b"ply":
        raise _fail(path, "not a PLY file (it does not start with 'ply')")
    fmt, elements, lines, comments = None, [], 1, []
    while True:
        raw = f.readline(4096)
        lines += 1
        if not raw:
            raise _fail(path, "truncated PLY header (no end_header line)")
        if not raw.endswith(b"\n"):
            raise _fail(path, f"PLY header line {lines} is too long or unterminated")
        try:
            words = raw.decode("ascii").split()
        except UnicodeDecodeError:
            raise _fail(path, f"PLY header line {lines} is not text") from None
        key = words[0] if words else ""
        if key == "end_header":
            break
        if key in ("comment", "obj_info"):
            comments.append(raw.decode("ascii").rstrip("\r\n"))
            continue
        if key == "":
            continue
        if key == "format" and len(words) == 3 and words[1] in _PLY_ENDIAN:
            fmt = words[1]
        elif key == "element" and len(words) == 3 and words[2].isdigit():
            elements.append(_Element(words[1], int(words[2]), lines=[" ".join(words)]))
        elif key == "property" and elements and len(words) == 3 and words[1] in _PLY_TYPES:
            elements[-1].props.append((words[2], _PLY_TYPES[words[1]], None))
            elements[-1].lines.append(" ".join(words))
        elif (key == "property" and elements and len(words) == 5 and words[1] == "list"
              and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES):
            if np.dtype(_PLY_TYPES[words[2]]).kind not in "iu":
                raise _fail(path, f"PLY header line {lines}: a list's length type must be an "
                                  f"integer type, not {words[2]}")
            elements[-1].props.append((words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]]))
            elements[-1].lines.append(" ".join(words))
        else:
            raise _fail(path, f"PLY header line {lines} not understood: {' '.join(words)[:60]!r}")
    if fmt is None:
        raise _fail(path, "PLY header has no format line")
    return fmt, elements, lines, comments


def _block(el: _Element, fmt: str, path: Path, offset: int, length: int, before: bool,
           stamp: tuple[int, int]) -> PlyBlock:
    return PlyBlock(el.name, el.count, tuple(el.props), tuple(el.lines), fmt, path, offset,
                    length, before, stamp)


def _dropped(elements: list[_Element]) -> list[str]:
    return [f"dropped PLY element '{el.name}' ({el.count} items): its data is cut short or "
            "malformed" for el in elements]


def _binary_blocks(f: BinaryIO, path: Path, fmt: str, elements: list[_Element],
                   vertex: _Element, stamp: tuple[int, int]
                   ) -> tuple[list[PlyBlock], int, list[str]]:
    """A binary PLY's other elements as blocks, the offset of the vertex data and notes (on
    elements after the vertices whose data is cut short or malformed); ``f`` is at the first
    data byte and is left at the vertex data."""
    endian = _PLY_ENDIAN[fmt]
    item = sum(np.dtype(code).itemsize for _, code, _ in vertex.props)
    vertex_size = vertex.count * item
    blocks, notes, at = [], [], elements.index(vertex)
    for i, el in enumerate(elements):
        if i == at:
            vertex_start = f.tell()
            left = max(os.fstat(f.fileno()).st_size - vertex_start, 0)
            if left < vertex_size:  # before the seek: a bogus count must not overflow it
                raise _fail(path, f"truncated PLY file: {left // max(item, 1)} of "
                                  f"{vertex.count} vertices present")
            f.seek(vertex_start + vertex_size)
            continue
        offset = f.tell()
        length = binary_length(f, el.props, el.count, endian)
        if length is None:
            if i < at:
                raise _fail(path, f"truncated PLY file: the element '{el.name}' before the "
                                  "vertices is cut short or malformed")
            notes = _dropped(elements[i:])
            break
        blocks.append(_block(el, fmt, path, offset, length, i < at, stamp))
        f.seek(offset + length)
    f.seek(vertex_start)
    return blocks, vertex_start, notes


def _text_lines(f: BinaryIO, count: int) -> bool:
    """Move past ``count`` lines; False when the file ends first."""
    for _ in range(count):
        if not f.readline():
            return False
    return True


def _read_ply(path: Path) -> PointCloud:
    """The ``vertex`` element of a PLY file (ASCII, binary little or big endian).

    Every scalar vertex property other than x y z becomes an attribute, keeping its type; other
    elements (faces, edges, ...) are kept as :class:`PlyBlock` s, to be written again (one whose
    data is cut short or malformed is dropped with a note).
    """
    with open(path, "rb") as f:
        fmt, elements, header_lines, comments = _read_ply_header(f, path)
        names = [el.name for el in elements]
        if "vertex" not in names:
            raise _fail(path, "PLY file has no 'vertex' element")
        vertex = elements[names.index("vertex")]
        props = [p for p, _, _ in vertex.props]
        if not {"x", "y", "z"} <= set(props):
            raise _fail(path, "PLY vertex element lacks x, y or z properties")
        if any(count is not None for _, _, count in vertex.props):
            raise _fail(path, "PLY vertex element has list properties, which are not supported")
        if len(set(props)) != len(props):
            raise _fail(path, "PLY vertex element has duplicate property names")
        if vertex.count == 0:
            raise _fail(path, "no points in the file")
        at = names.index("vertex")
        endian = _PLY_ENDIAN[fmt]
        stamp = stamp_of(path)
        blocks, notes = [], []
        if endian is None:
            line = header_lines
            for el in elements[:at]:  # one item per line in ASCII PLY
                offset = f.tell()
                _text_lines(f, el.count)  # truncated: the vertex lines below will say so
                blocks.append(_block(el, fmt, path, offset, f.tell() - offset, True, stamp))
                line += el.count
            rows = []
            for _ in range(vertex.count):  # a loop that stops at the end of a truncated file
                row = f.readline()
                if not row:
                    raise _fail(path, f"truncated PLY file: {len(rows)} of {vertex.count} "
                                      "vertex lines present")
                rows.append(row)
            try:
                text = b"".join(rows).decode("ascii").splitlines()
            except UnicodeDecodeError:
                raise _fail(path, "PLY ASCII vertex data is not text") from None
            table = _parse_table(text, path, line + 1, None, None)
            if table.shape != (vertex.count, len(props)):
                raise _fail(path, f"PLY ASCII vertex lines should have {len(props)} values each")
            columns = {p: _ply_values(table[:, i], code, p, path)
                       for i, (p, code, _) in enumerate(vertex.props)}
            for i, el in enumerate(elements[at + 1:]):
                offset = f.tell()
                if not _text_lines(f, el.count):
                    notes = _dropped(elements[at + 1 + i:])
                    break
                blocks.append(_block(el, fmt, path, offset, f.tell() - offset, False, stamp))
        else:
            blocks, _, notes = _binary_blocks(f, path, fmt, elements, vertex, stamp)
            dtype = np.dtype([(p, endian + code) for p, code, _ in vertex.props])
            size = vertex.count * dtype.itemsize
            left = max(os.fstat(f.fileno()).st_size - f.tell(), 0)
            if left < size:  # checked first: a bogus count must not become a huge read
                raise _fail(path, f"truncated PLY file: {left // dtype.itemsize} of "
                                  f"{vertex.count} vertices present")
            data = np.frombuffer(f.read(size), dtype)
            columns = {p: data[p].astype(code) for p, code, _ in vertex.props}  # native order
    points = np.column_stack([columns.pop(c).astype(np.float64) for c in "xyz"])
    xtype = dict((p, code) for p, code, _ in vertex.props)["x"]
    return PointCloud(points, columns, np.dtype(np.float32 if xtype == "f4" else np.float64),
                      notes, comments=comments, ply_elements=blocks)


def _ply_values(values: np.ndarray, code: str, name: str, path: Path) -> np.ndarray:
    """ASCII PLY values as their property's type; a value the type cannot hold is an error
    (a cast would warn and wrap or become inf)."""
    dtype = np.dtype(code)
    if dtype.kind == "f":
        bad = np.isfinite(values) & (np.abs(values) > np.finfo(dtype).max)
    else:
        info = np.iinfo(dtype)
        bad = ~np.isfinite(values) | (values < info.min) | (values > info.max)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise _fail(path, f"PLY vertex {i}: {name} = {float(values[i])!r} does not fit its type "
                          f"{_PLY_NAMES[code]}")
    return values.astype(dtype)


def _ply_code(dtype: np.dtype) -> str:
    """The PLY type a numpy dtype is stored as (PLY has no 64-bit integers or booleans)."""
    if dtype.kind == "b":
        return "u1"
    code = f"{dtype.kind}{dtype.itemsize}"
    if code in _PLY_NAMES:
        return code
    return "f4" if dtype.kind == "f" and dtype.itemsize < 4 else "f8"


_WRITTEN_BY = "comment written by nglo-rt"


def _write_ply(f: BinaryIO, cloud: PointCloud, ascii: bool) -> list[str]:
    _write_ply_part(f, cloud, len(cloud.points), True, ascii)
    _write_ply_elements(f, cloud, False, ascii)
    return []


def _write_ply_part(f: BinaryIO, cloud: PointCloud, count: int, header: bool,
                    ascii: bool = False) -> None:
    """Rows of a PLY file of ``count`` vertices, after its header and the elements that come
    before the vertices when ``header`` (the streamed writer gives the cloud a chunk at a time,
    with the same columns each time; :func:`_write_ply_elements` writes those after)."""
    columns = [(n, a.astype(_ply_code(a.dtype))) for n, a in _columns(cloud)]
    if header:
        lines = ["ply", f"format {'ascii' if ascii else 'binary_little_endian'} 1.0",
                 *cloud.comments]
        if _WRITTEN_BY not in cloud.comments:
            lines.append(_WRITTEN_BY)
        lines += [line for b in cloud.ply_elements if b.before_vertex for line in b.header]
        lines.append(f"element vertex {count}")
        lines += [f"property {_PLY_NAMES[_ply_code(a.dtype)]} {n}" for n, a in columns]
        lines += [line for b in cloud.ply_elements if not b.before_vertex for line in b.header]
        f.write(("\n".join(lines) + "\nend_header\n").encode("ascii"))
        _write_ply_elements(f, cloud, True, ascii)
    if ascii:
        _write_rows(f, columns, " ")
    else:
        records = np.empty(len(cloud.points), [(n, "<" + _ply_code(a.dtype)) for n, a in columns])
        for n, a in columns:
            records[n] = a
        f.write(records.tobytes())


def _write_ply_elements(f: BinaryIO, cloud: PointCloud, before: bool, ascii: bool) -> None:
    """The data of the input's other elements that come before (or after) the vertices."""
    for block in cloud.ply_elements:
        if block.before_vertex == before:
            try:
                block.write(f, "ascii" if ascii else "binary_little_endian")
            except ElementError as exc:
                raise _fail(block.source, str(exc)) from None


# ---------------------------------------------------------------------------------------- NPY

def _read_npy(path: Path) -> PointCloud:
    """An (N, 3) or (N, >=3) numeric array; columns after x y z become ``field3``, ..."""
    with open(path, "rb") as f:
        if f.read(6) != b"\x93NUMPY":
            raise _fail(path, "not a .npy file")
    try:  # mapped then copied: a truncated file fails here instead of allocating its claimed size
        a = np.array(np.load(path, mmap_mode="r", allow_pickle=False))
    except (ValueError, OSError, EOFError, SyntaxError, tokenize.TokenError, OverflowError,
            MemoryError) as exc:  # bad header (a shape beyond any size: OverflowError)
        raise _fail(path, f"unreadable or truncated .npy file ({_first_line(exc)})") from None
    if a.dtype.kind not in "iuf":
        raise _fail(path, f"the array must be numeric (integer or float), got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] < 3:
        raise _fail(path, f"the array must have shape (N, 3) or (N, >=3), got {a.shape}")
    if a.shape[0] == 0:
        raise _fail(path, "no points in the file")
    if a.dtype.kind == "f" and a.dtype.itemsize > 8:  # long double: float64 is what we compute in
        a = _to_float64(a, path)
    attributes = {f"field{i}": np.ascontiguousarray(a[:, i]) for i in range(3, a.shape[1])}
    coord = np.dtype(np.float32 if a.dtype == np.float32 else np.float64)
    return PointCloud(np.ascontiguousarray(a[:, :3], dtype=np.float64), attributes, coord)


def _to_float64(a: np.ndarray, path: Path) -> np.ndarray:
    """A wider float array as float64; a value beyond float64's range is an error (the cast
    alone would warn and give inf)."""
    with np.errstate(over="ignore"):
        b = a.astype(np.float64)
    bad = np.isfinite(a) & ~np.isfinite(b)
    if bad.any():
        row, col = (int(i[0]) for i in np.nonzero(bad))
        raise _fail(path, f"row {row}, column {col}: {str(a[row, col])} is beyond the range of "
                          "float64 numbers")
    return b


class _Writer:
    """Only ``write``: makes numpy write in chunks through Python's file, keeping its errors."""

    def __init__(self, f: BinaryIO):
        self.write = f.write


def _write_npy(f: BinaryIO, cloud: PointCloud) -> list[str]:
    columns = _columns(cloud)
    # The narrowest float holding every column exactly (float32 only for float32 clouds).
    dtype = np.result_type(np.float32, *[a.dtype for _, a in columns])
    # Through a plain writer: numpy's tofile (used for real files) loses the OSError's errno, so
    # a full disk would not say "No space left on device".
    np.save(_Writer(f), np.column_stack([a.astype(dtype) for _, a in columns]), allow_pickle=False)
    return []


def _write_npy_part(f: BinaryIO, cloud: PointCloud, count: int, header: bool) -> None:
    """Rows of the .npy file _write_npy writes for a cloud of ``count`` points, after its header
    when ``header`` (the streamed writer gives the cloud a chunk at a time)."""
    columns = _columns(cloud)
    dtype = np.result_type(np.float32, *[a.dtype for _, a in columns])
    if header:  # np.save's header (version 1.0: it always fits)
        np.lib.format.write_array_header_1_0(f, {
            "descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
            "shape": (count, len(columns))})
    f.write(np.column_stack([a.astype(dtype) for _, a in columns]).tobytes())


# ---------------------------------------------------------------------------------------- LAS

def _laspy(path: Path, doing: str) -> Any:
    try:
        import laspy
    except ImportError:
        raise _fail(path, f"{doing} LAS/LAZ needs the optional laspy package: "
                          f"{_LASPY_HINT}") from None
    if path.suffix.lower() == ".laz" and not laspy.LazBackend.detect_available():
        raise _fail(path, f"{doing} .laz needs a LAZ backend: pip install 'laspy[lazrs]'")
    return laspy


# Measured: a million identical points compress to 7 to 12 KB (83 to 140 points per byte) with
# point formats 0, 1, 3 and 6; a header claiming more than this many is damaged.
_LAZ_MAX_POINTS_PER_BYTE = 1000
_LAS_CHUNK = 1 << 20  # points decoded at a time: memory follows the data actually present


def _read_las(path: Path) -> PointCloud:
    """Scaled x y z and every other LAS dimension (standard and extra) as attributes.

    The header (with its VLRs and EVLRs) and the raw point records are kept in ``las`` so that
    writing LAS/LAZ again keeps them whole.
    """
    laspy = _laspy(path, "reading")
    _check_las_vlr_counts(path)
    try:
        with laspy.open(path, laz_backend=_laz_reader_backend(laspy)) as reader:
            header = reader.header
            _check_las_count(path, header)
            records = _read_las_records(path, reader, header.point_count)
        unkept = _keep_raw_records(laspy, path, header)
        las = laspy.LasData(header, laspy.PackedPointRecord(records, header.point_format))
        points = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
        attributes, multi, shadowed = {}, [], []
        for name in las.point_format.dimension_names:
            if name in ("X", "Y", "Z"):
                continue
            if name in ("x", "y", "z"):  # an extra dimension laspy's scaled coordinate hides
                shadowed.append(name)  # kept in the records, for LAS output only
                continue
            values = np.asarray(las[name])
            if values.ndim != 1:
                multi.append(name)  # kept in the records, for LAS output only
                continue
            attributes[name] = values.copy()
    except (OSError, CloudFileError, KeyboardInterrupt, SystemExit):
        raise
    except BaseException as exc:  # laspy and lazrs raise assorted types for damaged files; a
        # panic inside the LAZ decoder arrives as pyo3's PanicException, a BaseException
        raise _fail(path, f"unreadable LAS file ({_first_line(exc)})") from None
    h = header
    meta = {"point_format": h.point_format.id, "version": str(h.version),
            "scales": np.array(h.scales), "offsets": np.array(h.offsets),
            "header": h, "records": records, "multi": multi, "shadowed": shadowed,
            "unkept": unkept}
    return PointCloud(points.astype(np.float64), attributes, las=meta)


def _laz_reader_backend(laspy: Any) -> Any:
    """lazrs's sequential decoder where it is installed: the parallel one allocates a whole chunk
    as its LAZ VLR sizes it (a damaged 421-byte file asked for 85 GB) and a failed allocation
    aborts the process, while the sequential one decodes point by point. On two cores the
    parallel decoder gains nothing that matters next to the estimate itself."""
    available = laspy.LazBackend.detect_available()
    return laspy.LazBackend.Lazrs if laspy.LazBackend.Lazrs in available else None


def _check_las_vlr_counts(path: Path) -> None:
    """The raw header's VLR and EVLR counts against the file's size: laspy reads as many records
    as they claim, even past the end of the file (a count of 1e9 hangs it)."""
    with open(path, "rb") as f:
        raw = f.read(247)
    size = os.path.getsize(path)
    if len(raw) < 104 or raw[:4] != b"LASF":
        return  # laspy gives the error
    vlrs = struct.unpack_from("<I", raw, 100)[0]
    if vlrs * 54 > size:  # 54: a VLR's own header
        raise _fail(path, f"damaged LAS file: its header claims {vlrs} VLRs in {size} bytes")
    if raw[25] >= 4 and len(raw) == 247:
        start, evlrs = struct.unpack_from("<QI", raw, 235)
        if evlrs and evlrs * 60 > size - min(start, size):  # 60: an EVLR's own header
            raise _fail(path, f"damaged LAS file: its header claims {evlrs} EVLRs at byte "
                              f"{start} of a {size}-byte file")


def _check_las_count(path: Path, header: Any) -> None:
    """The header's point count against the file's size, before anything is allocated: exact
    for LAS, a bound on the compression ratio for LAZ."""
    count, size = header.point_count, os.path.getsize(path)
    room = size - header.offset_to_point_data  # EVLRs follow the points: an upper bound
    if count == 0:
        raise _fail(path, "no points in the file")
    if room <= 0:
        raise _fail(path, f"truncated LAS file: the point data would start at byte "
                          f"{header.offset_to_point_data} of a {size}-byte file")
    if not header.are_points_compressed:
        need = count * header.point_format.size
        if need > room:
            raise _fail(path, f"truncated LAS file: its header claims {count} points "
                              f"({need} bytes) but only {room} bytes follow the header")
    elif count > room * _LAZ_MAX_POINTS_PER_BYTE:
        raise _fail(path, f"damaged LAZ file: its header claims {count} points in {room} bytes "
                          f"of compressed data (over {_LAZ_MAX_POINTS_PER_BYTE} points a byte)")
    if header.are_points_compressed:
        _check_laz_chunk_table(path, header.offset_to_point_data, size)


def _check_laz_chunk_table(path: Path, start: int, size: int) -> None:
    """The chunk count of a LAZ file's chunk table against the compressed bytes before it: the
    LAZ decoder allocates the table from the count before reading it, and aborts the whole
    process (no exception) when that allocation fails. Every chunk holds at least one byte."""
    with open(path, "rb") as f:
        f.seek(start)
        raw = f.read(8)
        if len(raw) < 8:
            return  # the decoder reports the truncation
        table = struct.unpack("<q", raw)[0]
        if table < 0 or table + 8 > size:
            return  # no table (written in a stream) or out of the file: the decoder reports it
        f.seek(table)
        _, chunks = struct.unpack("<II", f.read(8))  # version, count
    if chunks > max(1, table - start - 8):
        raise _fail(path, f"damaged LAZ file: its chunk table claims {chunks} chunks in "
                          f"{table - start} bytes of compressed data")


def _keep_raw_records(laspy: Any, path: Path, header: Any) -> list[str]:
    """laspy parses the VLRs and EVLRs it knows (GeoTIFF keys, WKT, ...) and would write them
    encoded again, which can change their bytes (a GeoKeyDirectory whose key count disagrees with
    its length, as some writers make, comes back "fixed"). Each becomes the raw record it was
    read from, except the ExtraBytes VLR, which laspy keeps in step with the point format.

    Returns notes on the parts of the file a LAS output cannot keep."""
    unkept = []
    with open(path, "rb") as f:
        head = f.read(256)
        header_size, = struct.unpack_from("<H", head, 94)
        count, = struct.unpack_from("<I", head, 100)
        header.vlrs = _as_read(laspy, header.vlrs, _raw_records(f, header_size, count, False))
        gap = header.offset_to_point_data - f.tell()
        if header.evlrs:
            raw = _raw_records(f, header.start_of_first_evlr, len(header.evlrs), True)
            header.evlrs = _as_read(laspy, header.evlrs, raw)
    standard = {3: 235, 4: 375}.get(header.version.minor, 227)
    if header_size > standard:
        unkept.append(f"the {header_size - standard} user bytes after the input's LAS header "
                      "are not kept")
    if gap > 0:
        unkept.append(f"the {gap} bytes between the input's VLRs and its points are not kept")
    if header.global_encoding.waveform_data_packets_internal:
        header.global_encoding.waveform_data_packets_internal = False
        unkept.append("the input's waveform data packets (inside the LAS file) are not kept")
    return unkept


def _raw_records(f: BinaryIO, start: int, count: int, extended: bool) -> list[tuple]:
    """(user id, record id, data bytes) of ``count`` (E)VLRs from ``start``, compression's out."""
    f.seek(start)
    found = []
    for _ in range(count):
        head = f.read(60 if extended else 54)
        if len(head) < (60 if extended else 54):
            break
        record_id, length = struct.unpack_from("<HQ" if extended else "<HH", head, 18)
        user_id = head[2:18].split(b"\0")[0].decode("ascii", "replace")
        data = f.read(length)
        if (user_id, record_id) != ("laszip encoded", 22204):
            found.append((user_id, record_id, data))
    return found


def _as_read(laspy: Any, parsed: Any, raw: list[tuple]) -> Any:
    if [(v.user_id, v.record_id) for v in parsed] != [r[:2] for r in raw]:
        return parsed  # not the layout expected: keep laspy's reading
    kept = [v if type(v).__name__ == "ExtraBytesVlr"
            else laspy.VLR(v.user_id, v.record_id, v.description, data)
            for v, (_, _, data) in zip(parsed, raw)]
    return type(parsed)(kept)  # laspy's VLRList


def _read_las_records(path: Path, reader: Any, count: int) -> np.ndarray:
    """The raw point records, decoded a chunk at a time so that a short file fails at its end
    instead of first allocating what its header claims."""
    chunks, left = [], count
    while left:
        chunk = reader.read_points(min(left, _LAS_CHUNK))
        if len(chunk) == 0:
            raise _fail(path, f"truncated LAS file: {count - left} of {count} points present")
        chunks.append(chunk.array)
        left -= len(chunk)
    return chunks[0] if len(chunks) == 1 else np.concatenate(chunks)


def _write_las(f: BinaryIO, cloud: PointCloud, path: Path) -> list[str]:
    """LAS/LAZ. A LAS input's header (version, point format, scales, offsets, identifiers,
    dates, every VLR and EVLR) and point records are kept; attributes that are new or changed
    are written into their standard field when they fit exactly, the others as extra bytes
    (the ExtraBytes VLR grows by their descriptions)."""
    laspy = _laspy(path, "writing")
    meta = cloud.las or {}
    notes = []
    if "header" in meta and len(meta["records"]) == len(cloud.points):
        if meta.get("shadowed"):  # laspy reads and writes those names as the coordinates
            raise _fail(path, f"cannot write LAS: the input's extra dimension "
                              f"'{meta['shadowed'][0]}' shares its name with a coordinate, which "
                              "laspy cannot write; write .ply, .npy or text instead")
        las = _las_like_input(laspy, meta)
        notes += meta.get("unkept", [])
        if not np.array_equal(np.column_stack([las.x, las.y, las.z]), cloud.points):
            las.x, las.y, las.z = cloud.points[:, 0], cloud.points[:, 1], cloud.points[:, 2]
    else:
        las = _new_las(laspy, cloud, meta)
    extras = []
    for name, values in cloud.attributes.items():
        extra, note = _set_las_field(las, name, values)
        if note:
            notes.append(note)
        if extra:
            extras.append((extra, values))
    try:
        if extras:
            las.add_extra_dims([laspy.ExtraBytesParams(n, type=_las_type(v.dtype))
                                for n, v in extras])
            for name, values in extras:
                las[name] = values.astype(_las_type(values.dtype))
        write_las_records(laspy, f, las.header, [las.points], path.suffix.lower() == ".laz")
    except OSError:
        raise
    except Exception as exc:  # e.g. an attribute name LAS cannot hold (over 32 characters)
        raise _fail(path, f"cannot write LAS ({_first_line(exc)})") from None
    return notes


def write_las_records(laspy: Any, f: BinaryIO, header: Any, chunks: Any, compress: bool) -> None:
    """What ``LasData.write`` does (a LasWriter, the points, then a LAS 1.4 file's EVLRs), the
    point records given a chunk at a time, and with the ExtraBytes VLR's minimum and maximum
    of each extra dimension (where its options mark them as kept) over every point: laspy's
    writer records those of the first point of each chunk for a dimension of one value."""
    with laspy.LasWriter(f, header, do_compress=compress, closefd=False) as writer:
        ranges = _ExtraBytesRanges(writer.header)
        for records in chunks:
            writer.write_points(records)
            ranges.add(records)
        ranges.store()
        if header.version.minor >= 4 and header.evlrs is not None:
            writer.write_evlrs(header.evlrs)


class _ExtraBytesRanges:
    """The minimum and maximum raw value of each extra dimension over the chunks written."""

    def __init__(self, header: Any):
        self.found = []  # (struct, name, no_data, min, max)
        for vlr in header.vlrs.get("ExtraBytesVlr"):
            for eb in vlr.extra_bytes_structs:
                if eb.data_type != 0 and (eb.min_is_relevant() or eb.max_is_relevant()):
                    self.found.append([eb, eb.format_name(), eb.no_data, None, None])

    def add(self, records: Any) -> None:
        for item in self.found:
            eb, name, no_data = item[:3]
            try:
                values = np.asarray(records.array[name])
            except (ValueError, KeyError):
                continue
            values = values.reshape(len(values), -1)
            for i in range(values.shape[1]):
                col = values[:, i]
                if no_data is not None:
                    col = col[col != no_data[i]]
                if col.size == 0:
                    continue
                low, high = col.min(), col.max()
                if item[3] is None:
                    item[3], item[4] = [None] * values.shape[1], [None] * values.shape[1]
                item[3][i] = low if item[3][i] is None else min(item[3][i], low)
                item[4][i] = high if item[4][i] is None else max(item[4][i], high)

    def store(self) -> None:
        for eb, _, _, lows, highs in self.found:
            if lows is None:
                continue  # laspy's values stay
            for raw, found in ((eb._raw_min(), lows), (eb._raw_max(), highs)):
                if raw is None:
                    continue
                for i, v in enumerate(found[: len(raw)]):
                    if v is not None:
                        raw[i] = v


def _las_like_input(laspy: Any, meta: dict) -> Any:
    """A LasData with a copy of the input's header and records (adding dimensions to it must not
    change the input's)."""
    header = meta["header"].copy()
    records = laspy.PackedPointRecord(meta["records"].copy(), header.point_format)
    return laspy.LasData(header, records)


def _new_las(laspy: Any, cloud: PointCloud, meta: dict) -> Any:
    header = laspy.LasHeader(point_format=meta.get("point_format", 0), version=meta.get("version"))
    if "scales" in meta:
        header.scales, header.offsets = meta["scales"], meta["offsets"]
    else:  # fine enough that the int32 grid spans the cloud: about 9 digits
        low = cloud.points.min(axis=0)
        extent = max(float((cloud.points.max(axis=0) - low).max()), 1e-6)
        header.offsets = low
        header.scales = np.full(3, 10.0 ** np.ceil(np.log10(extent / 2e9)))
    las = laspy.LasData(header)
    las.x, las.y, las.z = cloud.points[:, 0], cloud.points[:, 1], cloud.points[:, 2]
    return las


def _set_las_field(las: Any, name: str, values: np.ndarray) -> tuple[str | None, str | None]:
    """Put an attribute into the point format's field of that name, if it has one.

    Returns (extra, note): ``extra`` is None when the field now holds the values exactly
    (an unchanged field is left untouched), else the name of the extra dimension to add for them.
    """
    if name not in set(las.point_format.dimension_names):
        return name, None
    current = np.asarray(las[name])
    if current.shape == values.shape and np.array_equal(current, values):
        return None, None
    default = current.copy()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # lossy casts are caught by the check below
            las[name] = values
        if np.array_equal(np.asarray(las[name]), values):
            return None, None
    except (ValueError, TypeError, OverflowError):
        pass
    if name in set(las.point_format.standard_dimension_names):
        las[name] = default  # LAS's own field stays; the values go beside it
        return f"extra_{name}", (f"attribute '{name}' does not fit LAS's own field; written as "
                                 f"extra dimension 'extra_{name}'")
    las.remove_extra_dim(name)  # the input's extra dimension of that name: the values replace it
    return name, (f"the input's extra dimension '{name}' ({current.dtype}) cannot hold the new "
                  f"values; replaced by a {_las_type(values.dtype)} one")


def _las_losses(cloud: PointCloud, path: Path) -> list[str]:
    """Notes on what a LAS input had that a non-LAS output cannot hold."""
    meta = cloud.las or {}
    header = meta.get("header")
    if header is None:
        return []
    vlrs = [v for v in header.vlrs if type(v).__name__ != "ExtraBytesVlr"]
    vlrs += list(header.evlrs or [])
    notes = [f"LAS dimension '{n}' has several values per point; not written to "
             f"{path.suffix.lower()} output" for n in meta.get("multi", [])]
    notes += [f"LAS extra dimension '{n}' shares its name with a coordinate; not written to "
              f"{path.suffix.lower()} output" for n in meta.get("shadowed", [])]
    if vlrs:
        crs = any(v.user_id == "LASF_Projection" for v in vlrs)
        notes.append(f"the input's {len(vlrs)} LAS VLR/EVLR record(s)"
                     f"{' (its coordinate reference system included)' if crs else ''} and header "
                     f"fields are not kept in {path.suffix.lower()} output; write .las or .laz "
                     "to keep them")
    return notes


def _las_type(dtype: np.dtype) -> np.dtype:
    """LAS extra bytes take 1 to 8 byte ints and float32/float64."""
    if dtype.kind == "b":
        return np.dtype(np.uint8)
    if dtype.kind == "f":
        return np.dtype(np.float32 if dtype.itemsize <= 4 else np.float64)
    return dtype

