"""nglo_rt: fast CPU oriented point-cloud normals (NGLO).

Public API: :func:`estimate` (oriented normals), :class:`NormalEstimator` (the same, model
loaded once, for many clouds), :func:`knn` and :class:`KDTree` (exact kNN, returning
``(distances, indices)``), :func:`pca_normals`. The compiled core is also a C/C++ shared
library; ``python -m nglo_rt --cmake-dir`` prints the directory to give CMake's
``find_package(nglo_rt)``.
"""

from __future__ import annotations

from . import _core
from .estimate import NormalEstimator, estimate
from .knn import KDTree, knn
from .pca import pca_normals

__version__: str = _core.__version__

__all__ = ["__version__", "KDTree", "NormalEstimator", "estimate", "knn", "pca_normals"]
