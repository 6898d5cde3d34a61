"""Likelihoods of the Monte Carlo samples under a predicted Σ (DESIGN §4 "Loss — decided after
measuring v1"), in float64 torch, shared by the losses, the calibration and the metrics.

A frame's samples ξ_i come NaN-padded ([B, S, 6]) with a mask [B, S] of the valid ones (and, for
inlier quantities, of the inlier ones). Every per-frame quantity is the mean over that frame's
masked samples; a frame is one draw of the ICP error, so frames — not samples — are averaged.

- Gaussian: log N(ξ; 0, Σ) = −½ (ξᵀΣ⁻¹ξ + ln det Σ + 6 ln 2π).
- Two-part model: log[(1 − p)·N(ξ; 0, Σ) + p·N(ξ; 0, Σ_out)], by log-sum-exp with
  ln p = logsigmoid(logit), ln(1 − p) = logsigmoid(−logit), so neither p → 0 nor p → 1 overflows.
- Two-part model with observed labels (the complete-data likelihood): with f the sample's
  model-free inlier flag, f·[ln(1 − p) + log N(ξ; 0, Σ)] + (1 − f)·[ln p + log N(ξ; 0, Σ_out)].

Σ here is always the full Σ = D·L Lᵀ·D + Λ (covariance.sigma_from_cholesky / regularize); these
functions add nothing to it.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch.nn import functional as F

LOG_2PI = math.log(2.0 * math.pi)


def _t(x):
    return x.double() if torch.is_tensor(x) else torch.as_tensor(np.asarray(x), dtype=torch.float64)


def clean(xi, mask):
    """ξ with every masked-out entry (NaN padding) replaced by 0, float64 [B, S, 6]."""
    xi, mask = _t(xi), torch.as_tensor(mask, dtype=torch.bool, device=_t(xi).device)
    return torch.where(mask.unsqueeze(-1), xi, torch.zeros((), dtype=xi.dtype, device=xi.device))


def mahalanobis(xi, sigma):
    """ξᵀ Σ⁻¹ ξ per sample: xi [B, S, 6] (finite), sigma [B, 6, 6] → [B, S], float64."""
    chol = torch.linalg.cholesky(_t(sigma))
    z = torch.linalg.solve_triangular(chol, _t(xi).transpose(-1, -2), upper=False)
    return (z * z).sum(dim=-2)


def gaussian_logpdf(xi, sigma):
    """log N(ξ; 0, Σ) per sample: xi [B, S, 6] (finite), sigma [B, 6, 6] → [B, S], float64."""
    sigma = _t(sigma)
    chol = torch.linalg.cholesky(sigma)
    z = torch.linalg.solve_triangular(chol, _t(xi).transpose(-1, -2), upper=False)
    maha = (z * z).sum(dim=-2)
    logdet = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    return -0.5 * (maha + logdet.unsqueeze(-1) + 6 * LOG_2PI)


def mixture_logpdf(xi, sigma, logit, sigma_out):
    """log[(1 − p) N(ξ; 0, Σ) + p N(ξ; 0, Σ_out)], p = sigmoid(logit) per frame: xi [B, S, 6],
    sigma [B, 6, 6], logit [B], sigma_out [6, 6] (or [B, 6, 6]) → [B, S], float64."""
    xi, logit = _t(xi), _t(logit)
    sigma_out = _t(sigma_out).expand(xi.shape[0], 6, 6)
    inlier = gaussian_logpdf(xi, sigma) + F.logsigmoid(-logit).unsqueeze(-1)
    outlier = gaussian_logpdf(xi, sigma_out) + F.logsigmoid(logit).unsqueeze(-1)
    return torch.logaddexp(inlier, outlier)


def labelled_mixture_logpdf(xi, inlier, sigma, logit, sigma_out):
    """The complete-data log-likelihood per sample of the two-part model, the component observed:
    f·[ln(1 − p) + log N(ξ; 0, Σ)] + (1 − f)·[ln p + log N(ξ; 0, Σ_out)], f = `inlier` [B, S]
    (bool), p = sigmoid(logit) per frame: xi [B, S, 6] (finite), sigma [B, 6, 6], logit [B],
    sigma_out [6, 6] (or [B, 6, 6]) → [B, S], float64. Only the observed component's density is
    used (`torch.where`), so an outlier sample metres away gives Σ no gradient."""
    xi, logit = _t(xi), _t(logit)
    inlier = torch.as_tensor(inlier, dtype=torch.bool, device=xi.device)
    sigma_out = _t(sigma_out).expand(xi.shape[0], 6, 6)
    zero = torch.zeros((), dtype=xi.dtype, device=xi.device)
    # Each density only sees the samples of its own component (the other's set to 0), so no
    # far-away value enters a Mahalanobis term whose gradient would then be masked by `where`.
    lp_in = gaussian_logpdf(torch.where(inlier.unsqueeze(-1), xi, zero), sigma)
    lp_out = gaussian_logpdf(torch.where(inlier.unsqueeze(-1), zero, xi), sigma_out)
    inl = lp_in + F.logsigmoid(-logit).unsqueeze(-1)
    out = lp_out + F.logsigmoid(logit).unsqueeze(-1)
    return torch.where(inlier, inl, out)


def frame_mean(values, mask):
    """Mean of values [B, S] over each frame's masked samples → [B]; NaN for a frame without any."""
    mask = torch.as_tensor(mask, dtype=torch.bool, device=values.device)
    total = torch.where(mask, values, torch.zeros((), dtype=values.dtype, device=values.device)).sum(-1)
    count = mask.sum(-1)
    nan = torch.full_like(total, float("nan"))
    return torch.where(count > 0, total / count.clamp(min=1), nan)


def gaussian_nll(xi, mask, sigma):
    """Per-frame mean −log N(ξ; 0, Σ) over the masked samples → [B] (NaN where none)."""
    return frame_mean(-gaussian_logpdf(clean(xi, mask), sigma), mask)


def mixture_nll(xi, mask, sigma, logit, sigma_out):
    """Per-frame mean −log[(1 − p) N(ξ; 0, Σ) + p N(ξ; 0, Σ_out)] over the masked samples → [B]."""
    return frame_mean(-mixture_logpdf(clean(xi, mask), sigma, logit, sigma_out), mask)


def labelled_mixture_nll(xi, mask, inlier, sigma, logit, sigma_out, inlier_weighting="sample"):
    """Per-frame negated complete-data log-likelihood of the two-part model over the masked
    samples → [B] (NaN where a frame has none); `inlier` [B, S] the samples' inlier flags.

    `inlier_weighting`:
    - "sample": the plain per-frame mean over all the frame's samples,
      −mean_i {f_i·[ln(1 − p) + ln N(ξ_i; 0, Σ)] + (1 − f_i)·[ln p + ln N(ξ_i; 0, Σ_out)]}.
    - "frame": the Σ part averaged over the frame's inlier samples (the evaluation's per-frame
      inlier NLL, so every frame with inliers weighs on Σ alike, however many outliers it has),
      plus the Bernoulli NLL of the flags and the outlier samples' Σ_out term per sample as
      above: −mean_{i∈inl} ln N(ξ_i; 0, Σ) − mean_i [f_i ln(1 − p) + (1 − f_i)(ln p +
      ln N(ξ_i; 0, Σ_out))]."""
    mask = torch.as_tensor(mask, dtype=torch.bool)
    inlier = torch.as_tensor(inlier, dtype=torch.bool) & mask
    xi = clean(xi, mask)
    if inlier_weighting == "sample":
        return frame_mean(-labelled_mixture_logpdf(xi, inlier, sigma, logit, sigma_out), mask)
    if inlier_weighting != "frame":
        raise ValueError(f"inlier_weighting {inlier_weighting!r}: one of sample, frame")
    logit = _t(logit)
    gauss = frame_mean(-gaussian_logpdf(torch.where(inlier.unsqueeze(-1), xi, torch.zeros((), dtype=xi.dtype)),
                                        sigma), inlier)
    sigma_out = _t(sigma_out).expand(xi.shape[0], 6, 6)
    rest = torch.where(inlier, F.logsigmoid(-logit).unsqueeze(-1),
                       F.logsigmoid(logit).unsqueeze(-1) + gaussian_logpdf(
                           torch.where(inlier.unsqueeze(-1), torch.zeros((), dtype=xi.dtype), xi), sigma_out))
    return torch.nan_to_num(gauss, nan=0.0) + frame_mean(-rest, mask)


def logit(p):
    """ln(p / (1 − p)) (numpy or float)."""
    p = np.asarray(p, dtype=np.float64)
    return np.log(p) - np.log1p(-p)
