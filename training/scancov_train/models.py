"""PointNet++ and PointNet regressors of the lower Cholesky factor L of the 6×6 covariance.

Both take `points` [B, N, 3] (sensor frame, metres) and return L [B, 6, 6] in **scaled units**
(translation m, rotation deg; see covariance.py), lower-triangular with a positive diagonal.
`SiCholesky` wraps a trained network for export: it outputs L_SI = S⁻¹ L, the model contract of
DESIGN §5. Everything here traces to plain ONNX ops (MatMul, TopK, Gather, ReduceMax, Softplus),
with the batch dimension dynamic and N fixed.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .covariance import LOWER, SCALE

ARCHS = ("pointnet2", "pointnet")
#: Smallest diagonal entry of L (scaled units: 1e-4 m / 1e-4 deg of standard deviation).
MIN_DIAGONAL = 1e-4


def _mlp(widths, last_activation=True):
    layers = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(a, b))
        if last_activation or i < len(widths) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class CholeskyHead(nn.Module):
    """features → 21 numbers → L = M·D, lower-triangular with a positive diagonal: M unit lower
    triangular with the 15 free entries below the diagonal, D = diag(exp(v) + MIN_DIAGONAL) from
    the other 6 (so Ŷ = M D² Mᵀ, an LDLᵀ factorisation). The diagonal lives in log space, where
    the labels spread over ten orders of magnitude (1e-6 m² in a street, 10 m² in a tunnel) and a
    step moves every scale alike; M is dimensionless. Two constant matrix products place the
    numbers, so it exports as plain MatMul/Exp/Mul."""

    def __init__(self, width):
        super().__init__()
        self.mlp = _mlp([width, 128, 64], last_activation=True)
        self.out = nn.Linear(64, 21)
        rows, cols = LOWER
        diag = np.flatnonzero(rows == cols)
        off = np.flatnonzero(rows != cols)
        self.register_buffer("diag_index", torch.as_tensor(diag))
        place_off = torch.zeros(15, 36)
        place_off[torch.arange(15), torch.as_tensor(rows[off] * 6 + cols[off])] = 1.0
        self.register_buffer("place_off", place_off)
        self.register_buffer("off_index", torch.as_tensor(off))
        self.register_buffer("eye", torch.eye(6))

    def init_from(self, target_scaled: np.ndarray):
        """Starts the network at `target_scaled` (an SPD 6×6 in scaled units), with a small last
        layer, so the first epochs refine a sensible covariance."""
        l = np.linalg.cholesky(target_scaled)
        d = np.diagonal(l).copy()
        m = l / d[None, :]
        rows, cols = LOWER
        v = np.zeros(21)
        diag = rows == cols
        v[diag] = np.log(np.maximum(d - MIN_DIAGONAL, 1e-12))
        v[~diag] = m[rows[~diag], cols[~diag]]
        with torch.no_grad():
            self.out.weight.mul_(0.01)
            self.out.bias.copy_(torch.as_tensor(v, dtype=self.out.bias.dtype))

    def forward(self, features):
        v = self.out(self.mlp(features))
        d = torch.exp(torch.clamp(v.index_select(1, self.diag_index), max=30.0)) + MIN_DIAGONAL
        m = (v.index_select(1, self.off_index) @ self.place_off).reshape(-1, 6, 6) + self.eye
        return m * d.unsqueeze(1)


class PointNet(nn.Module):
    """Shared per-point MLP 3 → 64 → 128 → 256, max pool over points, MLP head."""

    def __init__(self, max_range: float):
        super().__init__()
        self.register_buffer("inv_range", torch.tensor(1.0 / max_range))
        self.point_mlp = _mlp([3, 64, 128, 256])
        self.head = CholeskyHead(256)

    def forward(self, points):
        f = self.point_mlp(points * self.inv_range)
        return self.head(f.max(dim=1).values)


def _gather_rows(values, idx):
    """values [B, N, C], idx [B, M, K] (indices into N) → [B, M, K, C], as one flat Gather."""
    b, n, c = values.shape
    offset = (torch.arange(b, device=idx.device) * n).reshape(-1, 1, 1)
    flat = (idx + offset).reshape(-1)
    return values.reshape(-1, c).index_select(0, flat).reshape(idx.shape + (c,))


class SetAbstraction(nn.Module):
    """One PointNet++ level. Centroids are the first `centroids` input points, which for FPS
    input order *are* the FPS sample of that size (DESIGN §5), so no sampling runs in the graph.
    Each centroid groups its `k` nearest input points (kNN, in-graph TopK); the local PointNet
    sees their offsets (divided by `radius`, in normalised units) and features."""

    def __init__(self, centroids, k, in_features, widths, radius):
        super().__init__()
        self.centroids, self.k, self.radius = centroids, k, radius
        self.mlp = _mlp([3 + in_features] + widths)

    def forward(self, xyz, features):
        c = xyz[:, : self.centroids]
        d = (
            (c * c).sum(-1, keepdim=True)
            + (xyz * xyz).sum(-1).unsqueeze(1)
            - 2.0 * c @ xyz.transpose(1, 2)
        )
        idx = torch.topk(d, self.k, dim=-1, largest=False).indices
        offsets = (_gather_rows(xyz, idx) - c.unsqueeze(2)) / self.radius
        if features is not None:
            offsets = torch.cat([offsets, _gather_rows(features, idx)], dim=-1)
        return c, self.mlp(offsets).max(dim=2).values


class PointNet2(nn.Module):
    """PointNet++ (single-scale grouping): SA(256 centroids, k = 24) → SA(64, k = 16) → global
    PointNet over the 64 centroids → head. Needs N ≥ 256, FPS-ordered input."""

    def __init__(self, max_range: float, num_points: int):
        super().__init__()
        if num_points < 256:
            raise ValueError(f"pointnet2 needs at least 256 input points, the data has {num_points}")
        self.register_buffer("inv_range", torch.tensor(1.0 / max_range))
        self.sa1 = SetAbstraction(256, 24, 0, [32, 32, 64], radius=0.05)
        self.sa2 = SetAbstraction(64, 16, 64, [64, 64, 128], radius=0.15)
        self.global_mlp = _mlp([3 + 128, 128, 256])
        self.head = CholeskyHead(256)

    def forward(self, points):
        xyz = points * self.inv_range
        xyz1, f1 = self.sa1(xyz, None)
        xyz2, f2 = self.sa2(xyz1, f1)
        g = self.global_mlp(torch.cat([xyz2, f2], dim=-1)).max(dim=1).values
        return self.head(g)


def build(arch: str, max_range: float, num_points: int) -> nn.Module:
    if arch == "pointnet":
        return PointNet(max_range)
    if arch == "pointnet2":
        return PointNet2(max_range, num_points)
    raise ValueError(f"unknown arch {arch!r}; one of {', '.join(ARCHS)}")


class SiCholesky(nn.Module):
    """The exported graph: L_SI = S⁻¹ L_scaled (row i divided by s_i), still lower-triangular with
    a positive diagonal, so the server's L Lᵀ is the covariance in m², m·rad, rad²."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net
        self.register_buffer("inv_scale", torch.as_tensor(1.0 / SCALE, dtype=torch.float32).reshape(6, 1))

    def forward(self, points):
        return self.net(points) * self.inv_scale
