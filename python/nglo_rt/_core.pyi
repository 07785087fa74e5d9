from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str
NGL_DEFAULTS: dict[str, int | float | bool]

MAX_THREADS: int
DEFAULT_TILE_POINTS: int
MIN_TILE_POINTS: int

def resolve_threads(requested: int) -> int: ...
def hardware_threads() -> int: ...

class Cancelled(RuntimeError): ...

class Estimator:
    def __init__(
        self, model_dir: str, onnxruntime_library: str, num_threads: int, refine: bool
    ) -> None: ...
    @property
    def num_threads(self) -> int: ...
    @property
    def refine(self) -> bool: ...
    @property
    def min_points(self) -> int: ...
    def estimate(
        self,
        points: npt.NDArray[np.float64],
        *,
        seed: int,
        orient: str,
        direction: list[float],
        viewpoints: npt.NDArray[np.float64] | None,
        confidence: bool,
        tile_points: int = ...,
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32] | None, dict[str, Any]]: ...
    def plan_tiles(
        self,
        points: npt.NDArray[np.float64],
        *,
        seed: int,
        orient: str,
        direction: list[float],
        viewpoints: npt.NDArray[np.float64] | None,
        tile_points: int,
    ) -> TiledPlan: ...
    def estimate_tile(
        self, job: tuple[int, int, bool, bool], points: npt.NDArray[np.float64], *, confidence: bool
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32] | None, dict[str, Any]]: ...

class TiledPlan:
    """nglo::TiledPlan: a tiled estimate's plan (nglo_rt.tiled); picklable (its bytes)."""

    @property
    def points(self) -> int: ...
    @property
    def tiles(self) -> int: ...
    @property
    def info(self) -> dict[str, Any]: ...
    def job(self, tile: int) -> tuple[int, int, bool, bool]: ...
    def tile_rows(
        self, tile: int, points: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.uint32], npt.NDArray[np.uint32]]: ...
    def to_bytes(self) -> bytes: ...
    @staticmethod
    def from_bytes(data: bytes) -> TiledPlan: ...

class TileReconciler:
    """nglo::TileReconciler with the (N, 3) normals and (N,) confidence it writes: new arrays, or
    ``out`` / ``confidence_out`` (writable C-contiguous float32, memory maps included; anything
    else is a ValueError) written in place."""

    def __init__(
        self,
        plan: TiledPlan,
        points: npt.NDArray[np.float64],
        confidence: bool,
        *,
        out: npt.NDArray[np.float32] | None = None,
        confidence_out: npt.NDArray[np.float32] | None = None,
    ) -> None: ...
    @property
    def added(self) -> int: ...
    def add(
        self,
        tile: int,
        normals: npt.NDArray[np.float32],
        confidence: npt.NDArray[np.float32] | None,
        report: dict[str, Any],
    ) -> None: ...
    def finish(
        self,
        estimator: Estimator,
        *,
        seed: int,
        orient: str,
        direction: list[float],
        viewpoints: npt.NDArray[np.float64] | None,
        tile_points: int,
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32] | None, dict[str, Any]]: ...

class KnnIndex:
    """The C++ kd-tree (nglo::KnnIndex); the public wrapper is nglo_rt.KDTree. Queries return
    (indices (M, k) int64, distances (M, k) float32), the C API's order, and release the GIL."""

    def __init__(self, points: npt.NDArray[np.float64]) -> None: ...
    def __len__(self) -> int: ...
    def query(
        self, queries: npt.NDArray[np.float64], k: int, num_threads: int
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]: ...
    def query_self(
        self, k: int, num_threads: int
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]: ...

def pca_normals(index: KnnIndex, k: int, num_threads: int) -> npt.NDArray[np.float32]: ...

GVO_DEFAULTS: dict[str, Any]

def multiscale_pca_normals(index: KnnIndex, ks: list[int], num_threads: int) -> npt.NDArray[np.float32]: ...

def scale_fits(
    index: KnnIndex, rows: npt.ArrayLike | None, guides: npt.NDArray[np.float32], num_threads: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
def blend_axes(
    axes: npt.NDArray[np.float32], weights: npt.NDArray[np.float32],
    sides: npt.NDArray[np.float32] | None,
) -> npt.NDArray[np.float32]: ...

class GvoRefiner:
    def __init__(self, model_dir: str, onnxruntime_library: str, num_threads: int) -> None: ...
    @property
    def min_points(self) -> int: ...
    def refine(
        self, index: KnnIndex, coarse: npt.NDArray[np.float32], confidence: bool
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32] | None]: ...
    def score(
        self, features: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...

def ngl_normals(
    points: npt.NDArray[np.float64],
    *,
    width: int,
    depth: int,
    steps: int,
    batch: int,
    k_target: int,
    k_sigma: int,
    queries_per_point: float,
    learning_rate: float,
    init_radius: float,
    gradient_axis: bool,
    ray_parity: bool,
    seed: int,
    num_threads: int,
) -> tuple[npt.NDArray[np.float32], dict[str, float | bool]]: ...
def turn_inward_patches(
    points: npt.NDArray[np.float64], normals: npt.NDArray[np.float32], *, num_threads: int
) -> tuple[npt.NDArray[np.float32], int]: ...
def mlp_initial_parameters(width: int, depth: int, radius: float, seed: int) -> npt.NDArray[np.float32]: ...
def mlp_eval(
    width: int, depth: int, params: npt.NDArray[np.float32], x: npt.NDArray[np.float32]
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
def mlp_loss_and_gradient(
    width: int,
    depth: int,
    params: npt.NDArray[np.float32],
    queries: npt.NDArray[np.float32],
    targets: npt.NDArray[np.float32],
) -> tuple[float, npt.NDArray[np.float32]]: ...
