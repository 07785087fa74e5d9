"""GVO refinement at run time: C++ patches and candidates, onnxruntime scoring, a linear solve."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import _core
from ._select import argmin_candidate, solve_from_angles

MODELS_DIR = Path(__file__).resolve().parent / "models"
CHUNK = 2048  # points per onnxruntime call: bounds memory (~40 MB of activations) at full speed


def load_card(model_dir: Path = MODELS_DIR) -> dict:
    """The shipped model card (``models/gvo_card.json``)."""
    path = Path(model_dir) / "gvo_card.json"
    if not path.exists():
        raise FileNotFoundError(f"GVO model card not found at {path}")
    return json.loads(path.read_text())


class GvoRefiner:
    """Loads the two GVO graphs once; ``refine`` is safe to call from several threads."""

    def __init__(self, *, num_threads: int, model_dir: str | Path = MODELS_DIR,
                 candidates: int | None = None, spread_deg: float | None = None,
                 selection: str = "solve"):
        import onnxruntime as ort

        model_dir = Path(model_dir)
        card = load_card(model_dir)
        self.m = int(card["shape"]["m"])
        self.candidates = int(candidates or card["runtime"]["candidates"])
        self.spread = math.radians(spread_deg if spread_deg is not None else card["runtime"]["spread_deg"])
        if selection not in ("solve", "argmin"):
            raise ValueError(f"selection must be 'solve' or 'argmin', got {selection!r}")
        if selection == "solve" and self.candidates < 3:
            raise ValueError("the least-squares selection needs at least 3 candidates")
        self.selection = selection
        self.num_threads = num_threads
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = num_threads  # the one thread setting, shared with C++
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        providers = ["CPUExecutionProvider"]
        files = card["files"]
        self._encoder = ort.InferenceSession(str(model_dir / files["encoder"]), opts, providers=providers)
        self._head = ort.InferenceSession(str(model_dir / files["head"]), opts, providers=providers)

    def score(self, patches: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Predicted unoriented angles (P, K) for patches (P, m, 3) and candidates (P, K, 3)."""
        code = self._encoder.run(None, {"patch": patches})[0]
        return self._head.run(None, {"code": code, "candidates": candidates})[0]

    def refine(self, index: "_core.KnnIndex", coarse: np.ndarray, *, seed: int) -> np.ndarray:
        """Refined unit normals (N, 3) float32 on the side of ``coarse`` ((N, 3) float32 unit,
        the NGL normals of the indexed points)."""
        n = len(index)
        if n < self.m:
            raise ValueError(f"points: GVO needs at least {self.m} points, got {n}")
        coarse = np.ascontiguousarray(coarse, dtype=np.float32)
        out = np.empty((n, 3), np.float32)
        t = self.num_threads
        for begin in range(0, n, CHUNK):
            rows = np.arange(begin, min(n, begin + CHUNK), dtype=np.int64)
            patches, frames, _ = _core.build_patches(index, self.m, rows, coarse, t)
            local = np.einsum("pij,pj->pi", frames, coarse[rows])
            cand = _core.cap_candidates(np.ascontiguousarray(local), self.candidates, self.spread,
                                        seed + begin, t)
            angles = self.score(patches, cand)
            if self.selection == "solve":
                best = solve_from_angles(cand, angles)
            else:
                best = argmin_candidate(cand, angles)
            world = np.einsum("pji,pj->pi", frames, best)  # R^T n: back to the cloud's frame
            flip = np.einsum("pi,pi->p", world, coarse[rows]) < 0  # keep NGL's orientation
            world[flip] = -world[flip]
            out[rows] = world / np.linalg.norm(world, axis=1, keepdims=True)
        return out
