"""The shipped GVO model: ONNX agrees with PyTorch, the refined pipeline's output properties."""

from __future__ import annotations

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


def test_onnx_graph_matches_pytorch_on_identical_inputs():
    torch = pytest.importorskip("torch")
    sys.path.insert(0, str(ROOT))
    from export.gvo_export import load_net
    from export.gvo_model import blend

    card = load_card()
    weights = ROOT / card["exported_from"]
    if not weights.exists():
        pytest.skip(f"training weights not present at {weights}")
    net = load_net(weights)
    refiner = GvoRefiner(num_threads=1)
    pts, truth = _sphere(3000, 0, noise=0.01)
    guides = truth.astype(np.float32)
    axes, features = _core.scale_fits(_core.KnnIndex(pts), np.arange(0, 3000, 5), guides, 1)
    angles, w = refiner.score(features)
    with torch.no_grad():
        t_angles, t_w = net(torch.from_numpy(features))
        t_blend = blend(torch.from_numpy(axes), t_w).numpy()
    np.testing.assert_allclose(angles, t_angles.numpy(), atol=1e-5)
    np.testing.assert_allclose(w, t_w.numpy(), atol=1e-5)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)
    # The core's blend is the training twin's, up to the sign it then chooses.
    core = _core.blend_axes(axes, w, None)
    np.testing.assert_allclose(np.abs((core * t_blend).sum(1)), 1.0, atol=1e-5)


def test_bad_feature_shapes_are_rejected():
    refiner = GvoRefiner(num_threads=1)
    c, f = _core.GVO_DEFAULTS["candidates"], _core.GVO_DEFAULTS["features"]
    with pytest.raises(ValueError, match=rf"features must have shape \(P, {c}, {f}\)"):
        refiner.score(np.zeros((4, 6, f), np.float32))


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

    refined = rmse(nglo_rt.estimate(pts, num_threads=2))  # refined by default
    pca = min(rmse(nglo_rt.pca_normals(pts, k=k)) for k in (16, 32, 64, 128))
    assert refined <= pca


def test_refinement_beats_pca_at_the_sharp_edges_of_a_cube():
    # Fits across an edge tilt; the network's choice (small or guided fits there) must not.
    rng = np.random.default_rng(3)
    n = 20000
    face, uv = rng.integers(0, 6, n), rng.uniform(-1, 1, (n, 2))
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    pts, truth = np.zeros((n, 3)), np.zeros((n, 3))
    for a in range(3):
        m, (u, v) = axis == a, [d for d in range(3) if d != a]
        pts[m, a], pts[m, u], pts[m, v], truth[m, a] = sign[m], uv[m, 0], uv[m, 1], sign[m]

    def rmse(a):
        cos = np.abs((a * truth).sum(1)).clip(0, 1)
        return np.degrees(np.sqrt(np.mean(np.arccos(cos) ** 2)))

    refined = nglo_rt.estimate(pts, num_threads=2)
    assert rmse(refined) < min(rmse(nglo_rt.pca_normals(pts, k=k)) for k in (16, 32, 64, 128))
    assert rmse(refined) < rmse(nglo_rt.estimate(pts, refine=False, num_threads=2))
    assert np.mean((refined * truth).sum(1) > 0) > 0.99  # and outward


def test_too_few_points_for_refinement_name_the_fallback():
    pts, _ = _sphere(100, 3)
    with pytest.raises(ValueError, match=r"at least 512 points.*refine=False"):
        nglo_rt.estimate(pts, refine=True)
    with pytest.raises(ValueError, match=r"at least 512 points.*refine=False"):
        nglo_rt.estimate(pts)  # refined by default
    assert nglo_rt.estimate(pts, refine=False).shape == (100, 3)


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


def test_core_scales_match_the_shipped_card():
    card = load_card()
    assert card["shape"]["scales"] == _core.GVO_DEFAULTS["scales"]
    assert card["shape"]["features"] == _core.GVO_DEFAULTS["features"]
    assert card["shape"]["jets"] == _core.GVO_DEFAULTS["jet_scales"]
    kinds = 2 if card["shape"]["guided"] else 1  # plain fits, and guided ones, then the jets
    assert (len(card["shape"]["scales"]) * kinds + len(card["shape"]["jets"])
            == _core.GVO_DEFAULTS["candidates"])
