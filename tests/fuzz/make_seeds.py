"""Writes the fuzzers' seed corpora: small valid files for each reader, valid C API inputs.

Usage: python make_seeds.py OUTDIR  (creates OUTDIR/<harness>/ for every harness of run_fuzzers.sh)

Seeds are generated rather than stored so that they always match the current writers; each is
a few hundred bytes, enough for the fuzzer to learn the structure of every format.
"""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np

from nglo_rt import fileio


def _cloud(n: int, seed: int, attributes: bool) -> fileio.PointCloud:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    attrs = {}
    if attributes:
        attrs = {"intensity": rng.integers(0, 65535, n).astype(np.uint16),
                 "nx": rng.normal(size=n).astype(np.float32)}
    return fileio.PointCloud(p * 10 + 100, attrs)


def _write(path: Path, cloud: fileio.PointCloud, **kw) -> None:
    fileio.write_cloud(path, cloud, **kw)


def ply(out: Path) -> None:
    _write(out / "binary.ply", _cloud(6, 1, True))
    _write(out / "ascii.ply", _cloud(5, 2, True), ascii=True)
    c32 = _cloud(4, 3, False)
    c32.coord_dtype = np.dtype(np.float32)
    _write(out / "binary_f32.ply", c32)
    # A face element before the vertices, big-endian: the skipping path of the binary reader.
    faces = struct.pack(">B3i", 3, 0, 1, 2) + struct.pack(">B3i", 3, 1, 2, 3)
    verts = np.arange(12, dtype=">f4").tobytes()
    (out / "faces_first_be.ply").write_bytes(
        b"ply\nformat binary_big_endian 1.0\ncomment faces first\nelement face 2\n"
        b"property list uchar int vertex_indices\nelement vertex 4\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n" + faces + verts)
    (out / "faces_first_ascii.ply").write_bytes(
        b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\n"
        b"element vertex 3\nproperty double x\nproperty double y\nproperty double z\n"
        b"property uchar red\nend_header\n3 0 1 2\n0 0 0 255\n1 0 0 0\n0 1 0 7\n")
    # Elements after the vertices, kept in the output: lists of varying length, two lists in an
    # item, a scalar-only element (the harness writes them again, binary and ASCII).
    after = (b"element face 2\nproperty list uchar int vertex_indices\nelement curve 1\n"
             b"property list ushort float w\nproperty list uchar double k\nelement cam 1\n"
             b"property short a\nend_header\n")
    head = (b"element vertex 3\nproperty float x\nproperty float y\nproperty float z\n")
    (out / "elements_after_le.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\n" + head + after
        + np.arange(9, dtype="<f4").tobytes() + struct.pack("<B3iB4i", 3, 0, 1, 2, 4, 0, 1, 2, 0)
        + struct.pack("<H2fBd", 2, 0.5, -1.0, 1, 2.5) + struct.pack("<h", -7))
    (out / "elements_after_ascii.ply").write_bytes(
        b"ply\nformat ascii 1.0\n" + head + after
        + b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n4 0 1 2 0\n2 0.5 -1 1 2.5\n-7\n")


def text(out: Path) -> None:
    _write(out / "plain.xyz", _cloud(5, 4, False))
    _write(out / "attrs.xyz", _cloud(4, 5, True))
    _write(out / "attrs.csv", _cloud(4, 6, True))
    (out / "comments.txt").write_bytes(b"# x y z w\n\n1 2 3 4 # trailing\n5 6 7 8\n\n9 10 11 12\n")
    (out / "header.csv").write_bytes(b"\xef\xbb\xbfX,Y,Z\r\n1.5,2,3\r\n-4e3,5,6\r\n")


def npy(out: Path) -> None:
    for name, a in {"f64.npy": np.arange(12.0).reshape(4, 3),
                    "f32_wide.npy": np.arange(15, dtype=np.float32).reshape(3, 5),
                    "i16.npy": np.arange(9, dtype=np.int16).reshape(3, 3),
                    "fortran.npy": np.asfortranarray(np.arange(12.0).reshape(4, 3)),
                    "big_endian.npy": np.arange(6, dtype=">f8").reshape(2, 3)}.items():
        np.save(out / name, a, allow_pickle=False)


def las(out: Path) -> None:
    _write(out / "plain.las", _cloud(5, 7, False))
    _write(out / "attrs.las", _cloud(4, 8, True))
    _write(out / "plain.laz", _cloud(5, 9, False))
    # A LAZ VLR whose chunk holds 4.28e9 points (the parallel LAZ decoder once allocated them).
    raw = bytearray((out / "plain.laz").read_bytes())
    vlr = raw.index(b"laszip encoded") - 2
    struct.pack_into("<I", raw, vlr + 54 + 12, 4_278_240_080)
    (out / "huge_chunk_size.laz").write_bytes(bytes(raw))


def c_api(out: Path) -> None:
    """One input per entry point: header (entry, n, k, threads, m, seed) then float64 points."""
    rng = np.random.default_rng(10)
    p = rng.normal(size=(40, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    for op, (n, k, m) in enumerate([(20, 4, 0), (12, 3, 4), (16, 5, 3), (20, 8, 0), (40, 0, 0)]):
        header = bytes([op, n, k, 1 + op % 4, m, op, 0, 0])
        (out / f"entry{op}.bin").write_bytes(header + p[: n + m].astype("<f8").tobytes())
    # Squared distances beyond float64 (kNN rows once came back partly unwritten).
    far = np.array([[1e200, 0, 0], [0, 0, 0], [1, 0, 0], [2e200, 0, 0]])
    (out / "knn_overflow.bin").write_bytes(bytes([0, 2, 2, 0, 0, 0, 0, 0]) + far[:2].tobytes())
    (out / "knn_query_overflow.bin").write_bytes(bytes([1, 3, 3, 0, 1, 0, 0, 0])
                                                 + far[[1, 2, 3, 0]].tobytes())


def main(argv: list[str]) -> None:
    root = Path(argv[1])
    for make in (ply, text, npy, las, c_api):
        folder = root / make.__name__
        folder.mkdir(parents=True, exist_ok=True)
        make(folder)


if __name__ == "__main__":
    main(sys.argv)
