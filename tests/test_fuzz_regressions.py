"""Inputs the reader fuzzers (tests/fuzz/) found: each must give CloudFileError, promptly.

Each test builds its input from a valid file, changing only the bytes the finding needs, so
that the test says what was wrong with the input.
"""

from __future__ import annotations

import struct
import threading
from pathlib import Path

import numpy as np
import pytest

from nglo_rt import fileio


def _read_within(path: Path, seconds: float = 20.0):
    """read_cloud on a thread: a hang fails the test instead of stalling the suite."""
    out: dict = {}

    def run():
        try:
            out["cloud"] = fileio.read_cloud(path)
        except BaseException as exc:  # noqa: BLE001  (reported below)
            out["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"read_cloud({path.name}) still running after {seconds} s"
    return out


def _small_las(path: Path, version: str = "1.2") -> bytearray:
    laspy = pytest.importorskip("laspy")
    header = laspy.LasHeader(point_format=0, version=version)
    las = laspy.LasData(header)
    las.x, las.y, las.z = np.arange(3.0), np.ones(3), np.zeros(3)
    las.write(path)
    return bytearray(path.read_bytes())


def test_las_header_claiming_a_billion_vlrs_is_refused(tmp_path):
    # laspy reads as many VLRs as the header claims, past the end of the file: it hung.
    path = tmp_path / "vlrs.las"
    raw = _small_las(path)
    struct.pack_into("<I", raw, 100, 1_500_000_000)  # number of VLRs
    path.write_bytes(raw)
    out = _read_within(path)
    assert isinstance(out.get("error"), fileio.CloudFileError), out
    assert "VLR" in str(out["error"])


def test_las14_header_claiming_a_billion_evlrs_is_refused(tmp_path):
    path = tmp_path / "evlrs.las"
    raw = _small_las(path, "1.4")
    struct.pack_into("<QI", raw, 235, 400, 1_500_000_000)  # start of first EVLR, EVLR count
    path.write_bytes(raw)
    out = _read_within(path)
    assert isinstance(out.get("error"), fileio.CloudFileError), out
    assert "EVLR" in str(out["error"])


def test_las_with_true_vlr_counts_still_reads(tmp_path):
    path = tmp_path / "ok.las"
    _small_las(path, "1.4")
    out = _read_within(path)
    assert "cloud" in out, out
    assert out["cloud"].points.shape == (3, 3)


def test_npy_header_with_unclosed_bracket_is_cloud_file_error(tmp_path):
    # A header dict cut open: numpy's header filter raised tokenize.TokenError, not ValueError.
    path = tmp_path / "bracket.npy"
    np.save(path, np.arange(6.0).reshape(2, 3))
    raw = bytearray(path.read_bytes())
    end = raw.index(b"}")
    raw[end:end + 1] = b" "  # the closing brace gone; the header length stays the same
    path.write_bytes(raw)
    out = _read_within(path)
    assert isinstance(out.get("error"), fileio.CloudFileError), out


def test_npy_descr_with_unclosed_shape_is_cloud_file_error(tmp_path):
    # descr '(1,2f8': numpy parses the shape with ast.literal_eval, which raised SyntaxError.
    path = tmp_path / "descr.npy"
    np.save(path, np.arange(6.0).reshape(2, 3))
    raw = path.read_bytes()
    # 3 bytes longer: take 3 of the header's padding spaces, so its length stays right
    raw = raw.replace(b"'<f8'", b"'(1,2f8'").replace(b"   \n", b"\n", 1)
    path.write_bytes(raw)
    out = _read_within(path)
    assert isinstance(out.get("error"), fileio.CloudFileError), out


def test_npy_shape_beyond_any_size_is_cloud_file_error(tmp_path):
    # (0, 3444...4): numpy's memory map overflows computing the size (OverflowError).
    path = tmp_path / "huge.npy"
    np.save(path, np.zeros((2, 3)))
    raw = path.read_bytes()
    start = raw.index(b"(2, 3)")
    header_end = raw.index(b"\n")
    shape = b"(0, " + b"4" * 50 + b")"
    padded = raw[:start] + shape + raw[start + 6:header_end]
    padded = padded[:header_end] if len(padded) > header_end else padded.ljust(header_end)
    path.write_bytes(padded + raw[header_end:])
    out = _read_within(path)
    assert isinstance(out.get("error"), fileio.CloudFileError), out


def test_laz_chunk_table_claiming_billions_of_chunks_is_refused(tmp_path):
    # The LAZ decoder allocated 44 GB for the claimed chunk table and aborted the process
    # (a Rust allocation failure, no exception): the count is now checked first. Run in a child
    # process so that a regression fails this test instead of killing the suite.
    import subprocess
    import sys

    laspy = pytest.importorskip("laspy")
    if not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend")
    path = tmp_path / "chunks.laz"
    header = laspy.LasHeader(point_format=0, version="1.2")
    las = laspy.LasData(header)
    las.x, las.y, las.z = np.arange(100.0), np.ones(100), np.zeros(100)
    las.write(path)
    raw = bytearray(path.read_bytes())
    start = struct.unpack_from("<I", raw, 96)[0]
    table = struct.unpack_from("<q", raw, start)[0]
    struct.pack_into("<I", raw, table + 4, 2_772_138_617)
    path.write_bytes(bytes(raw))
    code = ("import sys; from nglo_rt import fileio\n"
            "try:\n    fileio.read_cloud(sys.argv[1])\nexcept fileio.CloudFileError as e:\n"
            "    print('refused:', e)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("refused:") and "chunk table" in proc.stdout


def test_laz_with_a_true_chunk_table_still_reads(tmp_path):
    laspy = pytest.importorskip("laspy")
    if not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend")
    path = tmp_path / "ok.laz"
    las = laspy.LasData(laspy.LasHeader(point_format=0, version="1.2"))
    las.x, las.y, las.z = np.arange(100.0), np.ones(100), np.zeros(100)
    las.write(path)
    assert fileio.read_cloud(path).points.shape == (100, 3)


# A LAZ file whose compressed points make the LAZ decoder panic ("capacity overflow"): the panic
# reaches Python as pyo3's PanicException, a BaseException that escaped the reader.
_LAZ_DECODER_PANIC = (
    "TEFTRgAAAAAAAAAAAAAAAAAAAAAAAAAAAQJPVEhFUgAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAGxhc3B5IDIuNy"
    "4wAAAAAAAAAAAAAAAAAAAAAAAAAAAAXQHqB+MAQQEAAAEAAACAFAAFAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA6jDDi"
    "jnlFPjqMMOKOeUU+Ooww4o55RT4U2rYwQOtXQBJUJch+D1dADzrbxgjFVkCj43wskbFaQBTatjBA61dA1zDCrxpgW0"
    "ASVCXIfg9XQNTNl4WIWFpADzrbxgjFVkAAAGxhc3ppcCBlbmNvZGVkAAC8VigAaHR0cDovL2xhc3ppcC5vcmcAAAAA"
    "AAAAAAAAAAAAAAACAAAAAgIAAAAAAABQwwAA/////////////////////wEABgAUAAIAmAEAAAAAAAAAAAAAC30JNg"
    "AAAAAAAAAAAAAAAAO8lzkS/HPALyWvr2jSgjkl77N/PlTW9YrIdmR5ejulZYfdhvP5HhmycMCyz4Sv1p0RqiP+YlAp"
    "AAAAAAAAAAEAAAAyBgAAAA=="
)


def test_laz_decoder_panic_is_cloud_file_error(tmp_path):
    # The parallel decoder panicked on it; the sequential one now used decodes it (its bytes are
    # damaged, so the points are whatever they decode to). Either way nothing but a cloud or a
    # CloudFileError may come out.
    import base64

    laspy = pytest.importorskip("laspy")
    if not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend")
    path = tmp_path / "panic.las"
    path.write_bytes(base64.b64decode(_LAZ_DECODER_PANIC))
    out = _read_within(path)
    if "error" in out:
        assert isinstance(out["error"], fileio.CloudFileError), out
    else:
        assert out["cloud"].points.shape == (5, 3)


def test_laz_chunk_size_of_billions_reads_without_allocating_a_chunk(tmp_path):
    # The LAZ VLR sets how many points a chunk holds; the parallel LAZ decoder allocated that many
    # (4.28e9 points: 85 GB) and aborted the process. Reading now decodes point by point. The
    # file stays valid (its 100 points are one chunk), so it must read whole; in a child process
    # so that a regression fails this test instead of killing the suite.
    import subprocess
    import sys

    laspy = pytest.importorskip("laspy")
    if not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend")
    path = tmp_path / "huge_chunks.laz"
    las = laspy.LasData(laspy.LasHeader(point_format=0, version="1.2"))
    las.x, las.y, las.z = np.arange(100.0), np.ones(100), np.zeros(100)
    las.write(path)
    raw = bytearray(path.read_bytes())
    vlr = raw.index(b"laszip encoded") - 2  # a VLR header: reserved u16, then the user id
    struct.pack_into("<I", raw, vlr + 54 + 12, 4_278_240_080)  # the LAZ VLR's chunk size
    path.write_bytes(bytes(raw))
    code = ("import sys; from nglo_rt import fileio\n"
            "c = fileio.read_cloud(sys.argv[1])\nprint(c.points.shape, c.points[:, 0].sum())\n")
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["(100,", "3)", str(np.arange(100.0).sum())]


def test_las_extra_dimension_named_like_a_coordinate(tmp_path):
    # An extra dimension named "x": laspy's las["x"] is the scaled x coordinate, so the reader
    # returned the coordinates as an attribute "x" (the fuzzer's check: no attribute may be named
    # like a coordinate) and the extra values were not what the file holds. It is not an
    # attribute; other formats say they do not hold it, and LAS output (which laspy cannot
    # write with that name) is refused, naming it.
    laspy = pytest.importorskip("laspy")
    path = tmp_path / "xdim.las"
    las = laspy.LasData(laspy.LasHeader(point_format=0, version="1.2"))
    las.x, las.y, las.z = np.arange(5.0), np.ones(5), np.zeros(5)
    las.add_extra_dim(laspy.ExtraBytesParams("q", type=np.int16))
    las.q = np.arange(5, dtype=np.int16) * 7
    las.write(path)
    raw = bytearray(path.read_bytes())
    name = raw.index(b"q\0\0\0", raw.index(b"LASF_Spec"))  # the descriptor's 32-byte name field
    raw[name] = ord("x")
    path.write_bytes(bytes(raw))
    cloud = fileio.read_cloud(path)
    assert not {"x", "y", "z"} & set(cloud.attributes)
    np.testing.assert_array_equal(cloud.points[:, 0], np.arange(5.0))
    with pytest.raises(fileio.CloudFileError, match="extra dimension 'x' shares its name"):
        fileio.write_cloud(tmp_path / "out.las", cloud)
    assert not (tmp_path / "out.las").exists()
    notes = fileio.write_cloud(tmp_path / "out.ply", cloud)
    assert any("'x' shares its name with a coordinate" in n for n in notes), notes
