"""Where the installed shared library, headers and CMake package config live."""

from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent


def cmake_dir() -> Path:
    """Directory holding ``nglo_rtConfig.cmake`` (pass it as ``-Dnglo_rt_DIR=...``)."""
    return PACKAGE_DIR / "lib" / "cmake" / "nglo_rt"


def include_dir() -> Path:
    """Directory to add to the include path for ``#include "nglo_rt/nglo_rt.h"``."""
    return PACKAGE_DIR / "include"


def library_dir() -> Path:
    """Directory holding ``libnglo_rt.so``."""
    return PACKAGE_DIR / "lib"
