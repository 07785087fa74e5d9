"""Package metadata: single version source, public API surface, installed C/C++ files."""

from __future__ import annotations

import importlib.metadata
import shutil
import subprocess
import sys

import pytest

import nglo_rt
from nglo_rt import _paths


def test_version_matches_metadata_and_c_api():
    assert nglo_rt.__version__ == importlib.metadata.version("nglo_rt")
    assert nglo_rt._core.__version__ == nglo_rt.__version__


def test_public_api():
    assert {"estimate", "NormalEstimator", "knn", "pca_normals"} <= set(nglo_rt.__all__)
    for name in nglo_rt.__all__:
        assert hasattr(nglo_rt, name)


def test_installed_cpp_files_and_cmake_dir_command():
    assert (_paths.cmake_dir() / "nglo_rtConfig.cmake").is_file()
    assert (_paths.include_dir() / "nglo_rt" / "nglo_rt.h").is_file()
    assert (_paths.library_dir() / "libnglo_rt.so").is_file()
    out = subprocess.run(
        [sys.executable, "-m", "nglo_rt", "--cmake-dir"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == str(_paths.cmake_dir())


def test_core_library_does_not_link_onnxruntime():
    # onnxruntime is loaded at run time (dlopen), so C++ programs need not link it.
    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("readelf not available")
    out = subprocess.run([readelf, "-d", str(_paths.library_dir() / "libnglo_rt.so")],
                         capture_output=True, text=True, check=True).stdout
    needed = [line for line in out.splitlines() if "(NEEDED)" in line]
    assert needed and not any("onnxruntime" in line for line in needed)


def test_typing_files_shipped():
    assert (_paths.PACKAGE_DIR / "py.typed").is_file()
    assert (_paths.PACKAGE_DIR / "_core.pyi").is_file()
