"""Streamed files (nglo_rt._stream): ``nglo-rt estimate`` on LAS/LAZ, binary PLY and NPY reads
only the coordinates (and sensor attributes) before estimating and writes the output from the
input's records a chunk at a time. Its outputs must be the bytes the whole-cloud path writes.

The estimator is replaced by a fast deterministic fake (the I/O is what is tested here); small
chunks make every file span several."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from nglo_rt import _stream, cli, cli_estimate, fileio
from nglo_rt.orient import EstimateInfo

N = 700
INFO = EstimateInfo(**{**{f.name: 0.0 for f in dataclasses.fields(EstimateInfo)},
                       "side": "outward", "closed": True, "parity_checked": True,
                       "rays_decided": 0.9, "seconds": {}, "tiles": 1, "largest_tile": N})


class FakeEstimator:
    """Normals pointing away from the centroid, confidence from the distance."""

    calls: list = []

    def __init__(self, **kwargs):
        pass

    def estimate(self, points, *, orient="auto", viewpoint=None, seed=None,
                 return_confidence=False, return_info=False, tile_points=None):
        FakeEstimator.calls.append((points.copy(), viewpoint))
        d = points - points.mean(axis=0)
        r = np.linalg.norm(d, axis=1, keepdims=True)
        normals = (d / r).astype(np.float32)
        out = (normals,) + (((r[:, 0] / r.max()).astype(np.float32),) if return_confidence else ())
        out += (INFO,) if return_info else ()
        return out[0] if len(out) == 1 else out


@pytest.fixture(autouse=True)
def fake(monkeypatch):
    FakeEstimator.calls = []
    monkeypatch.setattr(cli_estimate, "NormalEstimator", FakeEstimator)
    monkeypatch.setattr(_stream, "CHUNK", 256)  # several chunks a file


def sphere(n: int = N, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True) * (3.0, 2.0, 1.0) + (1000.0, -50.0, 7.0)


def run_both(src: Path, tmp: Path, monkeypatch, *options, ext: str | None = None) -> tuple:
    """(streamed output bytes, whole-cloud output bytes, stderr lines of each) of one input."""
    ext = ext or src.suffix
    outs = []
    for streamed in (True, False):
        monkeypatch.setattr(_stream, "ENABLED", streamed)
        out = tmp / f"{'stream' if streamed else 'whole'}{ext}"
        before = src.read_bytes()
        assert cli.main(["estimate", str(src), "-o", str(out), *map(str, options)]) == 0
        assert src.read_bytes() == before  # the input is never modified
        outs.append(out.read_bytes())
    monkeypatch.setattr(_stream, "ENABLED", True)
    return outs


def streamed_was_used(monkeypatch, src, tmp):
    """open_streamed takes the input (rather than returning None for the whole-cloud path)."""
    out = tmp / f"probe{src.suffix}"
    return _stream.open_streamed(src, out, ["nx", "ny", "nz"], None) is not None


# ---------------------------------------------------------------------------------------- LAS

laspy = pytest.importorskip("laspy")
from laspy.vlrs.vlrlist import VLRList  # noqa: E402


def las_file(path: Path, *, version: str, point_format: int, evlr: bool = False,
             normals_dim: str | None = None, n: int = N) -> Path:
    p = sphere(n)
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.scales, header.offsets = (0.0001, 0.0001, 0.0001), (1000, -50, 0)
    params = [laspy.ExtraBytesParams("sensor_x", "f8"), laspy.ExtraBytesParams("sensor_y", "f8"),
              laspy.ExtraBytesParams("sensor_z", "f8"), laspy.ExtraBytesParams("quality", "u2"),
              laspy.ExtraBytesParams("pair", "3i2")]
    if normals_dim:
        params += [laspy.ExtraBytesParams(c, normals_dim) for c in ("nx", "ny", "nz")]
    header.add_extra_dims(params)
    header.vlrs.append(laspy.VLR("nglo_test", 42, "kept byte for byte", bytes(range(200))))
    las = laspy.LasData(header)
    las.x, las.y, las.z = p[:, 0], p[:, 1], p[:, 2]
    rng = np.random.default_rng(1)
    las.intensity = rng.integers(0, 65535, n).astype(np.uint16)
    las.classification = rng.integers(0, 20, n).astype(np.uint8)
    las.return_number = rng.integers(1, 4, n).astype(np.uint8)
    las.sensor_x, las.sensor_y, las.sensor_z = (np.full(n, v) for v in (1000.0, -50.0, 30.0))
    las.quality = rng.integers(0, 100, n).astype(np.uint16)
    las.pair = rng.integers(-99, 99, (n, 3)).astype(np.int16)
    if evlr:
        las.evlrs = VLRList([laspy.VLR("nglo_test", 7, "an EVLR", b"EVLR payload" * 30)])
    las.write(str(path))
    return path


@pytest.mark.parametrize("version, point_format, evlr", [("1.2", 3, False), ("1.4", 6, True)])
def test_las_streamed_equals_whole(tmp_path, monkeypatch, version, point_format, evlr):
    src = las_file(tmp_path / "in.las", version=version, point_format=point_format, evlr=evlr)
    assert streamed_was_used(monkeypatch, src, tmp_path)
    streamed, whole = run_both(src, tmp_path, monkeypatch, "--confidence")
    assert streamed == whole
    out = laspy.read(str(tmp_path / "stream.las"))
    ref = laspy.read(str(src))
    assert len(out.points) == N  # count and order kept
    np.testing.assert_array_equal(out.X, ref.X)
    np.testing.assert_array_equal(out.pair, ref.pair)
    assert [(v.user_id, v.record_id, v.record_data) for v in out.vlrs if v.user_id == "nglo_test"] \
        == [("nglo_test", 42, bytes(range(200)))]
    if evlr:
        assert [v.record_data for v in out.evlrs] == [b"EVLR payload" * 30]
    (ebv,) = out.header.vlrs.get("ExtraBytesVlr")  # each dimension's range over every point
    for eb in ebv.extra_bytes_structs:
        values = np.asarray(out.points.array[eb.format_name()]).reshape(N, -1)
        np.testing.assert_array_equal(eb._raw_min(), values.min(axis=0))
        np.testing.assert_array_equal(eb._raw_max(), values.max(axis=0))


def test_las_existing_float_normals_and_sensor_dims(tmp_path, monkeypatch, capsys):
    src = las_file(tmp_path / "in.las", version="1.4", point_format=7, evlr=True, normals_dim="f8")
    streamed, whole = run_both(src, tmp_path, monkeypatch, "--sensor-dims",
                               "sensor_x,sensor_y,sensor_z")
    assert streamed == whole
    assert "the input's normals (nx ny nz) are replaced" in capsys.readouterr().err
    viewpoints = [v for _, v in FakeEstimator.calls]
    np.testing.assert_array_equal(viewpoints[0], viewpoints[1])
    assert viewpoints[0].shape == (N, 3) and (viewpoints[0] == (1000.0, -50.0, 30.0)).all()


def test_las_int_normals_take_the_whole_cloud_path(tmp_path, monkeypatch):
    src = las_file(tmp_path / "in.las", version="1.2", point_format=1, normals_dim="i1")
    assert not streamed_was_used(monkeypatch, src, tmp_path)  # replaced by float32, with a note


def test_las_to_laz_and_laz_to_laz(tmp_path, monkeypatch):
    if not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend (pip install 'laspy[lazrs]')")
    monkeypatch.setattr(_stream, "CHUNK", 100_000)  # LAZ chunks of 50,000 points: 2 per chunk
    src = las_file(tmp_path / "in.las", version="1.4", point_format=6, evlr=True, n=120_000)
    streamed, whole = run_both(src, tmp_path, monkeypatch, ext=".laz")
    assert streamed == whole
    laz = tmp_path / "in.laz"
    laz.write_bytes(streamed)
    (tmp_path / "x").mkdir()
    streamed, whole = run_both(laz, tmp_path / "x", monkeypatch, "--confidence")
    assert streamed == whole
    assert len(laspy.read(str(tmp_path / "x" / "stream.laz")).points) == 120_000


def test_truncated_laz_is_a_clear_error_and_leaves_no_output(tmp_path, monkeypatch, capsys):
    if not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend (pip install 'laspy[lazrs]')")
    src = las_file(tmp_path / "in.las", version="1.2", point_format=3, n=3000)
    laz = tmp_path / "cut.laz"
    laspy.read(str(src)).write(str(laz))
    data = laz.read_bytes()
    laz.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out" / "o.laz"
    out.parent.mkdir()
    assert cli.main(["estimate", str(laz), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"nglo-rt: error: {laz}: ") and err.count("\n") == 1
    assert list(out.parent.iterdir()) == []
    assert laz.read_bytes() == data[: len(data) // 2]


def test_truncated_las_is_a_clear_error(tmp_path, capsys):
    src = las_file(tmp_path / "in.las", version="1.4", point_format=6)
    data = src.read_bytes()
    src.write_bytes(data[: len(data) - 500])
    with pytest.raises(fileio.CloudFileError, match="truncated LAS file"):
        _stream.open_streamed(src, tmp_path / "o.las", ["nx", "ny", "nz"], None)
    assert cli.main(["estimate", str(src), "-o", str(tmp_path / "o.las")]) == 1
    assert "truncated LAS file" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.las"]


# ------------------------------------------------------------------------------ PLY and NPY

def ply_file(path: Path, endian: str, *, before: bool = False, n: int = N) -> Path:
    p = sphere(n)
    rng = np.random.default_rng(2)
    dtype = np.dtype([("x", endian + "f4"), ("y", endian + "f4"), ("z", endian + "f4"),
                      ("red", "u1"), ("quality", endian + "i2"), ("weight", endian + "f8"),
                      ("sx", endian + "f8"), ("sy", endian + "f8"), ("sz", endian + "f8")])
    rows = np.zeros(n, dtype)
    rows["x"], rows["y"], rows["z"] = p.T
    rows["red"] = rng.integers(0, 255, n)
    rows["quality"] = rng.integers(-300, 300, n)
    rows["weight"] = rng.normal(size=n)
    rows["sx"], rows["sy"], rows["sz"] = 1000.0, -50.0, 30.0
    kinds = {"f4": "float", "u1": "uchar", "i2": "short", "f8": "double"}
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    head = ["ply", f"format {fmt} 1.0", "comment scanned by a test", "obj_info made here"]
    if before:
        head += ["element camera 2", "property float cx", "property uchar flag"]
    head += [f"element vertex {n}"]
    head += [f"property {kinds[dtype[k].str[1:]]} {k}" for k in dtype.names]
    head += ["element face 1", "property list uchar int vertex_indices", "end_header"]
    data = ("\n".join(head) + "\n").encode()
    if before:
        data += np.zeros(2, [("cx", endian + "f4"), ("flag", "u1")]).tobytes()
    data += rows.tobytes() + np.array([3], "u1").tobytes() + np.array([0, 1, 2], endian + "i4").tobytes()
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("endian, before", [("<", False), (">", True)])
def test_binary_ply_streamed_equals_whole(tmp_path, monkeypatch, capsys, endian, before):
    src = ply_file(tmp_path / "in.ply", endian, before=before)
    assert streamed_was_used(monkeypatch, src, tmp_path)
    streamed, whole = run_both(src, tmp_path, monkeypatch, "--confidence", "--sensor-dims",
                               "sx,sy,sz")
    assert streamed == whole
    assert "dropped" not in capsys.readouterr().err  # the face is kept both ways
    assert (tmp_path / "stream.ply").read_bytes().endswith(
        np.array([3], "u1").tobytes() + np.array([0, 1, 2], "<i4").tobytes())
    out = fileio.read_cloud(tmp_path / "stream.ply")
    ref = fileio.read_cloud(src)
    np.testing.assert_array_equal(out.points, ref.points)
    assert list(out.attributes)[:4] == ["nx", "ny", "nz", "confidence"]
    for k, v in ref.attributes.items():
        np.testing.assert_array_equal(out.attributes[k], v)


def test_truncated_ply_is_a_clear_error(tmp_path, capsys):
    src = ply_file(tmp_path / "in.ply", "<")
    data = src.read_bytes()
    src.write_bytes(data[: len(data) // 2])
    with pytest.raises(fileio.CloudFileError, match="truncated PLY file"):
        _stream.open_streamed(src, tmp_path / "o.ply", ["nx", "ny", "nz"], None)
    assert cli.main(["estimate", str(src), "-o", str(tmp_path / "o.ply")]) == 1
    assert "truncated PLY file" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.ply"]


@pytest.mark.parametrize("dtype, columns", [(np.float32, 6), (np.int32, 4), (np.float64, 3)])
def test_npy_streamed_equals_whole(tmp_path, monkeypatch, dtype, columns):
    rng = np.random.default_rng(3)
    table = np.column_stack([sphere() * (100 if dtype == np.int32 else 1),
                             rng.normal(size=(N, columns - 3))]).astype(dtype)
    src = tmp_path / "in.npy"
    np.save(src, table)
    assert streamed_was_used(monkeypatch, src, tmp_path)
    streamed, whole = run_both(src, tmp_path, monkeypatch, "--confidence")
    assert streamed == whole
    out = np.load(tmp_path / "stream.npy")
    assert out.shape == (N, columns + 4)
    np.testing.assert_array_equal(out[:, :3], table[:, :3].astype(out.dtype))


def test_npy_fortran_order_takes_the_whole_cloud_path(tmp_path, monkeypatch):
    src = tmp_path / "in.npy"
    np.save(src, np.asfortranarray(sphere()))
    assert not streamed_was_used(monkeypatch, src, tmp_path)
    streamed, whole = run_both(src, tmp_path, monkeypatch)
    assert streamed == whole


def test_truncated_npy_is_a_clear_error(tmp_path, capsys):
    src = tmp_path / "in.npy"
    np.save(src, sphere())
    src.write_bytes(src.read_bytes()[:-1000])
    assert cli.main(["estimate", str(src), "-o", str(tmp_path / "o.npy")]) == 1
    err = capsys.readouterr().err
    assert "truncated .npy file" in err and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.npy"]


def test_a_failed_write_leaves_no_output_and_keeps_an_old_one(tmp_path, monkeypatch, capsys):
    src = ply_file(tmp_path / "in.ply", "<")
    out = tmp_path / "out.ply"
    out.write_bytes(b"old output")

    def boom(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fileio, "_write_ply_part", boom)
    assert cli.main(["estimate", str(src), "-o", str(out)]) == 1
    assert "cannot write (No space left on device)" in capsys.readouterr().err
    assert out.read_bytes() == b"old output"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.ply", "out.ply"]
