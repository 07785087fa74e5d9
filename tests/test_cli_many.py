"""``nglo-rt estimate A B ... -o DIR`` without Dask, and nglo_rt.batch: a record per file, the
failed ones reported while the others are written, outputs equal to the API's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import nglo_rt
from nglo_rt import batch, cli, fileio

N, SEED = 600, 3


def cloud(i: int, n: int = N) -> np.ndarray:
    """(n, 3) float64: a noisy ellipsoid, a different one per ``i``."""
    rng = np.random.default_rng(100 + i)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p * (1.0, 0.8 + 0.05 * i, 0.6) + rng.normal(scale=0.003, size=p.shape)


def write_inputs(folder: Path, exts=(".npy", ".ply", ".xyz")) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, ext in enumerate(exts):
        path = folder / f"cloud{i}{ext}"
        fileio.write_cloud(path, fileio.PointCloud(cloud(i)))
        paths.append(path)
    return paths


def normals_of(path) -> np.ndarray:
    c = fileio.read_cloud(path)
    names = ("nx", "ny", "nz") if "nx" in c.attributes else ("field3", "field4", "field5")  # NPY
    return np.column_stack([c.attributes[k] for k in names]).astype(np.float32)  # text: 9 digits


def run(*args) -> int:
    return cli.main(["estimate", *map(str, args)])


def error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("nglo-rt: error:")]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> list[Path]:
    return write_inputs(tmp_path_factory.mktemp("many") / "in")


@pytest.fixture(scope="module")
def expected(inputs) -> list[np.ndarray]:
    """The API's normals for each input, with the seed and one thread."""
    return [nglo_rt.estimate(fileio.read_cloud(p).points, num_threads=1, seed=SEED) for p in inputs]


def test_serial_files_match_the_api_and_records(inputs, expected, tmp_path):
    seen = []
    results = batch.estimate_files(inputs, tmp_path / "out" / "deep", num_threads=1, seed=SEED,
                                   on_result=seen.append)
    assert [r.path for r in results] == [str(p) for p in inputs]
    assert seen == results
    for r, p, e in zip(results, inputs, expected):
        assert r.ok and r.error is None and r.points == N and r.seconds > 0
        assert r.output == str(tmp_path / "out" / "deep" / p.name)
        assert any(n.startswith("orientation: ") for n in r.notes)
        np.testing.assert_array_equal(normals_of(r.output), e)


def test_cli_serial_corrupt_input_reported_rest_written(inputs, expected, tmp_path, capsys):
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999\n")
    out = tmp_path / "out"
    assert run(inputs[0], bad, inputs[1], "-o", out, "--threads", 1, "--seed", SEED) == 1
    err = capsys.readouterr().err
    (line,) = error_lines(err)
    assert str(bad) in line
    assert "2 of 3 files written" in err and "1 failed" in err
    assert sorted(f.name for f in out.iterdir()) == sorted([inputs[0].name, inputs[1].name])
    for p, e in zip(inputs[:2], expected[:2]):
        np.testing.assert_array_equal(normals_of(out / p.name), e)


def test_cli_serial_all_good_exit_zero_quiet(inputs, tmp_path, capsys):
    assert run(*inputs, "-o", tmp_path / "o", "--no-refine", "--quiet", "--threads", 1) == 0
    assert capsys.readouterr().err == ""
    assert sorted(f.name for f in (tmp_path / "o").iterdir()) == sorted(p.name for p in inputs)


def test_output_equal_to_an_input_is_refused_and_input_kept(inputs, tmp_path, capsys):
    folder = tmp_path / "in"
    paths = write_inputs(folder, exts=(".npy", ".xyz"))
    before = [p.read_bytes() for p in paths]
    other = tmp_path / "elsewhere.ply"
    fileio.write_cloud(other, fileio.PointCloud(cloud(5)))
    # -o the inputs' own directory: every output would be its input
    assert run(*paths, other, "-o", folder, "--no-refine", "--threads", 1) == 1
    lines = error_lines(capsys.readouterr().err)
    assert len(lines) == 2 and all("is the same file as the input" in x for x in lines)
    assert [p.read_bytes() for p in paths] == before
    assert (folder / other.name).exists()  # the third file went on


def test_several_inputs_usage_and_plan_errors(inputs, tmp_path, capsys):
    twin = tmp_path / "twin"
    twin.mkdir()
    (twin / inputs[0].name).write_bytes(inputs[0].read_bytes())
    assert run(inputs[0], twin / inputs[0].name, "-o", tmp_path / "o") == 1  # same file name
    assert "the same file in the output directory" in capsys.readouterr().err
    afile = tmp_path / "afile.ply"
    afile.write_text("x")
    assert run(*inputs, "-o", afile) == 1
    assert "is not a directory" in capsys.readouterr().err
    assert run(*inputs, "-o", tmp_path / "o", "--workers", 2) == 2  # --workers needs --dask
    assert "add --dask" in capsys.readouterr().err
    assert run("--dask", *inputs, "-o", tmp_path / "o") == 2  # an input taken for an address
    assert "looks like an input file" in capsys.readouterr().err
    assert run(inputs[0], tmp_path / "c.bad", "-o", tmp_path / "o") == 1  # unknown format first
    assert "unknown point-cloud format" in capsys.readouterr().err
    assert not (tmp_path / "o" / inputs[0].name).exists()


def test_bad_options_fail_before_any_file(inputs, tmp_path):
    with pytest.raises(ValueError, match="orient"):
        batch.estimate_files(inputs, tmp_path, orient="sideways")
    with pytest.raises(ValueError, match="at most one"):
        batch.estimate_files(inputs, tmp_path, orient="up", viewpoint=(0, 0, 1))
    with pytest.raises(ValueError, match="needs refine"):
        batch.estimate_files(inputs, tmp_path, refine=False, confidence=True)
    with pytest.raises(ValueError, match="no input"):
        batch.estimate_files([], tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_import_does_not_load_dask():
    code = ("import sys, nglo_rt, nglo_rt.batch, nglo_rt.cli_estimate\n"
            "loaded = [m for m in ('dask', 'distributed') if m in sys.modules]\n"
            "assert not loaded, loaded\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_dask_missing_is_one_clear_line(inputs, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # makes `import distributed` fail
    from nglo_rt import dask as nglo_dask

    with pytest.raises(ImportError, match=r"nglo_rt\[dask\]"):
        nglo_dask.estimate_files(inputs, tmp_path)
    assert run(*inputs, "-o", tmp_path / "o", "--dask") == 1
    (line,) = error_lines(capsys.readouterr().err)
    assert "pip install 'nglo_rt[dask]'" in line


TILED_N, TILE = 12_000, 10_000  # above the smallest tile limit: 2 tiles


@pytest.fixture(scope="module")
def big_input(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("tiled") / "big.npy"
    fileio.write_cloud(path, fileio.PointCloud(cloud(7, TILED_N)))
    return path


def tiles_notes(notes) -> list[str]:
    return [n for n in notes if n.startswith("tiles: ")]


def test_tile_points_reaches_each_file(big_input, inputs, tmp_path, capsys):
    out = tmp_path / "o"
    results = batch.estimate_files([big_input, inputs[0]], out, num_threads=1, seed=SEED,
                                   refine=False, tile_points=TILE)
    assert all(r.ok for r in results)
    (note,) = tiles_notes(results[0].notes)
    assert note.startswith("tiles: estimated in 2 spatial tiles")
    assert tiles_notes(results[1].notes) == []  # at most TILE points: estimated whole
    api = nglo_rt.estimate(fileio.read_cloud(big_input).points, refine=False, num_threads=1,
                           seed=SEED, tile_points=TILE)
    np.testing.assert_array_equal(normals_of(out / big_input.name), api)
    untiled = batch.estimate_files([big_input], tmp_path / "u", num_threads=1, seed=SEED,
                                   refine=False, tile_points=0)
    assert untiled[0].ok and tiles_notes(untiled[0].notes) == []
    # the command line: --tile-points with several inputs, as the same files
    assert run(big_input, inputs[0], "-o", tmp_path / "c", "--no-refine", "--threads", 1,
               "--seed", SEED, "--tile-points", TILE) == 0
    err = capsys.readouterr().err
    assert f"nglo-rt: {big_input}: tiles: estimated in 2 spatial tiles" in err
    for name in (big_input.name, inputs[0].name):
        assert (tmp_path / "c" / name).read_bytes() == (out / name).read_bytes()


@pytest.mark.parametrize("value, error", [(500, ValueError), (-1, ValueError), (True, TypeError),
                                          (1.5e4, TypeError)])
def test_bad_tile_points_fail_before_any_file(inputs, tmp_path, value, error):
    with pytest.raises(error, match="tile_points"):
        batch.estimate_files(inputs, tmp_path / "o", tile_points=value)
    assert not (tmp_path / "o").exists()
    with pytest.raises(TypeError):
        batch.estimate_files(inputs, tmp_path / "o", None, 0, True, "auto", None, None, False,
                             False, TILE)  # keyword-only


def test_cli_bad_tile_points_with_several_inputs_is_a_usage_error(inputs, tmp_path, capsys):
    assert run(*inputs, "-o", tmp_path / "o", "--tile-points", 500) == 2
    assert "--tile-points" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
