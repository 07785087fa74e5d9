"""The C++ NGL network and its hand-written double backward pass agree with PyTorch autograd."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from nglo_rt import _core

torch = pytest.importorskip("torch")  # a test/training dependency only
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from export import ngl_reference as ref  # noqa: E402


@pytest.fixture(params=[(16, 1), (32, 3), (24, 4)], ids=lambda p: f"w{p[0]}d{p[1]}")
def case(request):
    width, depth = request.param
    rng = np.random.default_rng(width * 10 + depth)
    params = _core.mlp_initial_parameters(width, depth, 0.3, 5)
    params = params + rng.normal(0, 0.05, params.shape).astype(np.float32)  # off the init
    q = rng.uniform(-0.6, 0.6, (300, 3)).astype(np.float32)  # 300: spans several C++ chunks
    t = rng.normal(0, 0.05, (300, 3)).astype(np.float32)
    return width, depth, params, q, t


def test_forward_and_input_gradient(case):
    width, depth, params, q, _ = case
    f, g = _core.mlp_eval(width, depth, params, q)
    tf, tg = ref.value_and_input_gradient(torch.from_numpy(params.astype(np.float64)),
                                          torch.from_numpy(q.astype(np.float64)), width, depth)
    np.testing.assert_allclose(f, tf.detach().numpy(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(g, tg.numpy(), rtol=1e-4, atol=1e-5)


def test_loss_and_parameter_gradient(case):
    width, depth, params, q, t = case
    loss, grad = _core.mlp_loss_and_gradient(width, depth, params, q, t)
    p = torch.from_numpy(params.astype(np.float64)).requires_grad_(True)
    tl = ref.ngl_loss(p, torch.from_numpy(q.astype(np.float64)),
                      torch.from_numpy(t.astype(np.float64)), width, depth)
    (tgrad,) = torch.autograd.grad(tl, p)
    assert loss == pytest.approx(tl.item(), rel=1e-5)
    scale = np.abs(tgrad.numpy()).max()
    np.testing.assert_allclose(grad, tgrad.numpy(), rtol=1e-3, atol=1e-4 * scale)
    # The gradient reaches every layer (the double backward is not silently dropping terms).
    for w, _b in ref.split_parameters(torch.from_numpy(grad), width, depth):
        assert torch.count_nonzero(w) > 0


def test_initialisation_is_a_sphere_like_field():
    width, depth = 64, 3
    params = _core.mlp_initial_parameters(width, depth, 0.3, 0)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f_in, _ = _core.mlp_eval(width, depth, params, 0.05 * d)
    f_out, g_out = _core.mlp_eval(width, depth, params, 1.0 * d)
    assert np.mean(f_in < 0) > 0.9 and np.mean(f_out > 0) > 0.9
    assert np.mean((g_out * d).sum(1) > 0) > 0.9  # gradient points away from the centre


def test_bad_parameter_vector():
    with pytest.raises(ValueError, match="params must be a flat array"):
        _core.mlp_eval(8, 2, np.zeros(5, np.float32), np.zeros((2, 3), np.float32))
