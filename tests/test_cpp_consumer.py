"""A C program built with CMake against the installed package (find_package(nglo_rt)) runs."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import nglo_rt
from nglo_rt import _paths

HERE = Path(__file__).resolve().parent


def _run(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def test_cpp_consumer_builds_and_runs(tmp_path):
    cmake = shutil.which("cmake")
    assert cmake, "cmake is needed for the C++ consumer test (pip install cmake)"
    build = tmp_path / "build"
    _run([cmake, "-S", str(HERE / "cpp_consumer"), "-B", str(build),
          f"-Dnglo_rt_DIR={_paths.cmake_dir()}", "-DCMAKE_BUILD_TYPE=Release"])
    _run([cmake, "--build", str(build)])
    out = _run([str(build / "knn_consumer")])
    assert out.strip() == f"knn_consumer ok {nglo_rt.__version__}"
