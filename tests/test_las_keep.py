"""LAS/LAZ through ``nglo-rt estimate`` kept whole: every VLR and EVLR (the coordinate reference
system included), the header's fields and every point field; the normals are added as extra
bytes, so the ExtraBytes VLR is the one record that grows.

Records are compared as raw bytes parsed from the files here, not through laspy. The shared
scans are found at ``$NGLO_RT_SCANS``, else ``../shared/data/scans`` beside the repository;
tests that need them skip when they are absent.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from nglo_rt import cli, cli_estimate
from nglo_rt.orient import EstimateInfo

laspy = pytest.importorskip("laspy")

SCANS = Path(os.environ.get("NGLO_RT_SCANS")
             or Path(__file__).resolve().parents[1].parent / "shared" / "data" / "scans")
HAS_LAZ = bool(laspy.LazBackend.detect_available())
HEADER_FIELDS = ["version", "system_identifier", "generating_software", "creation_date",
                 "file_source_id", "uuid", "scales", "offsets"]


# What the stand-in says about the side of its normals (the CLI prints it as a note).
STAND_IN_INFO = EstimateInfo(**{**{f.name: 0.0 for f in dataclasses.fields(EstimateInfo)},
                                "side": "bulge", "closed": False, "parity_checked": True,
                                "seconds": {}})


class Stand_in:
    def __init__(self, **kwargs):
        pass

    def estimate(self, points, *, return_confidence=False, return_info=False, **side):
        d = points - points.mean(axis=0)
        normals = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        out = [normals] + [np.full(len(d), 0.5, np.float32)] * return_confidence + [STAND_IN_INFO] * return_info
        return out[0] if len(out) == 1 else tuple(out)


@pytest.fixture(autouse=True)
def fake(monkeypatch):
    monkeypatch.setattr(cli_estimate, "NormalEstimator", Stand_in)


def run(*args) -> int:
    return cli.main(["estimate", *map(str, args)])


def raw_records(path: Path) -> tuple[list[tuple], list[tuple]]:
    """(VLRs, EVLRs) as (user_id, record_id, description, data) read from the file's bytes."""
    raw = Path(path).read_bytes()
    minor = raw[25]
    header_size, _, count = struct.unpack_from("<HII", raw, 94)
    vlrs, at = [], header_size
    for _ in range(count):
        user, rid, length, desc = struct.unpack_from("<2x16sHH32s", raw, at)
        vlrs.append((user, rid, desc, raw[at + 54: at + 54 + length]))
        at += 54 + length
    evlrs = []
    if minor >= 4:
        at, count = struct.unpack_from("<QI", raw, 235)
        for _ in range(count):
            user, rid, length, desc = struct.unpack_from("<2x16sHQ32s", raw, at)
            evlrs.append((user, rid, desc, raw[at + 60: at + 60 + length]))
            at += 60 + length
    return vlrs, evlrs


LASZIP = (b"laszip encoded".ljust(16, b"\0"), 22204)
EXTRA_BYTES = (b"LASF_Spec".ljust(16, b"\0"), 4)


def others(vlrs: list[tuple]) -> list[tuple]:
    """VLRs other than the compression's and the extra bytes' descriptions."""
    return [v for v in vlrs if v[:2] not in (LASZIP, EXTRA_BYTES)]


def extra_bytes(vlrs: list[tuple]) -> list[bytes]:
    """Each ExtraBytes description without its min and max (bytes 64-112, statistics)."""
    data = b"".join(v[3] for v in vlrs if v[:2] == EXTRA_BYTES)
    return [data[i: i + 64] + data[i + 112: i + 192] for i in range(0, len(data), 192)]


def extra_names(vlrs: list[tuple]) -> list[str]:
    return [d[4:36].rstrip(b"\0").decode() for d in extra_bytes(vlrs)]


def assert_kept(src: Path, out: Path, new: list[str]) -> None:
    """Every record, header field and point field of ``src`` in ``out``; ``new`` added."""
    (vlrs, evlrs), (out_vlrs, out_evlrs) = raw_records(src), raw_records(out)
    assert others(out_vlrs) == others(vlrs)
    assert out_evlrs == evlrs
    assert extra_bytes(out_vlrs)[: len(extra_bytes(vlrs))] == extra_bytes(vlrs)
    assert extra_names(out_vlrs) == extra_names(vlrs) + new
    a, b = laspy.read(src), laspy.read(out)
    for name in HEADER_FIELDS:
        assert np.all(getattr(b.header, name) == getattr(a.header, name)), name
    assert b.header.point_format.id == a.header.point_format.id
    assert b.header.global_encoding.value == a.header.global_encoding.value
    for name in a.point_format.dimension_names:
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)


def outputs(tmp_path: Path) -> list[Path]:
    return [tmp_path / "out.las"] + ([tmp_path / "out.laz"] if HAS_LAZ else [])


@pytest.mark.skipif(not (SCANS / "lidar" / "plane.laz").exists(), reason="no shared scans")
@pytest.mark.skipif(not HAS_LAZ, reason="no LAZ backend")
def test_laz_round_trip_keeps_geotiff_vlrs_and_header(tmp_path):
    src = SCANS / "lidar" / "plane.laz"
    vlrs, _ = raw_records(src)
    assert {v[0].rstrip(b"\0") for v in others(vlrs)} == {b"LASF_Projection"}  # the CRS
    for out in outputs(tmp_path):
        assert run(src, "-o", out, "--confidence") == 0
        assert_kept(src, out, ["nx", "ny", "nz", "confidence"])
        got = laspy.read(out)
        normals = np.column_stack([got.nx, got.ny, got.nz])
        assert normals.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1, rtol=1e-6)


def las14_with_evlr(path: Path, normals_type=None) -> None:
    """LAS 1.4, point format 6, an extra dimension, a three-valued one, a WKT CRS, another VLR
    and an EVLR, header fields all set away from laspy's defaults."""
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = np.array([1e-3, 1e-3, 1e-4]), np.array([1e5, 2e5, 10.0])
    header.system_identifier = "TEST SCANNER"
    header.generating_software = "test_las_keep 1.0"
    header.creation_date = datetime.date(2020, 2, 29)
    header.file_source_id = 17
    header.add_extra_dims([laspy.ExtraBytesParams("amplitude", type=np.float32,
                                                  description="pulse amplitude"),
                           laspy.ExtraBytesParams("echo", type="3u2")])
    if normals_type is not None:
        header.add_extra_dims([laspy.ExtraBytesParams(n, type=normals_type)
                               for n in ("nx", "ny", "nz")])
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr('PROJCS["test"]'))
    header.vlrs.append(laspy.VLR("acme", 7, "acme settings", b"\x01\x02\x03"))
    las = laspy.LasData(header)
    rng = np.random.default_rng(3)
    n = 300
    las.x = 1e5 + rng.uniform(0, 50, n).round(3)
    las.y = 2e5 + rng.uniform(0, 50, n).round(3)
    las.z = 10 + rng.uniform(0, 5, n).round(4)
    las.intensity = rng.integers(0, 65535, n)
    las.return_number, las.number_of_returns = np.full(n, 1), np.full(n, 2)
    las.classification = rng.integers(0, 20, n)
    las.gps_time = np.linspace(1e8, 1e8 + 1, n)
    las.amplitude = rng.normal(size=n).astype(np.float32)
    las.echo = rng.integers(0, 1000, (n, 3))
    las.evlrs = laspy.vlrs.vlrlist.VLRList([laspy.VLR("acme", 8, "waveform notes", bytes(range(256)) * 300)])
    las.write(path)


def test_las14_with_evlr_keeps_every_record(tmp_path):
    src = tmp_path / "in.las"
    las14_with_evlr(src)
    assert len(raw_records(src)[1]) == 1
    for out in outputs(tmp_path):
        assert run(src, "-o", out) == 0
        assert_kept(src, out, ["nx", "ny", "nz"])


def test_las_to_other_formats_notes_what_is_not_kept(tmp_path, capsys):
    src = tmp_path / "in.las"
    las14_with_evlr(src)
    assert run(src, "-o", tmp_path / "out.ply") == 0
    err = capsys.readouterr().err
    assert ("the input's 3 LAS VLR/EVLR record(s) (its coordinate reference system included) "
            "and header fields are not kept in .ply output") in err
    assert "LAS dimension 'echo' has several values per point; not written to .ply output" in err
    # LAS output keeps them, without those notes
    assert run(src, "-o", tmp_path / "out.las") == 0
    assert "not kept" not in capsys.readouterr().err
    np.testing.assert_array_equal(laspy.read(tmp_path / "out.las").echo, laspy.read(src).echo)


def test_input_normals_of_a_narrow_type_are_replaced_with_a_note(tmp_path, capsys):
    src = tmp_path / "in.las"
    las14_with_evlr(src, normals_type=np.int8)
    assert run(src, "-o", tmp_path / "out.las") == 0
    err = capsys.readouterr().err
    assert "the input's extra dimension 'nx' (int8) cannot hold the new values; replaced by a " \
           "float32 one" in err
    got = laspy.read(tmp_path / "out.las")
    assert got.nx.dtype == np.float32
    assert extra_names(raw_records(tmp_path / "out.las")[0]) == ["amplitude", "echo", "nx", "ny",
                                                                  "nz"]
    np.testing.assert_allclose(np.linalg.norm(np.column_stack([got.nx, got.ny, got.nz]),
                                              axis=1), 1, rtol=1e-6)


def test_what_las_output_cannot_keep_is_noted(tmp_path, capsys):
    """Bytes between the VLRs and the points (allowed by the format, dropped by laspy)."""
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.vlrs.append(laspy.VLR("acme", 7, "acme settings", b"\x01\x02\x03"))
    las = laspy.LasData(header)
    las.x, las.y, las.z = np.random.default_rng(1).normal(size=(3, 100)).round(2)
    las.write(tmp_path / "plain.las")
    raw = bytearray((tmp_path / "plain.las").read_bytes())
    start, = struct.unpack_from("<I", raw, 96)
    struct.pack_into("<I", raw, 96, start + 16)
    (tmp_path / "in.las").write_bytes(bytes(raw[:start]) + b"padding-padding!" + bytes(raw[start:]))
    assert run(tmp_path / "in.las", "-o", tmp_path / "out.las") == 0
    err = capsys.readouterr().err
    assert "the 16 bytes between the input's VLRs and its points are not kept" in err
    assert_kept(tmp_path / "in.las", tmp_path / "out.las", ["nx", "ny", "nz"])
