"""PointNet++ and PointNet regressors of the lower Cholesky factor L of the 6×6 covariance.

Both take `points` [B, N, 3] (sensor frame, metres) and return L [B, 6, 6] in **scaled units**
(translation m, rotation deg; see covariance.py), lower-triangular with a positive diagonal.
A two-part network (`two_part=True`, the mixture loss) also has an outlier logit [B]
(`net.outputs(points)` → (L, logit)); `net(points)` is L either way. `SiCholesky` wraps a trained
network for export: it outputs `cholesky` = D·S⁻¹·L (SI, calibration D folded in), and for a
two-part network `outlier_probability` = sigmoid(logit + offset), the model contract of DESIGN §5. Everything here traces to plain ONNX ops (MatMul, TopK, Gather, ReduceMax, Softplus),
with the batch dimension dynamic and N fixed.

**Scan prior** (`prior=True`, `--prior scan`): the network also takes L_p [B, 6, 6], the lower
Cholesky factor of the scan-only prior P = L_p L_pᵀ (SI, unscaled; `scan_prior_cholesky.npy`, the
server computes the same), as `net(points, prior_cholesky)` / `net.outputs(points,
prior_cholesky)`. In scaled units L_p,s = S·L_p; the head sees the pooled point feature
concatenated with the 6 standardised (train mean/std, clipped to ±PRIOR_FEATURE_CLIP) numbers
log diag(L_p,s) and outputs a lower-triangular T with a positive diagonal (CholeskyHead, started
at T = I exactly: its last layer's weights zero); L = √s₀ · L_p,s · T, s₀ the one scale fitted on
train by inlier NLL (ScanPrior's buffers). So an untrained prior model is the scaled baseline
Σ = s₀·P + Λ, and training learns a correction to it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .covariance import LOWER, SCALE

ARCHS = ("pointnet2", "pointnet")
#: `--prior`: none, or the scan-only prior as a second input (ScanPrior).
PRIORS = ("none", "scan")
#: `scancov.prior` of a model that takes the scan prior (the input's definition, DESIGN §5).
PRIOR_METADATA = "scan_self_hessian_v1"
#: The second input's name in the exported graph.
PRIOR_INPUT = "scan_prior_cholesky"
#: How many prior features the head sees (log diag L_p,s) and their clip after standardising.
PRIOR_FEATURES = 6
PRIOR_FEATURE_CLIP = 5.0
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

    def __init__(self, width, two_part: bool = False):
        super().__init__()
        self.two_part = two_part
        self.mlp = _mlp([width, 128, 64], last_activation=True)
        self.out = nn.Linear(64, 21)
        # The outlier probability's logit (two-part models only), from the same 64 features.
        self.logit_out = nn.Linear(64, 1) if two_part else None
        rows, cols = LOWER
        diag = np.flatnonzero(rows == cols)
        off = np.flatnonzero(rows != cols)
        self.register_buffer("diag_index", torch.as_tensor(diag))
        place_off = torch.zeros(15, 36)
        place_off[torch.arange(15), torch.as_tensor(rows[off] * 6 + cols[off])] = 1.0
        self.register_buffer("place_off", place_off)
        self.register_buffer("off_index", torch.as_tensor(off))
        self.register_buffer("eye", torch.eye(6))

    def init_from(self, target_scaled: np.ndarray, p0: float | None = None,
                  weight_scale: float = 0.01):
        """Starts the network at `target_scaled` (an SPD 6×6 in scaled units) — and a two-part
        head at outlier probability `p0` — with small last layers (Cholesky weights × `weight_scale`;
        0 starts exactly at the target), so the first epochs refine a sensible start (DESIGN §4:
        Σ₀ = O, p₀ = 0.05)."""
        l = np.linalg.cholesky(target_scaled)
        d = np.diagonal(l).copy()
        m = l / d[None, :]
        rows, cols = LOWER
        v = np.zeros(21)
        diag = rows == cols
        v[diag] = np.log(np.maximum(d - MIN_DIAGONAL, 1e-12))
        v[~diag] = m[rows[~diag], cols[~diag]]
        with torch.no_grad():
            self.out.weight.mul_(weight_scale)
            self.out.bias.copy_(torch.as_tensor(v, dtype=self.out.bias.dtype))
            if self.logit_out is not None and p0 is not None:
                if not 0.0 < p0 < 1.0:
                    raise ValueError(f"p0 = {p0}: want 0 < p0 < 1")
                self.logit_out.weight.mul_(0.01)
                self.logit_out.bias.fill_(float(np.log(p0) - np.log1p(-p0)))

    def outlier_logit(self, features):
        """The outlier logit [B] (two-part heads only)."""
        return self.logit_out(self.mlp(features)).squeeze(-1)

    def forward(self, features):
        return self._cholesky(self.mlp(features))

    def both(self, features):
        """(L, logit): L [B, 6, 6] scaled units, logit [B] (None for a one-part head)."""
        h = self.mlp(features)
        logit = self.logit_out(h).squeeze(-1) if self.logit_out is not None else None
        return self._cholesky(h), logit

    def _cholesky(self, h):
        v = self.out(h)
        d = torch.exp(torch.clamp(v.index_select(1, self.diag_index), max=30.0)) + MIN_DIAGONAL
        m = (v.index_select(1, self.off_index) @ self.place_off).reshape(-1, 6, 6) + self.eye
        return m * d.unsqueeze(1)


class ScanPrior(nn.Module):
    """The scan-prior arithmetic of a prior model (see the module docstring), with its train-fitted
    constants as buffers: `s0` (the scale of s·P + Λ fitted on train by inlier NLL) and the mean
    and std of log diag(S·L_p) over the train rows."""

    def __init__(self):
        super().__init__()
        self.register_buffer("scale", torch.as_tensor(SCALE, dtype=torch.float32).reshape(6, 1))
        self.register_buffer("s0", torch.tensor(1.0))
        self.register_buffer("feature_mean", torch.zeros(PRIOR_FEATURES))
        self.register_buffer("feature_std", torch.ones(PRIOR_FEATURES))
        self.register_buffer("eye", torch.eye(6))

    def set_statistics(self, s0: float, prior_cholesky_si: np.ndarray):
        """Stores s₀ and the standardisation of log diag(S·L_p) over `prior_cholesky_si` (the train
        rows' L_p [M, 6, 6], SI)."""
        if not (np.isfinite(s0) and s0 > 0):
            raise ValueError(f"s0 = {s0}: want a finite scale > 0")
        diag = np.diagonal(np.asarray(prior_cholesky_si, dtype=np.float64), axis1=1, axis2=2)
        logs = np.log(np.maximum(diag * SCALE, 1e-30))
        mean = logs.mean(axis=0) if len(logs) else np.zeros(PRIOR_FEATURES)
        std = logs.std(axis=0) if len(logs) > 1 else np.ones(PRIOR_FEATURES)
        std = np.where(std > 1e-3, std, 1.0)
        with torch.no_grad():
            self.s0.fill_(float(s0))
            self.feature_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
            self.feature_std.copy_(torch.as_tensor(std, dtype=torch.float32))

    def scaled(self, prior_cholesky_si):
        """L_p,s = S·L_p (rows × 1 or 180/π), still lower-triangular."""
        return prior_cholesky_si * self.scale

    def features(self, lp_scaled):
        """log diag(L_p,s), standardised and clipped: [B, 6]."""
        diag = (lp_scaled * self.eye).sum(-1)
        z = (torch.log(torch.clamp(diag, min=1e-30)) - self.feature_mean) / self.feature_std
        return torch.clamp(z, -PRIOR_FEATURE_CLIP, PRIOR_FEATURE_CLIP)

    def combine(self, lp_scaled, t):
        """L = √s₀ · L_p,s · T (lower-triangular: a product of lower-triangulars)."""
        return torch.sqrt(self.s0) * (lp_scaled @ t)


class _Regressor(nn.Module):
    """What both archs share: the head (and the optional scan prior) on top of `features`."""

    def _make_head(self, width, two_part, prior):
        self.prior = ScanPrior() if prior else None
        self.head = CholeskyHead(width + (PRIOR_FEATURES if prior else 0), two_part)

    @property
    def has_prior(self) -> bool:
        return self.prior is not None

    def forward(self, points, prior_cholesky=None):
        if self.prior is None:
            return self.head(self.features(points))
        return self.outputs(points, prior_cholesky)[0]

    def outputs(self, points, prior_cholesky=None):
        """(L scaled [B, 6, 6], outlier logit [B] or None); `prior_cholesky` [B, 6, 6] (SI L_p)
        is required by a prior model and ignored otherwise."""
        f = self.features(points)
        if self.prior is None:
            return self.head.both(f)
        if prior_cholesky is None:
            raise ValueError(f"this model takes the scan prior: pass {PRIOR_INPUT} [B, 6, 6]")
        lp = self.prior.scaled(prior_cholesky)
        t, logit = self.head.both(torch.cat([f, self.prior.features(lp)], dim=-1))
        return self.prior.combine(lp, t), logit


def _feature_norm(width, enabled):
    """BatchNorm over the pooled global feature (`feature_norm`), or the identity. Measured on
    out/trial: at PyTorch's default init a max-pooled feature varies across scans by ~10 % of its
    value (std over frames 0.006 vs mean 0.07), so the head saw almost the same input for a street
    and an open field and learned one constant Σ and p; standardising it over the batch (running
    statistics at export: a plain BatchNormalization) lets the head tell scenes apart at once."""
    return nn.BatchNorm1d(width) if enabled else nn.Identity()


class PointNet(_Regressor):
    """Shared per-point MLP 3 → 64 → 128 → 256, max pool over points, [BatchNorm,] MLP head."""

    def __init__(self, max_range: float, two_part: bool = False, feature_norm: bool = False,
                 prior: bool = False):
        super().__init__()
        self.register_buffer("inv_range", torch.tensor(1.0 / max_range))
        self.point_mlp = _mlp([3, 64, 128, 256])
        self.norm = _feature_norm(256, feature_norm)
        self._make_head(256, two_part, prior)

    def features(self, points):
        return self.norm(self.point_mlp(points * self.inv_range).max(dim=1).values)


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


class PointNet2(_Regressor):
    """PointNet++ (single-scale grouping): SA(256 centroids, k = 24) → SA(64, k = 16) → global
    PointNet over the 64 centroids → head. Needs N ≥ 256, FPS-ordered input."""

    def __init__(self, max_range: float, num_points: int, two_part: bool = False,
                 feature_norm: bool = False, prior: bool = False):
        super().__init__()
        if num_points < 256:
            raise ValueError(f"pointnet2 needs at least 256 input points, the data has {num_points}")
        self.register_buffer("inv_range", torch.tensor(1.0 / max_range))
        self.sa1 = SetAbstraction(256, 24, 0, [32, 32, 64], radius=0.05)
        self.sa2 = SetAbstraction(64, 16, 64, [64, 64, 128], radius=0.15)
        self.global_mlp = _mlp([3 + 128, 128, 256])
        self.norm = _feature_norm(256, feature_norm)
        self._make_head(256, two_part, prior)

    def features(self, points):
        xyz = points * self.inv_range
        xyz1, f1 = self.sa1(xyz, None)
        xyz2, f2 = self.sa2(xyz1, f1)
        return self.norm(self.global_mlp(torch.cat([xyz2, f2], dim=-1)).max(dim=1).values)


def build(arch: str, max_range: float, num_points: int, two_part: bool = False,
          feature_norm: bool = False, prior: bool = False) -> nn.Module:
    if arch == "pointnet":
        return PointNet(max_range, two_part, feature_norm, prior)
    if arch == "pointnet2":
        return PointNet2(max_range, num_points, two_part, feature_norm, prior)
    raise ValueError(f"unknown arch {arch!r}; one of {', '.join(ARCHS)}")


class SiCholesky(nn.Module):
    """The exported graph: `cholesky` = D·S⁻¹·L_scaled (row i multiplied by √s_i / SCALE_i, with
    D = blockdiag(√s_t I₃, √s_r I₃) the calibration), still lower-triangular with a positive
    diagonal, so the server's L Lᵀ + Λ is the calibrated Σ in m², m·rad, rad². For a two-part net
    also `outlier_probability` = sigmoid(logit + logit_offset) [B] (the calibrated offset). A prior
    net takes a second input `scan_prior_cholesky` [B, 6, 6] (SI L_p, as in the dataset)."""

    def __init__(self, net: nn.Module, s_t: float = 1.0, s_r: float = 1.0,
                 logit_offset: float = 0.0):
        super().__init__()
        self.net = net
        self.two_part = bool(getattr(net.head, "two_part", False))
        self.has_prior = getattr(net, "prior", None) is not None
        d = np.sqrt(np.array([s_t] * 3 + [s_r] * 3, dtype=np.float64)) / SCALE
        self.register_buffer("row_scale", torch.as_tensor(d, dtype=torch.float32).reshape(6, 1))
        self.register_buffer("logit_offset", torch.tensor(float(logit_offset), dtype=torch.float32))

    @property
    def output_names(self) -> list[str]:
        return ["cholesky", "outlier_probability"] if self.two_part else ["cholesky"]

    @property
    def input_names(self) -> list[str]:
        return ["points", PRIOR_INPUT] if self.has_prior else ["points"]

    def forward(self, points, scan_prior_cholesky=None):
        if not self.two_part:
            return self.net(points, scan_prior_cholesky) * self.row_scale
        chol, logit = self.net.outputs(points, scan_prior_cholesky)
        return chol * self.row_scale, torch.sigmoid(logit + self.logit_offset)
