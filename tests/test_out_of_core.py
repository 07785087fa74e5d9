"""Out-of-core estimates (nglo_rt._spill, nglo_rt.tiled.estimate_file, ``nglo-rt estimate`` on a
streamed file above the tile limit): the coordinates go to a temporary float64 memory map, the
tiles are planned on it and estimated one at a time, the normals go into a float32 memory map.
The normals must be those of the in-memory ``nglo_rt.estimate(points, tile_points=...)`` bit for
bit, the output file the in-memory path's byte for byte, and the temporary files must go
whatever happens."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nglo_rt
from nglo_rt import _spill, _stream, _validate, cli, cli_estimate, fileio, tiled
from synthetic_shapes import torus

N, TILE, THREADS, SEED = 40_000, 10_000, 2, 5


@pytest.fixture(scope="module")
def ring() -> np.ndarray:
    """A noisy torus on a 1 mm grid (so LAS, PLY and NPY hold the same float64 coordinates)."""
    rng = np.random.default_rng(21)
    pts, _ = torus(N, rng)
    pts = pts * [1.3, 1.0, 1.0] + rng.normal(0, 0.002, pts.shape)
    grid = np.round(pts * 100 * 1000)  # LAS's integers at scale 0.001, offset (500, -20, 0)
    return grid * 0.001 + [500.0, -20.0, 0.0]  # laspy's float64 coordinates, bit for bit


@pytest.fixture(scope="module")
def reference(ring) -> np.ndarray:
    return nglo_rt.estimate(ring, tile_points=TILE, num_threads=THREADS, seed=SEED, refine=False)


def spill_dirs(folder: Path) -> list[Path]:
    return list(folder.glob(".nglo-rt-*"))


def write_las(path: Path, points: np.ndarray, sensors: np.ndarray | None = None) -> Path:
    laspy = pytest.importorskip("laspy")
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = (0.001, 0.001, 0.001), (500, -20, 0)
    header.add_extra_dims([laspy.ExtraBytesParams(n, "f8") for n in ("sx", "sy", "sz")]
                          + [laspy.ExtraBytesParams("quality", "u2")])
    las = laspy.LasData(header)
    las.x, las.y, las.z = points.T
    s = np.zeros_like(points) if sensors is None else sensors
    las.sx, las.sy, las.sz = s.T
    las.quality = np.arange(len(points)) % 1000
    las.intensity = (np.arange(len(points)) * 7) % 65535
    las.write(str(path))
    np.testing.assert_array_equal(fileio.read_cloud(path).points, points)  # exact on the grid
    return path


def write_ply(path: Path, points: np.ndarray) -> Path:
    rows = np.zeros(len(points), [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1")])
    rows["x"], rows["y"], rows["z"] = points.T
    rows["red"] = np.arange(len(points)) % 256
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}",
            "property double x", "property double y", "property double z",
            "property uchar red", "end_header"]
    path.write_bytes(("\n".join(head) + "\n").encode() + rows.tobytes())
    return path


def write_npy(path: Path, points: np.ndarray) -> Path:
    np.save(path, np.column_stack([points, np.arange(len(points)) % 17]))
    return path


def normals_of(path: Path) -> np.ndarray:
    if path.suffix == ".npy":  # x y z, then nx ny nz (and confidence), then the input's columns
        return np.load(path)[:, 3:6]
    a = fileio.read_cloud(path).attributes
    return np.column_stack([a["nx"], a["ny"], a["nz"]])


def kept_columns(path: Path, *, output: bool) -> dict[str, np.ndarray]:
    """The input's own columns, of the input or of an output (without its new normals)."""
    cloud = fileio.read_cloud(path)
    if path.suffix == ".npy":
        a = np.load(path)
        return {"xyz": a[:, :3], "rest": a[:, 6:] if output else a[:, 3:]}
    return {"xyz": cloud.points,
            **{k: v for k, v in cloud.attributes.items() if k not in ("nx", "ny", "nz")}}


def cli_run(src: Path, out: Path, *options) -> int:
    return cli.main(["estimate", str(src), "-o", str(out), "--no-refine", "--threads",
                     str(THREADS), "--seed", str(SEED), "--tile-points", str(TILE),
                     *map(str, options)])


@pytest.mark.parametrize("fmt", ["las", "ply", "npy"])
def test_out_of_core_normals_equal_the_in_memory_estimate(ring, reference, tmp_path, fmt):
    src = {"las": write_las, "ply": write_ply, "npy": write_npy}[fmt](tmp_path / f"in.{fmt}", ring)
    out = tmp_path / "out" / f"o.{fmt}"
    out.parent.mkdir()
    r = tiled.estimate_file(src, out, tile_points=TILE, num_threads=THREADS, seed=SEED,
                            refine=False)
    assert r.out_of_core and r.points == N and r.info.tiles >= 4
    assert any(n.startswith("tiles: ") and "out of core" in n for n in r.notes)
    np.testing.assert_array_equal(normals_of(out), reference)
    got, want = kept_columns(out, output=True), kept_columns(src, output=False)
    assert got.keys() == want.keys()
    for k, v in want.items():  # the input's records kept, in order
        np.testing.assert_array_equal(got[k], v)
    assert spill_dirs(out.parent) == []  # the temporary files are gone
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]


def test_cli_out_of_core_bytes_equal_the_in_memory_path(ring, tmp_path, monkeypatch, capsys):
    """LAS with per-point sensors: out of core against the streamed in-memory path."""
    pts = ring[:21_000]  # 3 tiles
    src = write_las(tmp_path / "in.las", pts, pts + [0.0, 0.0, 40.0])
    assert cli_run(src, tmp_path / "ooc.las", "--sensor-dims", "sx,sy,sz") == 0
    assert "out of core" in capsys.readouterr().err
    monkeypatch.setattr(cli_estimate, "_spills", lambda estimator: False)
    assert cli_run(src, tmp_path / "mem.las", "--sensor-dims", "sx,sy,sz") == 0
    assert "out of core" not in capsys.readouterr().err
    assert (tmp_path / "ooc.las").read_bytes() == (tmp_path / "mem.las").read_bytes()
    assert spill_dirs(tmp_path) == []


def test_refined_with_confidence_out_of_core(ring, tmp_path):
    pts = ring[:12_000]  # 2 tiles
    src = write_npy(tmp_path / "in.npy", pts)
    r = tiled.estimate_file(src, tmp_path / "o.npy", tile_points=TILE, num_threads=THREADS,
                            seed=SEED, confidence=True)
    assert r.out_of_core
    normals, confidence = nglo_rt.estimate(pts, tile_points=TILE, num_threads=THREADS, seed=SEED,
                                           return_confidence=True)
    got = np.load(tmp_path / "o.npy")  # x y z nx ny nz confidence field3
    np.testing.assert_array_equal(got[:, 3:6], normals)
    np.testing.assert_array_equal(got[:, 6], confidence)


def test_at_or_below_the_limit_stays_in_memory(ring, tmp_path, monkeypatch):
    made = []
    monkeypatch.setattr(_spill.Spill, "_dir", lambda self: made.append(1) or tmp_path / "no")
    src = write_npy(tmp_path / "in.npy", ring[:TILE])
    r = tiled.estimate_file(src, tmp_path / "o.npy", tile_points=TILE, num_threads=THREADS,
                            refine=False)
    assert not r.out_of_core and r.info.tiles == 1 and made == []


def test_tiled_estimate_on_memory_maps(ring, reference, tmp_path):
    np.save(tmp_path / "p.npy", ring)
    points = np.load(tmp_path / "p.npy", mmap_mode="r")
    out = np.lib.format.open_memmap(tmp_path / "n.npy", mode="w+", dtype=np.float32,
                                    shape=ring.shape)
    job = tiled.TiledEstimate(points, tile_points=TILE, num_threads=THREADS, seed=SEED,
                              refine=False, out=out)
    assert np.shares_memory(job.points, points)  # used as it is, not copied
    normals = job.run()
    assert np.shares_memory(normals, out)
    np.testing.assert_array_equal(out, reference)


@pytest.mark.parametrize("bad, match", [
    (lambda n: np.zeros((n, 3)), "float32"),
    (lambda n: np.zeros((n, 3), np.float32)[::-1], "C-contiguous"),
    (lambda n: np.zeros((n + 1, 3), np.float32), r"shape \(40000, 3\)"),
])
def test_a_bad_out_array_is_refused(ring, bad, match):
    with pytest.raises(ValueError, match=match):
        tiled.TiledEstimate(ring, tile_points=TILE, num_threads=1, refine=False, out=bad(N))


def test_a_read_only_out_array_is_refused(ring):
    out = np.zeros((N, 3), np.float32)
    out.flags.writeable = False
    with pytest.raises(ValueError, match="writable"):
        tiled.TiledEstimate(ring, tile_points=TILE, num_threads=1, refine=False, out=out)


def test_ctrl_c_and_errors_remove_the_temporary_files(ring, tmp_path, monkeypatch, capsys):
    src = write_npy(tmp_path / "in.npy", ring)
    seen = []

    def interrupted(args, points, side, est, spill):
        seen.append(sorted(p.name for p in spill.path.iterdir()))
        assert isinstance(points, np.memmap)
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_estimate, "_estimate_out_of_core", interrupted)
    assert cli_run(src, tmp_path / "o.npy") == 130
    assert seen == [["points.npy"]]
    assert spill_dirs(tmp_path) == [] and not (tmp_path / "o.npy").exists()
    assert "interrupted" in capsys.readouterr().err


def test_a_non_finite_point_is_named_as_in_memory(ring, tmp_path, monkeypatch, capsys):
    """An error after the coordinates were spilled: the same message, no files left."""
    monkeypatch.setattr(_validate, "CHECK_ROWS", 4096)  # the bad rows in several blocks
    pts = ring.copy()
    pts[[9000, 30000]] = np.nan
    src = write_npy(tmp_path / "in.npy", pts)
    lines = []
    for spills in (True, False):
        monkeypatch.setattr(cli_estimate, "_spills", lambda estimator, s=spills: s)
        assert cli_run(src, tmp_path / "o.npy") == 1
        lines.append(capsys.readouterr().err)
    assert lines[0] == lines[1]
    assert "2 point(s) have NaN or infinite coordinates, the first is point 9000" in lines[0]
    assert spill_dirs(tmp_path) == []


def test_row_file_checks_its_blocks(tmp_path):
    with _spill.Spill(tmp_path / "o.npy", above=10) as spill:
        f = spill.rows("points", 5)
        f.put(np.arange(9).reshape(3, 3))
        with pytest.raises(ValueError, match="after 3 of 5 rows"):
            f.put(np.zeros((3, 3)))
        with pytest.raises(ValueError, match="3 of 5 rows written"):
            f.mapped()
        folder = spill.path
        assert folder.parent == tmp_path and folder.is_dir()
    assert not folder.exists()


def test_chunks_of_a_spilled_cloud_match_memory(ring, tmp_path, monkeypatch):
    """The same coordinates whether a streamed cloud is spilled or held (several chunks)."""
    monkeypatch.setattr(_stream, "CHUNK", 7_000)
    src = write_npy(tmp_path / "in.npy", ring)
    held = _stream.open_streamed(src, tmp_path / "o.npy", ["nx", "ny", "nz"], None)
    with _spill.Spill(tmp_path / "o.npy", above=TILE) as spill:
        spilled = _stream.open_streamed(src, tmp_path / "o.npy", ["nx", "ny", "nz"], None,
                                        spill=spill)
        assert spilled.spilled and not held.spilled
        np.testing.assert_array_equal(spilled.points, held.points)
        del spilled
