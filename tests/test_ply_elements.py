"""A PLY input's elements other than its vertices (faces, edges, ...) are written again into PLY
output: in their places, with their header lines, every item's values equal (the same bytes when
the output's encoding is the input's), whatever the input's and output's encodings. The files
here are made and read back by a plain item-by-item PLY reader of the test's own."""

from __future__ import annotations

import dataclasses
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from nglo_rt import _stream, cli, cli_estimate, fileio
from nglo_rt.orient import EstimateInfo

N = 300
ENDIAN = {"binary_little_endian": "<", "binary_big_endian": ">"}
STRUCT = {"char": "b", "uchar": "B", "short": "h", "ushort": "H", "int": "i", "uint": "I",
          "float": "f", "double": "d", "uint8": "B", "int32": "i", "uint32": "I",
          "float32": "f"}
INFO = EstimateInfo(**{**{f.name: 0.0 for f in dataclasses.fields(EstimateInfo)},
                       "side": "outward", "closed": True, "parity_checked": True,
                       "rays_decided": 0.9, "seconds": {}, "tiles": 1, "largest_tile": N})


class FakeEstimator:
    """Normals away from the centroid: the file handling is what is tested."""

    def __init__(self, **kwargs):
        pass

    def estimate(self, points, *, orient="auto", viewpoint=None, seed=None,
                 return_confidence=False, return_info=False, tile_points=None):
        d = points - points.mean(axis=0)
        normals = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        return (normals, INFO) if return_info else normals


@pytest.fixture(autouse=True)
def fake(monkeypatch):
    monkeypatch.setattr(cli_estimate, "NormalEstimator", FakeEstimator)
    monkeypatch.setattr(_stream, "CHUNK", 128)  # several chunks a file when streamed


# (element name, [(property name, type, list-count type or None)], items as tuples of values:
# a list property's value is a tuple)
def elements(rng) -> dict[str, tuple]:
    tris = [(tuple(int(v) for v in rng.integers(0, N, 3)), int(rng.integers(0, 256)))
            for _ in range(40)]
    mixed = [(tuple(int(v) for v in rng.integers(0, N, int(rng.integers(3, 6)))),)
             for _ in range(25)]
    return {
        "camera": ([("cx", "float", None), ("cy", "double", None), ("flag", "uchar", None)],
                   [(float(np.float32(rng.normal())), float(rng.normal()), 7),
                    (float(np.float32(0.1)), 1e-300, 255)]),
        "face": ([("vertex_indices", "int", "uchar"), ("material", "uchar", None)], tris),
        "polygon": ([("vertex_index", "uint32", "ushort")], mixed),
        "curve": ([("weights", "float", "uint"), ("knots", "double", "uchar")],
                  [((float(np.float32(1.5)), -2.0), (0.25,)), ((), (1.0, 2.0, 3.0))]),
        "empty": ([("a", "short", None)], []),
    }


def ply_bytes(fmt: str, points: np.ndarray, others: dict, before: tuple[str, ...] = ()) -> bytes:
    """A PLY file: the elements named in ``before``, the vertices (double x y z), the rest."""
    head = ["ply", f"format {fmt} 1.0", "comment made by the test"]
    order = [*before, "vertex", *(k for k in others if k not in before)]
    body = []
    for name in order:
        props, items = (([("x", "double", None), ("y", "double", None), ("z", "double", None)],
                         [tuple(p) for p in points.tolist()]) if name == "vertex"
                        else others[name])
        head.append(f"element {name} {len(items)}")
        head += [f"property list {c} {t} {p}" if c else f"property {t} {p}" for p, t, c in props]
        for item in items:
            body.append(encode_item(fmt, props, item))
    head.append("end_header")
    return ("\n".join(head) + "\n").encode() + b"".join(body)


def encode_item(fmt: str, props, item) -> bytes:
    if fmt == "ascii":
        words = []
        for (_, t, c), v in zip(props, item):
            values = v if c else (v,)
            words += ([str(len(values))] if c else []) + [
                repr(x) if STRUCT[t] in "fd" else str(x) for x in values]
        return (" ".join(words) + "\n").encode()
    e = ENDIAN[fmt]
    out = b""
    for (_, t, c), v in zip(props, item):
        values = v if c else (v,)
        if c:
            out += struct.pack(e + STRUCT[c], len(values))
        out += struct.pack(e + STRUCT[t] * len(values), *values)
    return out


def read_ply(raw: bytes) -> tuple[str, list[str], dict[str, list], dict[str, bytes]]:
    """(format, element names in order, name -> items, name -> its data's bytes) of a whole PLY
    file, item by item."""
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    lines = raw[:end].decode().splitlines()
    fmt = lines[1].split()[1]
    decl = []
    for line in lines:
        w = line.split()
        if w[0] == "element":
            decl.append((w[1], int(w[2]), []))
        elif w[0] == "property":
            decl[-1][2].append((w[-1], w[-2], w[2] if w[1] == "list" else None))
    data, out, spans = raw[end:], {}, {}
    text = data.split(b"\n") if fmt == "ascii" else None
    pos = 0  # a line (ASCII) or a byte (binary)
    for name, count, props in decl:
        items, first = [], pos
        for _ in range(count):
            item = []
            if fmt == "ascii":
                words, at = text[pos].decode().split(), 0
                pos += 1
            for _, t, c in props:
                if fmt == "ascii":
                    k = int(words[at]) if c else 1
                    at += 1 if c else 0
                    values = tuple(number(x, t) for x in words[at:at + k])
                    at += k
                else:
                    e, k = ENDIAN[fmt], 1
                    if c:
                        k = struct.unpack_from(e + STRUCT[c], data, pos)[0]
                        pos += struct.calcsize(e + STRUCT[c])
                    values = struct.unpack_from(e + STRUCT[t] * k, data, pos)
                    pos += struct.calcsize(e + STRUCT[t] * k)
                item.append(values if c else values[0])
            if fmt == "ascii":
                assert at == len(words)
            items.append(tuple(item))
        out[name] = items
        spans[name] = (b"\n".join(text[first:pos]) if fmt == "ascii" else data[first:pos])
    assert (text[pos:] in ([], [b""]) if fmt == "ascii" else pos == len(data))  # nothing left
    return fmt, [d[0] for d in decl], out, spans


def number(token: str, t: str):
    """An ASCII value as its type holds it (a float property is float32)."""
    if STRUCT[t] == "f":
        return float(np.float32(float(token)))
    return float(token) if STRUCT[t] == "d" else int(token)


def points() -> np.ndarray:
    rng = np.random.default_rng(1)
    p = rng.normal(size=(N, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def estimate(src: Path, out: Path, *options) -> int:
    return cli.main(["estimate", str(src), "-o", str(out), *map(str, options)])


@pytest.mark.parametrize("out_ascii", [False, True])
@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
def test_every_element_is_written_again(tmp_path, fmt, out_ascii):
    others = elements(np.random.default_rng(0))
    src = tmp_path / "in.ply"
    src.write_bytes(ply_bytes(fmt, points(), others, before=("camera",)))
    options = ["--ascii"] if out_ascii else []
    assert estimate(src, tmp_path / "out.ply", *options) == 0
    raw = (tmp_path / "out.ply").read_bytes()
    out_fmt, order, items, spans = read_ply(raw)
    assert out_fmt == ("ascii" if out_ascii else "binary_little_endian")
    assert order == ["camera", "vertex", "face", "polygon", "curve", "empty"]
    in_fmt, _, given, given_spans = read_ply(src.read_bytes())
    for name in others:
        assert items[name] == given[name], name  # every value, float32 and double included
    np.testing.assert_array_equal(np.array([v[:3] for v in items["vertex"]]), points())
    header = raw[: raw.index(b"end_header")].decode()
    assert "property list ushort uint32 vertex_index" in header  # spelled as the input did
    if in_fmt == out_fmt:  # the input's own bytes
        for name in others:
            assert spans[name] == given_spans[name], name


def test_streamed_and_whole_cloud_outputs_are_the_same(tmp_path, monkeypatch):
    src = tmp_path / "in.ply"
    src.write_bytes(ply_bytes("binary_big_endian", points(), elements(np.random.default_rng(2)),
                              before=("camera", "polygon")))
    opened = _stream.open_streamed(src, tmp_path / "x.ply", ["nx", "ny", "nz"], None)
    assert opened is not None and opened.notes == []  # lists before the vertices stream too
    assert estimate(src, tmp_path / "stream.ply") == 0
    monkeypatch.setattr(_stream, "ENABLED", False)
    assert estimate(src, tmp_path / "whole.ply") == 0
    assert (tmp_path / "stream.ply").read_bytes() == (tmp_path / "whole.ply").read_bytes()
    _, order, _, _ = read_ply((tmp_path / "stream.ply").read_bytes())
    assert order[:3] == ["camera", "polygon", "vertex"]


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_an_element_the_file_ends_within_is_dropped_with_a_note(tmp_path, capsys, fmt):
    others = elements(np.random.default_rng(3))
    full = ply_bytes(fmt, points(), {"face": others["face"], "curve": others["curve"]})
    src = tmp_path / "in.ply"
    cut = full.rindex(b"\n", 0, len(full) - 60) if fmt == "ascii" else len(full) - 60
    src.write_bytes(full[:cut])  # inside the faces; the curves are gone
    assert estimate(src, tmp_path / "out.ply") == 0
    err = capsys.readouterr().err
    assert "dropped PLY element 'face' (40 items): its data is cut short or malformed" in err
    assert "dropped PLY element 'curve' (2 items)" in err
    _, order, items, _ = read_ply((tmp_path / "out.ply").read_bytes())
    assert order == ["vertex"] and len(items["vertex"]) == N


def test_an_input_changed_before_the_output_is_written_fails_cleanly(tmp_path, monkeypatch):
    src = tmp_path / "in.ply"
    src.write_bytes(ply_bytes("ascii", points(), {"face": elements(np.random.default_rng(4))["face"]}))
    cloud = fileio.read_cloud(src)
    assert [b.name for b in cloud.ply_elements] == ["face"]
    src.write_bytes(src.read_bytes() + b"\n")
    os.utime(src, ns=(1, 1))
    with pytest.raises(fileio.CloudFileError, match="changed after it was read.*'face'"):
        fileio.write_cloud(tmp_path / "out.ply", cloud)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.ply"]  # no output, no temporary


def test_items_without_values_are_not_written_as_more_ascii_lines_than_the_input_has_bytes(tmp_path):
    # A binary element without properties takes no bytes whatever its count; as ASCII each item
    # is a line. The fuzzer's count of 2.4e26 raised OverflowError (a crash) writing them.
    src = tmp_path / "in.ply"
    raw = ply_bytes("binary_little_endian", points(), {"marker": ([], [()] * 5)})
    src.write_bytes(raw)
    fileio.write_cloud(tmp_path / "out5.ply", fileio.read_cloud(src), ascii=True)
    again = fileio.read_cloud(tmp_path / "out5.ply")
    assert [(b.name, b.count) for b in again.ply_elements] == [("marker", 5)]
    for count in (2 * len(raw), 244444444444444444444444444):
        src.write_bytes(raw.replace(b"element marker 5", f"element marker {count}".encode()))
        cloud = fileio.read_cloud(src)
        assert [(b.name, b.count) for b in cloud.ply_elements] == [("marker", count)]
        fileio.write_cloud(tmp_path / "out.ply", cloud)  # binary: no bytes, as in the input
        assert fileio.read_cloud(tmp_path / "out.ply").ply_elements[0].count == count
        with pytest.raises(fileio.CloudFileError, match="'marker' has .* items with no values"):
            fileio.write_cloud(tmp_path / "out.ply", cloud, ascii=True)


def test_a_vertex_count_beyond_any_file_before_other_elements_is_a_clear_error(tmp_path):
    # The fuzzer's count of 3e121 overflowed the seek past the vertices (ValueError, a crash).
    src = tmp_path / "in.ply"
    raw = ply_bytes("binary_little_endian", points(), {"face": elements(np.random.default_rng(6))["face"]})
    for count in (100 * N, 3 * 10 ** 121):
        src.write_bytes(raw.replace(f"element vertex {N}".encode(), f"element vertex {count}".encode()))
        with pytest.raises(fileio.CloudFileError, match=f"truncated PLY file: .* of {count} vertices"):
            fileio.read_cloud(src)


def test_a_bad_ascii_value_is_an_error_naming_the_element(tmp_path, capsys):
    src = tmp_path / "in.ply"
    src.write_bytes(ply_bytes("ascii", points(), {"face": elements(np.random.default_rng(5))["face"]})
                    .replace(b"\n3 ", b"\n3 x", 1))  # "x12": not a number
    assert estimate(src, tmp_path / "out.ply") == 1  # binary output: the values must be read
    assert "element 'face' holds a value that is not a number" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.ply"]
    assert estimate(src, tmp_path / "out.ply", "--ascii") == 0  # ASCII output copies the lines


def test_other_formats_say_the_elements_are_not_kept(tmp_path, capsys):
    src = tmp_path / "in.ply"
    src.write_bytes(ply_bytes("binary_little_endian", points(), elements(np.random.default_rng(6))))
    assert estimate(src, tmp_path / "out.xyz") == 0
    err = capsys.readouterr().err
    for name, count in [("face", 40), ("polygon", 25), ("curve", 2), ("camera", 2), ("empty", 0)]:
        assert f"PLY element '{name}' ({count} items) is not kept in .xyz output" in err
