"""Post-training calibration (DESIGN §4) and the baselines' one-scale fits, by inlier NLL.

- Covariance: Σ(s_t, s_r) = D·C·D + Λ, D = blockdiag(√s_t I₃, √s_r I₃), C = L Lᵀ the network's
  (uncalibrated, SI) output; (s_t, s_r) minimise the inlier NLL (per frame: the mean −log N(ξ; 0, Σ)
  over the frame's inlier samples; averaged over the frames that have inliers). Λ makes this
  non-homogeneous in s, so there is no closed form: a search in log10 s — a grid of step 0.5 over
  [−8, 8], then LEVELS refinements, each a 9-point grid (per axis) of a quarter of the step about
  the best point — deterministic, and immune to the flat regions Λ creates.
- Outlier probability: p = sigmoid(z + b), b minimising the Bernoulli NLL of the per-sample inlier
  flags, −Σ_frames [o_m ln p_m + k_m ln(1 − p_m)] (o_m outliers and k_m inliers of frame m); its
  derivative Σ (n_m p_m − o_m) is increasing in b, so b is found by bisection in [−30, 30].
- Baselines: one s for Σ = s·C + Λ, the same search on one axis, fitted on the train split.
"""

from __future__ import annotations

import numpy as np
import torch

from .covariance import regularize
from .likelihood import gaussian_nll

LOG_RANGE = (-8.0, 8.0)
COARSE_STEP = 0.5
LEVELS = 5
LOGIT_BOUND = 30.0


def scaled_sigma(cov_si, s_t: float, s_r: float) -> np.ndarray:
    """Σ = D·C·D + Λ (SI, float64 [M, 6, 6]) for D = blockdiag(√s_t I₃, √s_r I₃)."""
    d = np.sqrt(np.array([s_t] * 3 + [s_r] * 3, dtype=np.float64))
    return regularize(np.asarray(cov_si, dtype=np.float64) * d[:, None] * d[None, :])


def inlier_nll_frames(sigma_si, data) -> np.ndarray:
    """Per-frame inlier NLL [M] of `data`'s samples under Σ (SI, already floored); NaN for a frame
    without inlier samples."""
    if len(data) == 0:
        return np.zeros(0)
    with torch.no_grad():
        return gaussian_nll(data.samples, data.inlier_mask, sigma_si).numpy()


def inlier_nll(sigma_si, data) -> float:
    """Mean of the per-frame inlier NLL over the frames that have inliers (NaN if none has)."""
    v = inlier_nll_frames(sigma_si, data)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def _search(objective, dims: int) -> tuple[np.ndarray, float]:
    lo, hi = LOG_RANGE
    axis = np.arange(lo, hi + COARSE_STEP / 2, COARSE_STEP)
    pts = np.stack(np.meshgrid(*[axis] * dims, indexing="ij"), -1).reshape(-1, dims)
    vals = np.array([objective(10.0 ** p) for p in pts])
    vals = np.where(np.isfinite(vals), vals, np.inf)
    best, best_val = pts[int(np.argmin(vals))], float(vals.min())
    step = COARSE_STEP
    for _ in range(LEVELS):
        step /= 4.0
        local = best[None, :] + step * np.stack(
            np.meshgrid(*[np.arange(-4, 5)] * dims, indexing="ij"), -1).reshape(-1, dims)
        local = np.clip(local, lo, hi)
        v = np.array([objective(10.0 ** p) for p in local])
        v = np.where(np.isfinite(v), v, np.inf)
        if v.min() < best_val:
            best, best_val = local[int(np.argmin(v))], float(v.min())
    return 10.0 ** best, best_val


def fit_scales(cov_si, data, tied: bool = False) -> dict:
    """(s_t, s_r) minimising the inlier NLL of `data` under D·C·D + Λ (`tied`: s_t = s_r).
    Without any inlier sample: s = 1 (nothing to fit), `fitted` False."""
    cov_si = np.asarray(cov_si, dtype=np.float64)
    frames = int(np.any(data.inlier_mask, axis=1).sum()) if len(data) else 0
    if frames == 0:
        return {"s_t": 1.0, "s_r": 1.0, "inlier_nll": float("nan"), "frames": 0, "fitted": False}
    if tied:
        s, val = _search(lambda s: inlier_nll(scaled_sigma(cov_si, s[0], s[0]), data), 1)
        s_t = s_r = float(s[0])
    else:
        s, val = _search(lambda s: inlier_nll(scaled_sigma(cov_si, s[0], s[1]), data), 2)
        s_t, s_r = float(s[0]), float(s[1])
    return {"s_t": s_t, "s_r": s_r, "inlier_nll": val, "frames": frames, "fitted": True}


def fit_scale(cov_si, data) -> float:
    """The one s of a baseline s·C + Λ (fitted by inlier NLL)."""
    return fit_scales(cov_si, data, tied=True)["s_t"]


def fit_logit_offset(logits, data) -> float:
    """b minimising the Bernoulli NLL of the per-sample inlier flags under p = sigmoid(z + b)
    (see the module docstring); 0 without samples."""
    z = np.asarray(logits, dtype=np.float64)
    n = data.sample_mask.sum(axis=1).astype(np.float64)
    o = n - data.inlier_mask.sum(axis=1)
    if n.sum() == 0:
        return 0.0

    def grad(b):
        return float(np.sum(n / (1.0 + np.exp(-(z + b))) - o))

    lo, hi = -LOGIT_BOUND, LOGIT_BOUND
    if grad(lo) >= 0:
        return lo
    if grad(hi) <= 0:
        return hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if grad(mid) < 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
