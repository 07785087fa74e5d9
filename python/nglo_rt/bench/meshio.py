"""Minimal triangle-mesh readers for the benchmark: Wavefront OBJ, OFF and PLY.

Every reader returns ``(vertices, faces)``:

* ``vertices``: ``(V, 3)`` float64 positions,
* ``faces``: ``(F, 3)`` int64 zero-based vertex indices.

Polygons with more than three corners are triangulated as a fan around their
first corner (exact for the convex polygons found in practice). Texture
coordinates, per-vertex normals, colours and any other extra properties or
elements are ignored. PLY is supported in ``ascii``, ``binary_little_endian``
and ``binary_big_endian`` formats.

A malformed file raises :class:`ValueError` whose message starts with the
file's path and says what is wrong.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence, Union

import numpy as np

__all__ = ["MESH_SUFFIXES", "read_mesh", "read_obj", "read_off", "read_ply"]

#: File suffixes understood by :func:`read_mesh` (lower case).
MESH_SUFFIXES: tuple[str, ...] = (".obj", ".off", ".ply")

PathLike = Union[str, os.PathLike]  # evaluated at run time: no `X | Y` before Python 3.10


def _fail(path: PathLike, problem: str) -> ValueError:
    return ValueError(f"{os.fspath(path)}: {problem}")


def read_mesh(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh, dispatching on the (case-insensitive) suffix.

    Returns ``(vertices (V,3) float64, faces (F,3) int64)``.
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".obj":
        return read_obj(path)
    if suffix == ".off":
        return read_off(path)
    if suffix == ".ply":
        return read_ply(path)
    raise _fail(path, f"unsupported mesh format {suffix!r} (expected one of {MESH_SUFFIXES})")


# --------------------------------------------------------------------------- helpers


def _fan(polygons: Sequence[Sequence[int]], path: PathLike) -> np.ndarray:
    """Fan-triangulate polygons given as index sequences -> (F,3) int64."""
    by_size: dict[int, list[Sequence[int]]] = {}
    for poly in polygons:
        if len(poly) < 3:
            raise _fail(path, f"face with {len(poly)} vertices (need at least 3)")
        by_size.setdefault(len(poly), []).append(poly)
    tris = []
    # Group by corner count so each group triangulates in one vectorised step.
    for group in by_size.values():
        tris.append(_fan_array(np.asarray(group, dtype=np.int64), path))
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(tris, axis=0)


def _fan_array(polys: np.ndarray, path: PathLike) -> np.ndarray:
    """Fan-triangulate an (M,k) array of k-gons -> (M*(k-2), 3) int64."""
    k = polys.shape[1]
    if k < 3:
        raise _fail(path, f"face with {k} vertices (need at least 3)")
    if k == 3:
        return polys.astype(np.int64, copy=False)
    i = np.arange(1, k - 1)
    tris = np.stack(
        [np.repeat(polys[:, :1], k - 2, axis=1), polys[:, i], polys[:, i + 1]], axis=2
    )
    return tris.reshape(-1, 3).astype(np.int64, copy=False)


def _finish(vertices: np.ndarray, faces: np.ndarray, path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Validate and normalise dtypes of a freshly parsed mesh."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(vertices) == 0:
        raise _fail(path, "no vertices")
    if len(faces) == 0:
        raise _fail(path, "no faces")
    if not np.all(np.isfinite(vertices)):
        raise _fail(path, "non-finite vertex coordinates")
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0 or hi >= len(vertices):
        raise _fail(
            path, f"face index out of range [{lo}, {hi}] for {len(vertices)} vertices"
        )
    return vertices, faces


def _read_text(path: PathLike) -> str:
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise _fail(path, f"cannot read file ({exc.strerror or exc})") from exc
    if b"\x00" in raw[:4096]:
        raise _fail(path, "looks like a binary file, expected text")
    return raw.decode("utf-8", errors="replace")


# --------------------------------------------------------------------------- OBJ


def read_obj(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a Wavefront OBJ file (``v`` and ``f`` records; everything else ignored).

    Face corners may be written ``i``, ``i/t``, ``i//n`` or ``i/t/n``; negative
    (relative) indices are resolved against the vertices defined so far.
    """
    text = _read_text(path)
    # Backslash at end of line continues the record on the next line.
    text = text.replace("\\\r\n", " ").replace("\\\n", " ")
    verts: list[list[str]] = []
    polys: list[list[int]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line or line[0] not in "vf":
            continue
        parts = line.split()
        tag = parts[0]
        if tag == "v":
            if len(parts) < 4:
                raise _fail(path, f"line {lineno}: vertex with fewer than 3 coordinates")
            verts.append(parts[1:4])
        elif tag == "f":
            nv = len(verts)
            poly = []
            for corner in parts[1:]:
                head = corner.split("/", 1)[0]
                try:
                    idx = int(head)
                except ValueError:
                    raise _fail(path, f"line {lineno}: bad face index {corner!r}") from None
                if idx == 0:
                    raise _fail(path, f"line {lineno}: face index 0 (OBJ indices start at 1)")
                # Positive indices are 1-based; negative ones count back from the last vertex.
                poly.append(idx - 1 if idx > 0 else nv + idx)
            polys.append(poly)
    try:
        vertices = np.array(verts, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise _fail(path, "unparseable vertex coordinates") from None
    return _finish(vertices, _fan(polys, path), path)


# --------------------------------------------------------------------------- OFF


def read_off(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read an ASCII OFF file (also the ``COFF``/``NOFF``/``CNOFF``/``STOFF`` variants).

    Extra per-vertex columns (colours, normals, texture coordinates) and
    per-face colours are ignored.
    """
    text = _read_text(path)
    lines = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if line:
            lines.append(line)
    if not lines:
        raise _fail(path, "empty file")
    head = lines[0].split()
    keyword = head[0]
    if not keyword.endswith("OFF"):
        raise _fail(path, f"missing OFF header (first token {keyword!r})")
    if keyword.startswith(("4", "n")):
        raise _fail(path, f"unsupported OFF variant {keyword!r} (only 3-D OFF is read)")
    rest = head[1:]
    pos = 1
    if rest and rest[0].upper() == "BINARY":
        raise _fail(path, "binary OFF is not supported")
    if not rest:
        if len(lines) < 2:
            raise _fail(path, "missing vertex/face counts")
        rest = lines[1].split()
        pos = 2
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise _fail(path, "bad vertex/face count line") from None
    if nv < 0 or nf < 0:
        raise _fail(path, "negative vertex/face counts")
    if len(lines) < pos + nv + nf:
        raise _fail(
            path, f"truncated: header promises {nv} vertices and {nf} faces, "
            f"file has {len(lines) - pos} data lines"
        )
    try:
        vertices = np.array(
            [ln.split()[:3] for ln in lines[pos : pos + nv]], dtype=np.float64
        )
    except ValueError:
        raise _fail(path, "unparseable or short vertex line") from None
    if vertices.shape != (nv, 3):
        raise _fail(path, "vertex line with fewer than 3 coordinates")
    polys = []
    for i, ln in enumerate(lines[pos + nv : pos + nv + nf]):
        parts = ln.split()
        try:
            k = int(parts[0])
            poly = [int(t) for t in parts[1 : 1 + k]]
        except ValueError:
            raise _fail(path, f"face {i}: unparseable face line") from None
        if len(poly) != k:
            raise _fail(path, f"face {i}: declares {k} vertices but lists {len(poly)}")
        polys.append(poly)
    return _finish(vertices, _fan(polys, path), path)


# --------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1",
    "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4",
    "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}


class _Prop:
    """One PLY property: scalar (``count_type is None``) or list."""

    def __init__(self, name: str, value_type: str, count_type: str | None = None):
        self.name = name
        self.value_type = value_type
        self.count_type = count_type

    @property
    def is_list(self) -> bool:
        return self.count_type is not None


class _Element:
    def __init__(self, name: str, count: int):
        self.name = name
        self.count = count
        self.props: list[_Prop] = []


def _parse_ply_header(raw: bytes, path: PathLike) -> tuple[str, list[_Element], int]:
    """Return (format, elements, byte offset of the body)."""
    if not raw.startswith(b"ply"):
        raise _fail(path, "missing 'ply' magic line")
    end = raw.find(b"end_header")
    if end < 0:
        raise _fail(path, "missing 'end_header'")
    # The body starts after the line break that ends 'end_header'.
    body = raw.find(b"\n", end)
    body = len(raw) if body < 0 else body + 1
    header = raw[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[_Element] = []
    for line in header[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            if len(parts) < 2 or parts[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise _fail(path, f"unknown PLY format line {line.strip()!r}")
            fmt = parts[1]
        elif parts[0] == "element":
            try:
                elements.append(_Element(parts[1], int(parts[2])))
            except (IndexError, ValueError):
                raise _fail(path, f"bad element line {line.strip()!r}") from None
        elif parts[0] == "property":
            if not elements:
                raise _fail(path, "property before any element")
            try:
                if parts[1] == "list":
                    prop = _Prop(parts[4], _PLY_TYPES[parts[3]], _PLY_TYPES[parts[2]])
                else:
                    prop = _Prop(parts[2], _PLY_TYPES[parts[1]])
            except (IndexError, KeyError):
                raise _fail(path, f"bad property line {line.strip()!r}") from None
            elements[-1].props.append(prop)
        else:
            raise _fail(path, f"unexpected header line {line.strip()!r}")
    if fmt is None:
        raise _fail(path, "missing format line")
    return fmt, elements, body


def _face_prop(el: _Element, path: PathLike) -> str:
    lists = [p for p in el.props if p.is_list]
    for p in lists:
        if p.name in ("vertex_indices", "vertex_index"):
            return p.name
    if len(lists) == 1:
        return lists[0].name
    raise _fail(path, "face element has no 'vertex_indices' list property")


def read_ply(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY file (ascii or binary, either endianness).

    Needs a ``vertex`` element with ``x``, ``y``, ``z`` and a ``face`` element
    with a list property (``vertex_indices`` or ``vertex_index``); all other
    elements and properties are skipped.
    """
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise _fail(path, f"cannot read file ({exc.strerror or exc})") from exc
    fmt, elements, body = _parse_ply_header(raw, path)
    names = [e.name for e in elements]
    if "vertex" not in names or "face" not in names:
        raise _fail(path, "PLY needs both a 'vertex' and a 'face' element")
    if fmt == "ascii":
        reader = _AsciiBody(raw[body:].decode("ascii", errors="replace").split(), path)
    else:
        reader = _BinaryBody(raw, body, "<" if fmt == "binary_little_endian" else ">", path)
    vertices = faces = None
    for el in elements:
        want: set[str] = set()
        if el.name == "vertex":
            want = {"x", "y", "z"}
            missing = want - {p.name for p in el.props}
            if missing:
                raise _fail(path, f"vertex element lacks properties {sorted(missing)}")
        elif el.name == "face":
            want = {_face_prop(el, path)}
        data = reader.read_element(el, want)
        if el.name == "vertex":
            vertices = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)
        elif el.name == "face":
            faces = data[next(iter(want))]
    assert vertices is not None and faces is not None
    return _finish(vertices, faces, path)


def _empty(el: _Element, want: set[str]) -> dict[str, np.ndarray]:
    """Columns of an element with zero rows."""
    return {
        p.name: np.zeros((0, 3), np.int64) if p.is_list else np.zeros(0)
        for p in el.props
        if p.name in want
    }


def _columns(el: _Element, cols: dict[str, list], path: PathLike) -> dict[str, np.ndarray]:
    """Turn row-wise collected values into arrays (lists are fan-triangulated)."""
    kinds = {p.name: p.is_list for p in el.props}
    return {
        name: _fan(vals, path) if kinds[name] else np.asarray(vals, dtype=np.float64)
        for name, vals in cols.items()
    }


class _BinaryBody:
    """Sequential reader over the binary body of a PLY file."""

    def __init__(self, raw: bytes, offset: int, order: str, path: PathLike):
        self.raw, self.offset, self.order, self.path = raw, offset, order, path

    def _need(self, nbytes: int, what: str) -> None:
        if self.offset + nbytes > len(self.raw):
            raise _fail(self.path, f"truncated binary data while reading {what}")

    def _scalar(self, type_code: str, what: str) -> np.generic:
        dt = np.dtype(self.order + type_code)
        self._need(dt.itemsize, what)
        value = np.frombuffer(self.raw, dtype=dt, count=1, offset=self.offset)[0]
        self.offset += dt.itemsize
        return value

    def read_element(self, el: _Element, want: set[str]) -> dict[str, np.ndarray]:
        """Read all rows of ``el``; return the wanted scalar columns as float64
        and the wanted list properties fan-triangulated to (F,3) int64."""
        if el.count == 0:
            return _empty(el, want)
        fast = self._read_uniform(el, want)
        return fast if fast is not None else self._read_rows_slowly(el, want)

    def _read_uniform(self, el: _Element, want: set[str]) -> dict[str, np.ndarray] | None:
        """Fast path: assume each list keeps its first-row length in every row.

        Rows are contiguous, so if every row's count field (read at the assumed
        stride) equals the first row's, the assumption holds by induction.
        Returns None when it does not.
        """
        start = self.offset
        counts = {}
        for p in el.props:
            if p.is_list:
                counts[p.name] = int(self._scalar(p.count_type, f"element {el.name!r}"))
                self.offset += counts[p.name] * np.dtype(p.value_type).itemsize
            else:
                self.offset += np.dtype(p.value_type).itemsize
        self.offset = start
        fields = []
        for p in el.props:
            if p.is_list:
                fields.append((f"{p.name}__n", self.order + p.count_type))
                fields.append((p.name, self.order + p.value_type, (counts[p.name],)))
            else:
                fields.append((p.name, self.order + p.value_type))
        dtype = np.dtype(fields)
        if start + dtype.itemsize * el.count > len(self.raw):
            return None
        rows = np.frombuffer(self.raw, dtype=dtype, count=el.count, offset=start)
        for p in el.props:
            if p.is_list and not np.all(rows[f"{p.name}__n"] == counts[p.name]):
                return None
        self.offset = start + dtype.itemsize * el.count
        out = {}
        for p in el.props:
            if p.name not in want:
                continue
            if p.is_list:
                polys = rows[p.name].reshape(el.count, -1).astype(np.int64)
                out[p.name] = _fan_array(polys, self.path)
            else:
                out[p.name] = rows[p.name].astype(np.float64)
        return out

    def _read_rows_slowly(self, el: _Element, want: set[str]) -> dict[str, np.ndarray]:
        """Row-by-row parse for elements whose list lengths vary (mixed polygons)."""
        what = f"element {el.name!r}"
        cols: dict[str, list] = {name: [] for name in want}
        for _ in range(el.count):
            for p in el.props:
                if p.is_list:
                    n = int(self._scalar(p.count_type, what))
                    vt = np.dtype(self.order + p.value_type)
                    self._need(n * vt.itemsize, what)
                    vals = np.frombuffer(self.raw, dtype=vt, count=n, offset=self.offset)
                    self.offset += n * vt.itemsize
                    if p.name in want:
                        cols[p.name].append(vals.tolist())
                else:
                    val = self._scalar(p.value_type, what)
                    if p.name in want:
                        cols[p.name].append(float(val))
        return _columns(el, cols, self.path)


class _AsciiBody:
    """Sequential reader over the whitespace-separated tokens of an ASCII PLY body."""

    def __init__(self, tokens: list[str], path: PathLike):
        self.tokens, self.pos, self.path = tokens, 0, path

    def read_element(self, el: _Element, want: set[str]) -> dict[str, np.ndarray]:
        if el.count == 0:
            return _empty(el, want)
        fast = self._read_uniform(el, want)
        return fast if fast is not None else self._read_rows_slowly(el, want)

    def _read_uniform(self, el: _Element, want: set[str]) -> dict[str, np.ndarray] | None:
        """Fast path, as for binary bodies: all rows shaped like the first one."""
        counts: dict[str, int] = {}
        pos = self.pos
        try:
            for p in el.props:
                if p.is_list:
                    counts[p.name] = int(self.tokens[pos])
                    pos += 1 + counts[p.name]
                else:
                    pos += 1
        except (IndexError, ValueError):
            return None
        width = pos - self.pos
        end = self.pos + width * el.count
        if end > len(self.tokens):
            return None
        try:
            table = np.array(self.tokens[self.pos : end], dtype=np.float64)
        except ValueError:
            return None
        table = table.reshape(el.count, width)
        out, col = {}, 0
        for p in el.props:
            if p.is_list:
                n = counts[p.name]
                if not np.all(table[:, col] == n):
                    return None
                if p.name in want:
                    polys = table[:, col + 1 : col + 1 + n].astype(np.int64)
                    out[p.name] = _fan_array(polys, self.path)
                col += 1 + n
            else:
                if p.name in want:
                    out[p.name] = table[:, col]
                col += 1
        self.pos = end
        return out

    def _read_rows_slowly(self, el: _Element, want: set[str]) -> dict[str, np.ndarray]:
        cols: dict[str, list] = {name: [] for name in want}
        tok = self.tokens
        try:
            for _ in range(el.count):
                for p in el.props:
                    if p.is_list:
                        n = int(tok[self.pos])
                        if n < 0 or self.pos + 1 + n > len(tok):
                            raise IndexError
                        vals = [int(t) for t in tok[self.pos + 1 : self.pos + 1 + n]]
                        self.pos += 1 + n
                    else:
                        vals = float(tok[self.pos])
                        self.pos += 1
                    if p.name in want:
                        cols[p.name].append(vals)
        except (IndexError, ValueError):
            raise _fail(self.path, f"truncated or bad data in element {el.name!r}") from None
        return _columns(el, cols, self.path)
