"""The training losses (`--loss`, DESIGN §4), per frame, in scaled units (m, deg), float64.

- `mixture` (default): the two-part model's complete-data NLL, the component of each sample
  observed — its model-free inlier flag f_i (DESIGN §4, `inliers.npy`):
  −mean_i {f_i·[ln(1 − p) + ln N(ξ_i; 0, Σ)] + (1 − f_i)·[ln p + ln N(ξ_i; 0, Σ_out)]},
  Σ = L Lᵀ + Λ, p = sigmoid(logit), Σ_out = OUTLIER_FACTOR·O + Λ (covariance.outlier_covariance).
  With `inlier_weighting="frame"` the Σ term is the mean over the frame's *inlier* samples (the
  evaluation's per-frame inlier NLL) instead of being weighted by the frame's inlier fraction.
- `mixture-latent`: the same two-part model with the component latent (marginalised),
  −mean_i log[(1 − p)·N(ξ_i; 0, Σ) + p·N(ξ_i; 0, Σ_out)] — DESIGN §4's literal "mixture NLL of the
  samples", kept for comparison.
- `gaussian`: −mean_i log N(ξ_i; 0, Σ) of all samples — n·KL(N(0, Y′) ‖ N(0, Σ)) + const, the
  forward KL (Y′ = (n−1)/n·Y).
- `paper`: α·KL(N(0, Ŷ) ‖ N(0, Ȳ_reg)) + β·Σ Huber (covariance.loss_terms), the reverse KL.

A frame without samples has a NaN mixture/gaussian loss and is left out of the batch mean.
"""

from __future__ import annotations

import torch

from .covariance import sigma_from_cholesky
from .likelihood import gaussian_nll, labelled_mixture_nll, mixture_nll

LOSSES = ("mixture", "mixture-latent", "gaussian", "paper")
#: The losses whose model has the second output `outlier_probability`.
TWO_PART = ("mixture", "mixture-latent")
#: How the labelled mixture weighs a frame's Σ term (likelihood.labelled_mixture_nll).
INLIER_WEIGHTINGS = ("sample", "frame")


def gaussian_loss(chol_scaled, xi_scaled, mask):
    """Per-frame Gaussian NLL [B] of the masked samples under Σ = L Lᵀ + Λ (scaled units)."""
    return gaussian_nll(xi_scaled, mask, sigma_from_cholesky(chol_scaled, scaled=True))


def labelled_mixture_loss(chol_scaled, logit, xi_scaled, mask, inlier, sigma_out_scaled,
                          inlier_weighting="sample"):
    """Per-frame complete-data two-part NLL [B] of the masked samples, their components given by
    the inlier flags `inlier` [B, S] (scaled units) — `--loss mixture`.

    This departs from the wording of DESIGN §4 ("trained by the mixture NLL of the samples", i.e.
    the component latent, now `mixture-latent`), on measurement: on out/trial (PointNet, 40
    epochs) the latent mixture traded Σ against p — it shrank Σ onto the tight cluster of the
    converged runs and raised p so that the broad Σ_out explained the inlier samples that are
    spread out (slides along a tunnel's axis, partial convergence dm off): val inlier NLL 277 at
    epoch 1 → 1e6–1e7, Brier 0.085 → 0.32, while the mixture NLL improved only 224 → 215. The
    model is still the two-part model and this is still its likelihood, but with the component
    labels observed: DESIGN §4 defines the inliers by the model-free rule (spread along a
    degenerate axis is never an outlier), so Σ must cover the inlier spread and p must match the
    observed outlier fraction — what the evaluation and the calibration measure."""
    sigma = sigma_from_cholesky(chol_scaled, scaled=True)
    return labelled_mixture_nll(xi_scaled, mask, inlier, sigma, logit, sigma_out_scaled,
                                inlier_weighting)


def mixture_loss(chol_scaled, logit, xi_scaled, mask, sigma_out_scaled):
    """Per-frame two-part NLL [B] of the masked samples, the component latent (scaled units) —
    `--loss mixture-latent`."""
    sigma = sigma_from_cholesky(chol_scaled, scaled=True)
    return mixture_nll(xi_scaled, mask, sigma, logit, sigma_out_scaled)


def batch_mean(per_frame, mask):
    """Mean over the frames that have samples (mask [B, S]); a 0-d tensor, None when none has.
    A non-finite loss of a frame with samples stays in (and shows)."""
    keep = torch.as_tensor(mask, dtype=torch.bool, device=per_frame.device).any(-1)
    if not bool(keep.any()):
        return None
    return per_frame[keep].mean()
