"""GVO refinement: the shipped model, run by the C++ core through onnxruntime's C API."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np

from . import _core

MODELS_DIR = Path(__file__).resolve().parent / "models"
SELECTIONS = {"solve": 0, "argmin": 1, "plane": 2}
DEFAULT_SELECTION = {v: k for k, v in SELECTIONS.items()}[_core.GVO_DEFAULTS["selection"]]


def load_card(model_dir: str | Path = MODELS_DIR) -> dict:
    """The model card (``models/gvo_card.json``): shape, runtime settings, training record."""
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


class GvoRefiner:
    """The GVO model loaded once (two onnxruntime sessions in the C++ core).

    ``refine`` is safe to call from several threads. ``candidates``, ``spread_deg`` and
    ``selection`` ("plane": the score-weighted plane; "solve": least squares over the angles of
    candidates around it; "argmin": the best-scored candidate) override the shipped settings.
    """

    def __init__(self, *, num_threads: int, model_dir: str | Path = MODELS_DIR,
                 candidates: int | None = None, spread_deg: float | None = None,
                 selection: str = DEFAULT_SELECTION):
        card = load_card(model_dir)
        shape, runtime = card["shape"], card["runtime"]
        d = _core.GVO_DEFAULTS
        for key in ("counts", "factors"):  # the core builds the patches the model was trained on
            if list(shape[key]) != list(d[key]):
                raise ValueError(f"model card {key}={shape[key]} differs from the core's {d[key]}")
        if float(runtime["score_power"]) != d["score_power"]:
            raise ValueError("model card score_power differs from the core's")
        if selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {sorted(SELECTIONS)}, got {selection!r}")
        self.num_threads = num_threads
        self.candidates = int(candidates if candidates is not None else runtime["candidates"])
        self.spread_deg = float(spread_deg if spread_deg is not None else runtime["spread_deg"])
        if selection == "solve" and self.candidates < 3:
            raise ValueError("the least-squares selection needs at least 3 candidates")
        self._core = _core.GvoRefiner(str(Path(model_dir)), str(onnxruntime_library()),
                                      self.candidates, self.spread_deg, SELECTIONS[selection],
                                      num_threads)
        self.min_points = int(self._core.min_points)

    def encode(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(head input (P, H), inlier scores (P, m)) for patch features (P, m, 5) float32
        (``_core.PatchBuilder.build``)."""
        return self._core.encode(np.ascontiguousarray(features, dtype=np.float32))

    def angles(self, code: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Predicted unoriented angles (P, K) of candidates (P, K, 3) float32."""
        return self._core.angles(np.ascontiguousarray(code, dtype=np.float32),
                                 np.ascontiguousarray(candidates, dtype=np.float32))

    def refine(self, index: "_core.KnnIndex", coarse: np.ndarray, *, seed: int,
               confidence: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Refined unit normals (N, 3) float32 of the indexed points on the side of ``coarse``
        ((N, 3) unit, their NGL normals), and a confidence (N,) float32 in [0, 1]: the cosine of
        the angle the head predicts for the chosen normal itself."""
        if len(index) < self.min_points:
            raise ValueError(f"points: GVO needs at least {self.min_points} points, got {len(index)}")
        return self._core.refine(index, np.ascontiguousarray(coarse, dtype=np.float32), seed,
                                 confidence)
