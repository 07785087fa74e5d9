"""GVO refinement: the shipped model, run by the C++ core through onnxruntime's C API."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

from . import _core

MODELS_DIR = Path(__file__).resolve().parent / "models"


def load_card(model_dir: str | Path = MODELS_DIR) -> dict:
    """The model card (``models/gvo_card.json``): shape, files and training record."""
    path = Path(model_dir) / "gvo_card.json"
    if not path.exists():
        raise FileNotFoundError(f"GVO model card not found at {path}")
    return json.loads(path.read_text())


def onnxruntime_library() -> Path:
    """The ``libonnxruntime.so`` of the installed onnxruntime wheel (what the C++ core loads)."""
    spec = importlib.util.find_spec("onnxruntime")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("onnxruntime is not installed (pip install onnxruntime)")
    capi = Path(list(spec.submodule_search_locations)[0]) / "capi"
    libs = sorted(capi.glob("libonnxruntime.so*"))
    if not libs:
        raise ImportError(f"no libonnxruntime.so in {capi}")
    return libs[0]


def check_card(model_dir: str | Path = MODELS_DIR) -> dict:
    """The model card, checked against the core: it fits the scales and features the model scores."""
    card = load_card(model_dir)
    shape = card["shape"]
    core = {"scales": _core.GVO_DEFAULTS["scales"], "features": _core.GVO_DEFAULTS["features"]}
    for key, want in core.items():
        if shape.get(key) != want:
            raise ValueError(f"model card {key} {shape.get(key)} differ from the core's {want}")
    return card


class GvoRefiner:
    """The GVO model loaded once (one onnxruntime session in the C++ core).

    For every point, the core fits planes to its 16 ... 512 nearest points, plain and guided by
    the NGL normals, and quadrics to its 32 ... 256 nearest (``_core.scale_fits``); the network predicts each fit's angle to the true
    normal and the refined normal is the blend of the fits those predictions favour. ``refine``
    is safe to call from several threads.
    """

    def __init__(self, *, num_threads: int, model_dir: str | Path = MODELS_DIR):
        check_card(model_dir)
        self.num_threads = num_threads
        self._core = _core.GvoRefiner(str(Path(model_dir)), str(onnxruntime_library()), num_threads)
        self.min_points = int(self._core.min_points)

    def score(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(predicted angles (P, C) in radians, blend weights (P, C)) for candidate features
        (P, C, F) float32 (``_core.scale_fits``)."""
        return self._core.score(np.ascontiguousarray(features, dtype=np.float32))

    def refine(self, index: "_core.KnnIndex", coarse: np.ndarray, *,
               confidence: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Refined unit normals (N, 3) float32 of the indexed points on the side of ``coarse``
        ((N, 3) unit, their NGL normals, which also guide the guided fits: the model was trained
        on NGL's directions), and a confidence (N,) float32 in [0, 1]: the cosine of
        the angle the network predicts for its blend."""
        if len(index) < self.min_points:
            raise ValueError(f"points: GVO needs at least {self.min_points} points, got {len(index)}")
        return self._core.refine(index, np.ascontiguousarray(coarse, dtype=np.float32), confidence)
