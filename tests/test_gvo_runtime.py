"""The shipped GVO model: ONNX agrees with PyTorch, the refined pipeline's output properties."""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import nglo_rt
from nglo_rt import _core
from nglo_rt.gvo import MODELS_DIR, GvoRefiner, load_card

ROOT = Path(__file__).resolve().parents[1]


def _sphere(n, seed, noise=0.0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p + noise * rng.normal(size=p.shape), p


def test_shipped_model_is_small_and_documented():
    card = load_card()
    files = [MODELS_DIR / f for f in card["files"].values()]
    assert all(f.exists() for f in files)
    assert sum(f.stat().st_size for f in files) < 10 * 2**20
    training = card["training"]
    assert training["command"].startswith("python -m export.gvo_train")
    assert isinstance(training["seed"], int) and training["steps"] > 0
    assert not set(training["data"]["val_shapes"]) & {c.split("/")[0] for c in training["data"]["train_clouds"]}


def test_onnx_graphs_match_pytorch_on_identical_inputs():
    torch = pytest.importorskip("torch")
    sys.path.insert(0, str(ROOT))
    from export.gvo_export import load_net

    card = load_card()
    weights = ROOT / card["exported_from"]
    if not weights.exists():
        pytest.skip(f"training weights not present at {weights}")
    net = load_net(weights)
    refiner = GvoRefiner(num_threads=1)
    pts, normals = _sphere(3000, 0, noise=0.01)
    builder = _core.PatchBuilder(_core.KnnIndex(pts), card["shape"]["counts"], card["shape"]["factors"])
    _, features, _ = builder.build(np.arange(500), None, 1)
    cand = _core.cap_candidates(np.tile(np.float32([0, 0, 1]), (500, 1)), 9, 0.5, 3, 1)
    code, scores = refiner.encode(features)
    angles = refiner.angles(code, cand)
    with torch.no_grad():
        t_code, t_scores = net.encode(torch.from_numpy(features))
        t_angles = net.head(t_code, torch.from_numpy(cand))
    np.testing.assert_allclose(code, t_code.numpy(), atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(scores, t_scores.numpy(), atol=1e-5)
    np.testing.assert_allclose(angles, t_angles.numpy(), atol=1e-4)


def test_refined_normals_are_unit_outward_and_repeatable():
    pts, truth = _sphere(4000, 1, noise=0.003)
    n = nglo_rt.estimate(pts * 3.0 + 1e6, refine=True, num_threads=2)
    assert n.dtype == np.float32 and n.shape == pts.shape
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert np.mean((n * truth).sum(1) > 0) > 0.99
    np.testing.assert_array_equal(n, nglo_rt.estimate(pts * 3.0 + 1e6, refine=True, num_threads=2))


def test_refinement_is_not_worse_than_pca_on_a_noisy_sphere():
    pts, truth = _sphere(20000, 2, noise=0.01)

    def rmse(a):
        cos = np.abs((a * truth).sum(1)).clip(0, 1)
        return np.degrees(np.sqrt(np.mean(np.arccos(cos) ** 2)))

    refined = rmse(nglo_rt.estimate(pts, num_threads=2))
    pca = min(rmse(nglo_rt.pca_normals(pts, k=k)) for k in (16, 32, 64, 128))
    assert refined <= pca


def test_too_few_points_for_refinement_name_the_fallback():
    pts, _ = _sphere(100, 3)
    with pytest.raises(ValueError, match=r"at least 256 points.*refine=False"):
        nglo_rt.estimate(pts, refine=True)
    assert nglo_rt.estimate(pts).shape == (100, 3)


def test_estimator_serves_many_clouds_from_several_threads():
    est = nglo_rt.NormalEstimator(num_threads=1, seed=4, refine=True)
    clouds = [_sphere(1500 + 100 * i, 10 + i)[0] for i in range(4)]
    expected = est.estimate_many(clouds)
    got = [None] * len(clouds)

    def work(i):
        got[i] = est.estimate(clouds[i])

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(clouds))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(got, expected):
        np.testing.assert_array_equal(a, b)


def test_core_defaults_match_the_shipped_card():
    card = load_card()
    d = _core.GVO_DEFAULTS
    assert card["shape"]["counts"] == d["counts"] and card["shape"]["factors"] == d["factors"]
    assert card["runtime"]["candidates"] == d["candidates"]
    assert card["runtime"]["spread_deg"] == d["spread_deg"]
    assert card["runtime"]["score_power"] == d["score_power"]


def test_selection_options_are_validated():
    with pytest.raises(ValueError, match="selection"):
        GvoRefiner(num_threads=1, selection="best")
    with pytest.raises(ValueError, match="at least 3"):
        GvoRefiner(num_threads=1, candidates=2, selection="solve")
