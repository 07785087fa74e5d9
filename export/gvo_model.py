"""GVO: the PyTorch model that scores a point's candidate normals (training and export only).

The candidates are the point's plane fits at the scales of ``nglo_rt._core.scale_fits`` (16 to
512 nearest points), plain and guided (neighbours weighted by how well their NGL normal agrees
with the point's), and its jets (quadric fits at 32 to 256); each comes with rotation-, translation- and scale-invariant features (how
flat the neighbourhood is at that scale, how far the point lies off its plane, how much the
candidate disagrees with the NGL normal and with the others). The network predicts each
candidate's unoriented angle to the true normal (the paper's angle head, over candidates
chosen by geometry instead of at random) and turns the predictions into blend weights, softmax(-angle / temperature); the
runtime's normal is the dominant axis of the weighted candidates (``_core.blend_axes``).
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn


@dataclasses.dataclass(frozen=True)
class GvoShape:
    scales: tuple = (16, 32, 64, 128, 256, 512)  # must equal the core's (GVO_DEFAULTS["scales"])
    guided: bool = True  # a guided fit per scale after the plain ones (False: plain only, ablation)
    jets: tuple = (32, 64, 128, 256)  # a jet (quadric) fit at these scales (GVO_DEFAULTS["jet_scales"])
    features: int = 22  # per candidate (GVO_DEFAULTS["features"])
    hidden: int = 96  # first layer: the candidate's own features + every candidate's (context)
    head: int = 64  # second layer
    context: bool = True  # False: each candidate judged from its own features alone (ablation)

    @property
    def candidates(self) -> int:  # GVO_DEFAULTS["candidates"]
        return len(self.scales) * (2 if self.guided else 1) + len(self.jets)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["scales"] = list(self.scales)
        d["jets"] = list(self.jets)
        return d


class GvoNet(nn.Module):
    """features (B, C, F) -> (predicted angles (B, C) in radians, blend weights (B, C))."""

    def __init__(self, shape: GvoShape = GvoShape(), mean=None, std=None):
        super().__init__()
        self.shape = shape
        s, f, h = shape.candidates, shape.features, shape.hidden
        # Feature standardisation from the training set, part of the exported graph.
        self.register_buffer("mean", torch.zeros(f) if mean is None else torch.as_tensor(mean).float())
        self.register_buffer("std", torch.ones(f) if std is None else torch.as_tensor(std).float())
        self.register_buffer("which", torch.eye(s))  # which candidate (scale and kind), one-hot
        self.own = nn.Linear(f + s, h)
        self.context = nn.Linear(s * f, h, bias=False) if shape.context else None
        self.hidden2 = nn.Linear(h, shape.head)
        self.angle = nn.Linear(shape.head, 1)
        self.log_temperature = nn.Parameter(torch.tensor(math.log(0.05)))

    def forward(self, features: torch.Tensor):
        x = (features - self.mean) / self.std
        b = x.shape[0]
        own = torch.cat([x, self.which.expand(b, -1, -1)], dim=-1)
        h = self.own(own)
        if self.shape.context:
            h = h + self.context(x.reshape(b, -1)).unsqueeze(1)
        h = torch.relu(h)
        angles = self.angle(torch.relu(self.hidden2(h))).squeeze(-1)
        weights = torch.softmax(-angles / self.log_temperature.exp(), dim=-1)
        return angles, weights


def blend(axes: torch.Tensor, weights: torch.Tensor, steps: int = 3) -> torch.Tensor:
    """The training twin of ``_core.blend_axes`` (same steps): the dominant axis of
    sum_s w_s a_s a_s^T by power steps from the weighted mean of the axes aligned with a_0."""
    sign = torch.where((axes * axes[:, :1]).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    v = (weights.unsqueeze(-1) * axes * sign).sum(1)
    v = v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-12)
    m = torch.einsum("ps,psi,psj->pij", weights, axes, axes)
    for _ in range(steps):
        v = torch.einsum("pij,pj->pi", m, v)
        v = v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-12)
    return v
