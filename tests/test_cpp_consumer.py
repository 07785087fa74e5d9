"""A C program built with CMake against the installed package (find_package(nglo_rt)) runs."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import nglo_rt
from nglo_rt import _paths
from nglo_rt.gvo import MODELS_DIR, onnxruntime_library

HERE = Path(__file__).resolve().parent


def _run(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


@pytest.fixture(scope="module")
def consumer_build(tmp_path_factory):
    cmake = shutil.which("cmake")
    assert cmake, "cmake is needed for the C++ consumer test (pip install cmake)"
    build = tmp_path_factory.mktemp("consumer") / "build"
    _run([cmake, "-S", str(HERE / "cpp_consumer"), "-B", str(build),
          f"-Dnglo_rt_DIR={_paths.cmake_dir()}", "-DCMAKE_BUILD_TYPE=Release"])
    _run([cmake, "--build", str(build)])
    return build


def test_cpp_consumer_builds_and_runs(consumer_build):
    out = _run([str(consumer_build / "knn_consumer")])
    assert out.strip() == f"knn_consumer ok {nglo_rt.__version__}"


def test_cpp_consumer_full_pipeline_equals_python(consumer_build, tmp_path):
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(3000, 3)) * [1.0, 0.7, 0.4]
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    pts = pts * [2.0, 1.0, 0.5] + [1e6, 0, -2e6]  # an ellipsoid far from the origin
    pts.astype(np.float64).tofile(tmp_path / "points.f64")
    _run([str(consumer_build / "estimate_consumer"), str(MODELS_DIR), str(onnxruntime_library()),
          str(tmp_path / "points.f64"), str(tmp_path / "normals.f32"), str(tmp_path / "conf.f32"),
          "7", "2"])
    normals = np.fromfile(tmp_path / "normals.f32", dtype=np.float32).reshape(-1, 3)
    confidence = np.fromfile(tmp_path / "conf.f32", dtype=np.float32)
    expected, expected_conf = nglo_rt.estimate(pts, refine=True, seed=7, num_threads=2,
                                              return_confidence=True)
    np.testing.assert_array_equal(normals, expected)
    np.testing.assert_array_equal(confidence, expected_conf)
