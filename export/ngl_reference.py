"""PyTorch reference of the NGL network and loss, mirroring cpp/src/mlp.cpp (development only).

Parameter layout (shared with the C++ core): for each layer l = 0..depth, W_l (out x in,
row-major) then b_l (out); hidden layers are ReLU, 3 -> width x depth -> 1.
"""

from __future__ import annotations

import torch


def split_parameters(flat: torch.Tensor, width: int, depth: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Views (W, b) per layer into the flat parameter vector."""
    layers, off = [], 0
    for l in range(depth + 1):
        fan_in = 3 if l == 0 else width
        fan_out = 1 if l == depth else width
        w = flat[off : off + fan_out * fan_in].view(fan_out, fan_in)
        off += fan_out * fan_in
        b = flat[off : off + fan_out]
        off += fan_out
        layers.append((w, b))
    if off != flat.numel():
        raise ValueError(f"expected {off} parameters for width={width}, depth={depth}, got {flat.numel()}")
    return layers


def mlp(flat: torch.Tensor, x: torch.Tensor, width: int, depth: int) -> torch.Tensor:
    """f(x) for x of shape (M, 3); returns (M,)."""
    layers = split_parameters(flat, width, depth)
    h = x
    for w, b in layers[:-1]:
        h = torch.relu(h @ w.T + b)
    w, b = layers[-1]
    return (h @ w.T + b)[:, 0]


def value_and_input_gradient(flat, x, width, depth, *, create_graph=False):
    """f (M,) and grad_x f (M, 3)."""
    x = x.detach().requires_grad_(True)
    f = mlp(flat, x, width, depth)
    (g,) = torch.autograd.grad(f.sum(), x, create_graph=create_graph)
    return f, g


def ngl_loss(flat, queries, targets, width, depth) -> torch.Tensor:
    """Mean over queries of || f(q) grad f(q)/|grad f(q)| - t(q) ||_2 (the paper's NGL loss)."""
    f, g = value_and_input_gradient(flat, queries, width, depth, create_graph=True)
    v = g / g.norm(dim=1, keepdim=True).clamp_min(1e-12)
    return (f[:, None] * v - targets).norm(dim=1).mean()
