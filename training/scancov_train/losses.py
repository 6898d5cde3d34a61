"""The training losses (`--loss`, DESIGN §4), per frame, in scaled units (m, deg), float64.

- `mixture` (default): the two-part model's NLL of all a frame's samples,
  −mean_i log[(1 − p)·N(ξ_i; 0, Σ) + p·N(ξ_i; 0, Σ_out)], Σ = L Lᵀ + Λ, p = sigmoid(logit),
  Σ_out = OUTLIER_FACTOR·O + Λ (covariance.outlier_covariance).
- `gaussian`: −mean_i log N(ξ_i; 0, Σ) of all samples — n·KL(N(0, Y′) ‖ N(0, Σ)) + const, the
  forward KL (Y′ = (n−1)/n·Y).
- `paper`: α·KL(N(0, Ŷ) ‖ N(0, Ȳ_reg)) + β·Σ Huber (covariance.loss_terms), the reverse KL.

A frame without samples has a NaN mixture/gaussian loss and is left out of the batch mean.
"""

from __future__ import annotations

import torch

from .covariance import sigma_from_cholesky
from .likelihood import gaussian_nll, mixture_nll

LOSSES = ("mixture", "gaussian", "paper")
#: The losses whose model has the second output `outlier_probability`.
TWO_PART = ("mixture",)


def gaussian_loss(chol_scaled, xi_scaled, mask):
    """Per-frame Gaussian NLL [B] of the masked samples under Σ = L Lᵀ + Λ (scaled units)."""
    return gaussian_nll(xi_scaled, mask, sigma_from_cholesky(chol_scaled, scaled=True))


def mixture_loss(chol_scaled, logit, xi_scaled, mask, sigma_out_scaled):
    """Per-frame two-part NLL [B] of the masked samples (scaled units)."""
    sigma = sigma_from_cholesky(chol_scaled, scaled=True)
    return mixture_nll(xi_scaled, mask, sigma, logit, sigma_out_scaled)


def batch_mean(per_frame, mask):
    """Mean over the frames that have samples (mask [B, S]); a 0-d tensor, None when none has.
    A non-finite loss of a frame with samples stays in (and shows)."""
    keep = torch.as_tensor(mask, dtype=torch.bool, device=per_frame.device).any(-1)
    if not bool(keep.any()):
        return None
    return per_frame[keep].mean()
