"""`nglo-rt demo` (the README's first command) and the CLI's path helpers."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from nglo_rt import _picture
from nglo_rt.cli import main
from nglo_rt.fileio import read_cloud


def _read_png(path: Path) -> np.ndarray:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, size = 8, b"", None
    while pos < len(data):
        (length,), kind = struct.unpack(">I", data[pos:pos + 4]), data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        assert struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])[0] == zlib.crc32(kind + body)
        if kind == b"IHDR":
            size = struct.unpack(">II", body[:8])
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    w, h = size
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    assert np.all(raw[:, 0] == 0)
    return raw[:, 1:].reshape(h, w, 3)


def test_png_writer_round_trips(tmp_path):
    image = (np.random.default_rng(0).random((7, 5, 3)) * 255).astype(np.uint8)
    _picture.write_png(tmp_path / "x.png", image)
    np.testing.assert_array_equal(_read_png(tmp_path / "x.png"), image)


def test_demo_writes_a_cloud_with_normals_and_a_picture(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--points", "3000", "--out", str(out), "--threads", "2"]) == 0
    printed = capsys.readouterr().out
    assert "RMSE oriented" in printed and "facing outward" in printed
    cloud = read_cloud(out.with_suffix(".ply"))
    assert cloud.points.shape == (3000, 3)
    n = np.column_stack([cloud.attributes[c] for c in ("nx", "ny", "nz")])
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert "error_deg" in cloud.attributes
    image = _read_png(out.with_suffix(".png"))
    assert image.shape == (480, 960, 3) and (image < 250).any()  # something was drawn


def test_cli_prints_the_model_and_runtime_paths(capsys):
    assert main(["--model-dir"]) == 0
    model_dir = Path(capsys.readouterr().out.strip())
    assert (model_dir / "gvo_card.json").exists()
    assert main(["--onnxruntime-library"]) == 0
    assert Path(capsys.readouterr().out.strip()).name.startswith("libonnxruntime.so")


def test_demo_does_not_import_the_benchmark_package(tmp_path):
    # The demo runs on a plain install: its shapes are nglo_rt._shapes, not nglo_rt.bench's.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from nglo_rt.cli import main\n"
        f"assert main(['demo', '--points', '600', '--out', {str(tmp_path / 'd')!r},"
        " '--threads', '1']) == 0\n"
        "print(sorted(m for m in sys.modules if m == 'nglo_rt.bench'"
        " or m.startswith('nglo_rt.bench.')))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"
    assert (tmp_path / "d.ply").is_file()


def test_bench_shapes_is_the_runtime_shapes_module():
    from nglo_rt import _shapes
    from nglo_rt.bench import shapes

    assert shapes is _shapes
    assert shapes.PROCEDURAL_SHAPES is _shapes.PROCEDURAL_SHAPES
