"""A PLY file's elements other than its vertices (faces, edges, materials, ...), kept for output.

They are not read into memory: each is remembered as its header lines and the byte range of its
data in the input, and written into PLY output after the input is checked to be unchanged. Where
the output's encoding is the input's, the bytes are copied as they are; otherwise (ASCII to
binary, big to little endian, binary to ASCII) the items are decoded and encoded again, value for
value. Every scalar and list property of the PLY format is supported.
"""

from __future__ import annotations

import io
import mmap
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

ASCII = "ascii"
ENDIAN = {"binary_little_endian": "<", "binary_big_endian": ">"}
_COPY_CHUNK = 1 << 24  # bytes copied at a time


class ElementError(ValueError):
    """An element's data cannot be kept; the message names the element and the reason."""


@dataclass(frozen=True)
class PlyBlock:
    """One non-vertex element of a PLY input.

    name, count: the element's name and item count.
    props: (name, value type code, list-count type code or None), e.g. ("vertex_indices",
        "i4", "u1").
    header: its ``element`` and ``property`` header lines, as the input spelled them.
    encoding: the input's format, ``"ascii"``, ``"binary_little_endian"`` or
        ``"binary_big_endian"``.
    source, offset, length: where its data lies in the input.
    before_vertex: whether it comes before the vertex element (its place is kept).
    stamp: the input's (size, modification time in ns) when it was read.
    """

    name: str
    count: int
    props: tuple[tuple[str, str, str | None], ...]
    header: tuple[str, ...]
    encoding: str
    source: Path
    offset: int
    length: int
    before_vertex: bool
    stamp: tuple[int, int]

    def write(self, f: BinaryIO, encoding: str) -> None:
        """Write the element's data to ``f`` in ``encoding`` (a PLY format name)."""
        now = os.stat(self.source)
        if (now.st_size, now.st_mtime_ns) != self.stamp:
            raise ElementError(f"the input changed after it was read, so its element "
                               f"'{self.name}' cannot be copied")
        if encoding == self.encoding:
            with open(self.source, "rb") as src:
                src.seek(self.offset)
                left = self.length
                while left:
                    piece = src.read(min(left, _COPY_CHUNK))
                    if not piece:
                        raise ElementError(f"the input ended inside its element '{self.name}'")
                    f.write(piece)
                    left -= len(piece)
            return
        if not self.props:  # items without values: empty lines, or no bytes
            if encoding == ASCII:
                # Only a binary input holds such items in no bytes; as many lines as it has
                # bytes at most, so that a bogus count cannot grow the output without bound.
                if self.count > self.stamp[0]:
                    raise ElementError(f"its element '{self.name}' has {self.count} items with "
                                       "no values, more than the input has bytes: not written "
                                       "as ASCII lines")
                left = self.count
                while left:
                    n = min(left, _COPY_CHUNK)
                    f.write(b"\n" * n)
                    left -= n
            return
        with open(self.source, "rb") as src:
            src.seek(self.offset)
            raw = src.read(self.length)
        columns = (_decode_text(raw, self) if self.encoding == ASCII
                   else _decode_binary(raw, self, ENDIAN[self.encoding]))
        f.write(_encode_text(columns, self) if encoding == ASCII
                else _encode_binary(columns, self, ENDIAN[encoding]))


def stamp_of(path: Path) -> tuple[int, int]:
    st = os.stat(path)
    return st.st_size, st.st_mtime_ns


# ------------------------------------------------------------------------------------ extents

def binary_length(f: BinaryIO, props, count: int, endian: str) -> int | None:
    """Bytes taken by ``count`` items of ``props`` from ``f``'s position (left unchanged), or
    None when the file ends first (or a list's length is negative)."""
    start = f.tell()
    left = os.fstat(f.fileno()).st_size - start
    if all(c is None for _, _, c in props):
        n = count * sum(np.dtype(code).itemsize for _, code, _ in props)
        return n if n <= left else None
    if count == 0:
        return 0
    if left <= 0:
        return None
    with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        items = _alike_items(mm, start, props, count, endian)
        if items is not None:  # most files
            size = items.nbytes
            del items  # the map cannot close while an array holds it
            return size
        end = _walk(mm, start, props, count, endian)
    return None if end is None else end - start


def _alike_items(buf, pos: int, props, count: int, endian: str):
    """The ``count`` items at ``pos`` of ``buf`` as one record array (fields of
    :func:`_fixed_dtype`, a list's length as "n<i>") when every item's lists are as long as the
    first item's, else None."""
    first = _item_layout(buf, pos, props, endian)
    if first is None:
        return None
    dtype = _fixed_dtype(props, first, endian)
    if pos + count * dtype.itemsize > len(buf):
        return None
    items = np.frombuffer(buf, dtype, count, pos)
    if all(bool((items[f"n{i}"] == c).all()) for i, c in enumerate(first)):
        return items
    return None


def _item_layout(buf, pos: int, props, endian: str) -> list[int] | None:
    """The list lengths of the item at ``pos`` of ``buf`` (None when it runs past the end)."""
    counts = []
    for _, code, count in props:
        if count is not None:
            counter = struct.Struct(endian + _STRUCT[count])
            if pos + counter.size > len(buf):
                return None
            n = counter.unpack_from(buf, pos)[0]
            if n < 0:
                return None
            counts.append(n)
            pos += counter.size + n * np.dtype(code).itemsize
        else:
            pos += np.dtype(code).itemsize
    return counts if pos <= len(buf) else None


def _fixed_dtype(props, counts: list[int], endian: str) -> np.dtype:
    """The record type of an item whose lists have the lengths ``counts``."""
    fields, lists = [], iter(enumerate(counts))
    for j, (_, code, count) in enumerate(props):
        if count is None:
            fields.append((f"s{j}", endian + code))
        else:
            i, n = next(lists)
            fields.append((f"n{i}", endian + count))
            fields.append((f"v{i}", endian + code, (n,)))
    return np.dtype(fields)


def _walk(buf, pos: int, props, count: int, endian: str) -> int | None:
    """Item by item (lists of varying length): where ``count`` items from ``pos`` end, or None
    when ``buf`` ends first."""
    steps = [(struct.Struct(endian + _STRUCT[c]) if c is not None else None,
              np.dtype(code).itemsize) for _, code, c in props]
    end = len(buf)
    for _ in range(count):
        for counter, size in steps:
            if counter is not None:
                if pos + counter.size > end:
                    return None
                n = counter.unpack_from(buf, pos)[0]
                if n < 0:
                    return None
                pos += counter.size + n * size
            else:
                pos += size
        if pos > end:
            return None
    return pos


TYPE_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int",
               "u4": "uint", "f4": "float", "f8": "double"}
_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


# ------------------------------------------------------------------------------ decode / encode
# Columns: one per property; a scalar's is its (count,) values, a list's (lengths, flat values).

def _decode_binary(raw: bytes, block: PlyBlock, endian: str) -> list:
    props = block.props
    if all(c is None for _, _, c in props):
        items = np.frombuffer(raw, _fixed_dtype(props, [], endian), block.count)
        return [items[f"s{j}"].astype(code) for j, (_, code, _) in enumerate(props)]
    if block.count == 0:
        return [np.empty(0, code) if count is None else (np.empty(0, np.int64), np.empty(0, code))
                for _, code, count in props]
    items = _alike_items(raw, 0, props, block.count, endian)
    if items is not None and items.nbytes == len(raw):
        out, lists = [], iter(range(len(props)))
        for j, (_, code, count) in enumerate(props):
            if count is None:
                out.append(items[f"s{j}"].astype(code))
            else:
                i = next(lists)
                out.append((items[f"n{i}"].astype(np.int64), items[f"v{i}"].astype(code).reshape(-1)))
        return out
    values = [[] for _ in props]
    lengths = [[] for _ in props]
    pos = 0
    for _ in range(block.count):
        for j, (_, code, count) in enumerate(props):
            size = np.dtype(code).itemsize
            if count is None:
                values[j].append(raw[pos:pos + size])
                pos += size
            else:
                csize = np.dtype(count).itemsize
                n = int(np.frombuffer(raw, endian + count, 1, pos)[0])
                lengths[j].append(n)
                values[j].append(raw[pos + csize:pos + csize + n * size])
                pos += csize + n * size
    out = []
    for j, (_, code, count) in enumerate(props):
        flat = np.frombuffer(b"".join(values[j]), endian + code).astype(code)
        out.append(flat if count is None else (np.array(lengths[j], np.int64), flat))
    return out


def _decode_text(raw: bytes, block: PlyBlock) -> list:
    try:
        tokens = raw.decode("ascii").split()
    except UnicodeDecodeError:
        raise ElementError(f"its element '{block.name}' is not ASCII text") from None
    props, n = block.props, block.count
    widths = []  # tokens per property in every item, if every item is alike
    pos = 0
    for _, _, count in props:
        if count is None:
            widths.append(1)
            pos += 1
        else:
            k = int(_number(tokens[pos], count, block)) if pos < len(tokens) else 0
            widths.append(1 + max(k, 0))
            pos += 1 + max(k, 0)
    if n and sum(widths) * n == len(tokens):
        table = np.array(tokens, dtype=object).reshape(n, sum(widths))
        out, col, alike = [], 0, True
        for (_, code, count), w in zip(props, widths):
            if count is None:
                out.append(_numbers(table[:, col], code, block))
            else:
                lengths = _numbers(table[:, col], count, block).astype(np.int64)
                alike &= bool((lengths == w - 1).all())
                out.append((lengths, _numbers(table[:, col + 1:col + w].reshape(-1), code, block)))
            col += w
        if alike:
            return out
    values = [[] for _ in props]
    lengths = [[] for _ in props]
    pos = 0
    short = ElementError(f"its element '{block.name}' does not hold {n} items")
    for _ in range(n):
        for j, (_, code, count) in enumerate(props):
            if pos >= len(tokens):
                raise short
            if count is None:
                values[j].append(tokens[pos])
                pos += 1
            else:
                k = int(_number(tokens[pos], count, block))
                if k < 0 or pos + 1 + k > len(tokens):
                    raise short
                lengths[j].append(k)
                values[j].extend(tokens[pos + 1:pos + 1 + k])
                pos += 1 + k
    if pos != len(tokens):
        raise short
    return [_numbers(np.array(values[j], dtype=object), code, block) if count is None
            else (np.array(lengths[j], np.int64), _numbers(np.array(values[j], dtype=object),
                                                          code, block))
            for j, (_, code, count) in enumerate(props)]


def _number(token: str, code: str, block: PlyBlock) -> float:
    return float(_numbers(np.array([token], dtype=object), code, block)[0])


def _numbers(tokens: np.ndarray, code: str, block: PlyBlock) -> np.ndarray:
    """ASCII tokens as values of type ``code``; a token that is not one is an error."""
    try:
        values = tokens.astype(np.float64)
    except ValueError:
        raise ElementError(f"its element '{block.name}' holds a value that is not a number") \
            from None
    dtype = np.dtype(code)
    if dtype.kind == "f":
        bad = np.isfinite(values) & (np.abs(values) > np.finfo(dtype).max)
    else:
        info = np.iinfo(dtype)
        bad = ~np.isfinite(values) | (values != np.round(values)) | (values < info.min) \
            | (values > info.max)
    if bad.any():
        raise ElementError(f"its element '{block.name}' holds {tokens[np.flatnonzero(bad)[0]]!r}, "
                           f"which its {TYPE_NAMES[code]} property cannot hold")
    return values.astype(dtype)


def _alike(columns: list) -> list[int] | None:
    """Each list's length when every item has the same, else None."""
    counts = []
    for c in columns:
        if isinstance(c, tuple):
            lengths = c[0]
            if len(lengths) and not (lengths == lengths[0]).all():
                return None
            counts.append(int(lengths[0]) if len(lengths) else 0)
    return counts


def _encode_binary(columns: list, block: PlyBlock, endian: str) -> bytes:
    counts = _alike(columns)
    if counts is not None:
        items = np.empty(block.count, _fixed_dtype(block.props, counts, endian))
        lists = iter(enumerate(counts))
        for j, c in enumerate(columns):
            if isinstance(c, tuple):
                i, k = next(lists)
                items[f"n{i}"] = c[0]
                items[f"v{i}"] = c[1].reshape(block.count, k)
            else:
                items[f"s{j}"] = c
        return items.tobytes()
    pieces, starts = [], [np.concatenate([[0], np.cumsum(c[0])]) if isinstance(c, tuple) else None
                          for c in columns]
    for item in range(block.count):
        for (_, code, count), c, start in zip(block.props, columns, starts):
            if count is None:
                pieces.append(c[item:item + 1].astype(endian + code).tobytes())
            else:
                lo, hi = start[item], start[item + 1]
                pieces.append(np.array([hi - lo], endian + count).tobytes())
                pieces.append(c[1][lo:hi].astype(endian + code).tobytes())
    return b"".join(pieces)


def exact_format(dtype) -> str:
    """The printf format that writes a value of ``dtype`` so that reading it back as that type
    gives the same value."""
    dtype = np.dtype(dtype)
    if dtype.kind in "biu":
        return "%d"
    return "%.9g" if dtype.itemsize <= 4 else "%.17g"


def _encode_text(columns: list, block: PlyBlock) -> bytes:
    counts = _alike(columns)
    if counts is not None and block.count:  # one table, formatted by numpy
        table, fmts, lists = [], [], iter(counts)
        for (_, code, count), c in zip(block.props, columns):
            if count is None:
                table.append(c.astype(np.float64)[:, None])
                fmts.append(exact_format(code))
            else:
                k = next(lists)
                table.append(c[0].astype(np.float64)[:, None])
                table.append(c[1].astype(np.float64).reshape(block.count, k))
                fmts += [exact_format(count)] + [exact_format(code)] * k
        out = io.BytesIO()
        np.savetxt(out, np.hstack(table), fmt=fmts, delimiter=" ")
        return out.getvalue()
    starts = [np.concatenate([[0], np.cumsum(c[0])]) if isinstance(c, tuple) else None
              for c in columns]
    fmts = [(exact_format(code), exact_format(count) if count else None)
            for _, code, count in block.props]
    lines = []
    for item in range(block.count):
        words = []
        for (fmt, cfmt), c, start in zip(fmts, columns, starts):
            if cfmt is None:
                words.append(fmt % c[item])
            else:
                lo, hi = start[item], start[item + 1]
                words.append(cfmt % (hi - lo))
                words.extend(fmt % v for v in c[1][lo:hi])
        lines.append(" ".join(words) + "\n")
    return "".join(lines).encode("ascii")
