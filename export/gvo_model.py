"""GVO-lite: the PyTorch model that scores candidate normals of a local patch (training only).

A CPU-sized version of the paper's GVO (see README, "GVO design"): a per-point encoder with
learned distance weights, a global context, an inlier-score branch that weights each point's
features before the final max-pool, and an angle head over candidate vectors. The graph splits
in two for inference (see export/gvo_export.py): ``encode`` once per patch, ``head`` per
candidate, so the patch is never re-encoded for more candidates.

Inputs are the per-point features of ``nglo_rt._core.PatchBuilder`` patches (patch frame: the
query point at the origin, z = the patch's PCA normal facing the coarse normal).
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn


@dataclasses.dataclass(frozen=True)
class GvoShape:
    # Patch levels (nglo_rt._core.PatchBuilder): counts[l] nearest points of a 1/factors[l]
    # subsample of the cloud; level 0 is the cloud itself.
    counts: tuple = (32, 16, 16)
    factors: tuple = (1, 8, 64)
    inputs: int = 5  # per-point features (kPatchFeatures): level-scaled xyz, |p|, level id
    point: int = 32  # first per-point layer
    feature: int = 48  # per-point feature width (second layer, context, code)
    query: int = 32  # candidate-vector branch width
    head: int = 64  # first head layer (second: head // 2)
    distance_weights: bool = True  # w = sigmoid(b - a |p|) on the per-point features
    inlier_score: bool = True  # score-weighted final max-pool

    @property
    def m(self) -> int:
        return int(sum(self.counts))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["counts"], d["factors"] = list(self.counts), list(self.factors)
        return d


class GvoNet(nn.Module):
    def __init__(self, shape: GvoShape = GvoShape()):
        super().__init__()
        self.shape = shape
        f, q, h = shape.feature, shape.query, shape.head
        # w(0) ~ 0.98, w(1) ~ 0.27: start near-uniform, let training sharpen it.
        self.dist_a = nn.Parameter(torch.tensor(5.0))
        self.dist_b = nn.Parameter(torch.tensor(4.0))
        self.pt1 = nn.Linear(shape.inputs, shape.point)
        self.pt2 = nn.Linear(shape.point, f)
        self.mix_local = nn.Linear(f, f)
        self.mix_global = nn.Linear(f, f, bias=False)
        self.score = nn.Linear(f, 1)
        self.q1 = nn.Linear(3, q)
        self.q2 = nn.Linear(q, q)
        self.h1_code = nn.Linear(f, h)
        self.h1_query = nn.Linear(q, h, bias=False)
        self.h2 = nn.Linear(h, h // 2)
        self.h3 = nn.Linear(h // 2, 1)

    def encode(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """features (B, m, inputs) -> (head input (B, head), inlier scores (B, m) in (0.01, 1.01))."""
        x = torch.relu(self.pt2(torch.relu(self.pt1(features))))
        if self.shape.distance_weights:
            r = features[..., 3:4]  # distance from the query point, common scale
            x = x * torch.sigmoid(self.dist_b - self.dist_a * r)
        context = x.max(dim=1).values
        h = torch.relu(self.mix_local(x) + self.mix_global(context).unsqueeze(1))
        s = 0.01 + torch.sigmoid(self.score(h))
        if self.shape.inlier_score:
            h = h * s
        code = h.max(dim=1).values
        return self.h1_code(code), s.squeeze(-1)

    def head(self, code: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """code (B, head) from ``encode``, candidates (B, K, 3) unit -> angles (B, K), radians."""
        qf = torch.relu(self.q2(torch.relu(self.q1(candidates))))
        z = torch.relu(code.unsqueeze(1) + self.h1_query(qf))
        return self.h3(torch.relu(self.h2(z))).squeeze(-1)

    def forward(self, features: torch.Tensor, candidates: torch.Tensor):
        code, scores = self.encode(features)
        return self.head(code, candidates), scores


class GvoEncoder(nn.Module):
    """The export view of ``GvoNet.encode``: (head input, inlier scores)."""

    def __init__(self, net: GvoNet):
        super().__init__()
        self.net = net

    def forward(self, features: torch.Tensor):
        return self.net.encode(features)


class GvoHead(nn.Module):
    """The export view of ``GvoNet.head``."""

    def __init__(self, net: GvoNet):
        super().__init__()
        self.net = net

    def forward(self, code: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        return self.net.head(code, candidates)
