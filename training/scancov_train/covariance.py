"""Covariance arithmetic of the training recipe (DESIGN §3–§4), in one place.

Conventions: ξ = [ρ; φ] (translation first), right (body-frame) perturbations, sensor frame.
Arrays are SI (m², m·rad, rad²) everywhere outside the loss. The loss works in **scaled units**:
translation in metres, rotation in degrees, so that σ²_x ≈ 0.06 m² and σ²_yaw ≈ 0.1 deg² weigh
alike (in SI, Huber would ignore rotation). Y_scaled = S Y_SI S with S = diag(1, 1, 1, d, d, d),
d = 180/π; the lower Cholesky factor scales the same way, L_SI = S⁻¹ L_scaled.

**One Σ everywhere (DESIGN §4).** Λ = diag(λ_t I₃, λ_r I₃) with λ_t = 1e-6 m² and λ_r = 1e-8 rad²
(≈ 3.3e-5 deg²) is the floor of every covariance: a model's Σ = D·L Lᵀ·D + Λ, a baseline's
Σ = s·C + Λ, the outlier component's Σ_out + Λ and the paper-loss label Ȳ_reg = Ȳ + Λ. `regularize`
is the one function that adds it (in float64; SI or scaled units), `sigma_from_cholesky` forms a
model's Σ with it; every loss, the calibration and every metric go through them. The exported model
declares Λ in `scancov.floor` and the server adds the same. The same definition as the Rust metrics.
"""

from __future__ import annotations

import math

import numpy as np
import torch

DEG_PER_RAD = 180.0 / math.pi
#: Per-axis factors from SI to scaled units (translation m, rotation deg).
SCALE = np.array([1.0, 1.0, 1.0, DEG_PER_RAD, DEG_PER_RAD, DEG_PER_RAD])
LAMBDA_T = 1e-6  # m²
LAMBDA_R = 1e-8  # rad²
#: Loss weights of the paper (§III-C).
ALPHA = 0.01
BETA = 1.0
#: Huber threshold on an entry of Ŷ − Ȳ in scaled units (m², m·deg, deg²). 1.0 keeps the loss
#: quadratic for nearly every label (σ² ≲ 1) and linear for the few degenerate ones (tunnels),
#: whose entries reach 10–100 and would otherwise dominate every batch.
HUBER_DELTA = 1.0
#: Added to L Lᵀ in training (scaled units) so Ŷ stays invertible in float32.
TRAIN_EPSILON = 1e-9
#: Index pairs (i, j) with i ≤ j: the 21 entries of the upper triangle, diagonal included.
UPPER = np.triu_indices(6)
LOWER = np.tril_indices(6)


def _scale(like):
    if torch.is_tensor(like):
        return torch.as_tensor(SCALE, dtype=like.dtype, device=like.device)
    return SCALE


def to_scaled(cov_si):
    """SI → scaled units: Y_ij · s_i s_j (numpy or torch, any leading batch shape)."""
    s = _scale(like=cov_si)
    return cov_si * s[:, None] * s[None, :]


def to_si(cov_scaled):
    """Scaled units → SI."""
    s = _scale(like=cov_scaled)
    return cov_scaled / (s[:, None] * s[None, :])


#: Λ's diagonal in SI (m², m², m², rad², rad², rad²): `scancov.floor` of every exported model.
FLOOR_SI = np.array([LAMBDA_T] * 3 + [LAMBDA_R] * 3)
#: Σ_out = OUTLIER_FACTOR · O (+ Λ), O = diag(LabelSpec σ²): the fixed broad covariance of the
#: outlier component of the two-part model (wrong-minimum ICP runs), DESIGN §4. Four times the
#: start spread (twice its σ): a run that ended in another basin lies anywhere the start error could
#: take it, and somewhat beyond.
OUTLIER_FACTOR = 4.0


def floor_diagonal(scaled: bool = False) -> np.ndarray:
    """Λ's diagonal: SI, or in scaled units (λ_r · (180/π)² for the rotation axes)."""
    return FLOOR_SI * SCALE * SCALE if scaled else FLOOR_SI.copy()


def regularize(cov, scaled: bool = False):
    """cov + Λ (numpy or torch, any leading batch shape), in float64; SI in and out, or scaled
    units in and out with `scaled=True`. The one place Λ is added (see the module docstring)."""
    lam = floor_diagonal(scaled)
    if torch.is_tensor(cov):
        cov = cov.double()
        lam = torch.as_tensor(lam, dtype=cov.dtype, device=cov.device)
        return cov + torch.diag_embed(lam.expand(cov.shape[:-1]))
    return np.asarray(cov, dtype=np.float64) + np.diag(lam)


def sigma_from_cholesky(chol, scaled: bool = False):
    """A model's Σ = L Lᵀ + Λ in float64 (torch or numpy, batched), L = D·L_net already calibrated
    where it applies; `scaled`: L and Σ in scaled units, else SI (as the server forms it)."""
    if torch.is_tensor(chol):
        chol = chol.double()
        return regularize(chol @ chol.transpose(-1, -2), scaled)
    chol = np.asarray(chol, dtype=np.float64)
    return regularize(chol @ np.swapaxes(chol, -1, -2), scaled)


def start_covariance(label_spec: dict) -> np.ndarray:
    """O = diag(σ²) of the LabelSpec's initial-guess perturbation (SI, DESIGN §3)."""
    sigma = np.asarray(label_spec["sigma"], dtype=np.float64)
    if sigma.shape != (6,) or not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
        raise ValueError(f"label spec sigma {label_spec.get('sigma')!r}: want 6 finite numbers ≥ 0")
    return np.diag(sigma * sigma)


def outlier_covariance(label_spec: dict, scaled: bool = False) -> np.ndarray:
    """Σ_out = OUTLIER_FACTOR · O + Λ (SI, or scaled units): the outlier component as used by the
    mixture loss and metrics, and recorded (36 numbers, SI) in `scancov.calibration`."""
    o = OUTLIER_FACTOR * start_covariance(label_spec)
    return regularize(to_scaled(o), scaled=True) if scaled else regularize(o)


def kl_gaussian(p, q):
    """KL(N(0, P) ‖ N(0, Q)) = ½ [tr(Q⁻¹P) − d + ln det Q − ln det P], batched over the leading
    dimensions (torch). P and Q must be SPD; uses Cholesky factors for the solve and the logdets."""
    d = p.shape[-1]
    lq = torch.linalg.cholesky(q)
    lp = torch.linalg.cholesky(p)
    # tr(Q⁻¹P) = ‖Lq⁻¹ Lp‖²_F
    m = torch.linalg.solve_triangular(lq, lp, upper=False)
    trace = (m * m).sum(dim=(-2, -1))
    logdet_q = 2.0 * torch.log(torch.diagonal(lq, dim1=-2, dim2=-1)).sum(-1)
    logdet_p = 2.0 * torch.log(torch.diagonal(lp, dim1=-2, dim2=-1)).sum(-1)
    return 0.5 * (trace - d + logdet_q - logdet_p)


def huber_upper(pred, target, delta=HUBER_DELTA):
    """Σ over the 21 upper-triangle entries (i ≤ j) of Huber_δ(Ŷ − Ȳ), per batch row."""
    i, j = UPPER
    r = (pred - target)[..., i, j]
    a = r.abs()
    h = torch.where(a <= delta, 0.5 * r * r, delta * (a - 0.5 * delta))
    return h.sum(-1)


def covariance_from_cholesky(chol, epsilon=TRAIN_EPSILON):
    """Ŷ = L Lᵀ + εI (torch, batched)."""
    eye = torch.eye(chol.shape[-1], dtype=chol.dtype, device=chol.device)
    return chol @ chol.transpose(-1, -2) + epsilon * eye


def loss_terms(chol_scaled, label_scaled, label_reg_scaled, alpha=ALPHA, beta=BETA):
    """(loss, kl, huber) per batch row, all in scaled units: α·KL(N(0,Ŷ) ‖ N(0,Ȳ_reg)) +
    β·Σ Huber(upper triangle of Ŷ − Ȳ). KL is evaluated in float64 (the labels span 10 orders of
    magnitude; float32 Cholesky of Ȳ_reg loses its smallest directions)."""
    pred = covariance_from_cholesky(chol_scaled)
    kl = kl_gaussian(pred.double(), label_reg_scaled.double()).to(pred.dtype)
    hub = huber_upper(pred, label_scaled)
    return alpha * kl + beta * hub, kl, hub


def yaw_adjoint(yaw):
    """Ad = blockdiag(R_z, R_z) for rotations about the sensor's z axis by `yaw` (rad), numpy
    [..., 6, 6]: rotating a scan's points by R_z maps its registration error ξ to Ad ξ."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    ad = np.zeros(yaw.shape + (6, 6))
    for o in (0, 3):
        ad[..., o, o] = c
        ad[..., o, o + 1] = -s
        ad[..., o + 1, o] = s
        ad[..., o + 1, o + 1] = c
        ad[..., o + 2, o + 2] = 1.0
    return ad


def rotate_covariance(cov, ad):
    """Ad Y Adᵀ (numpy, batched)."""
    return ad @ cov @ np.swapaxes(ad, -1, -2)


def log_euclidean_mean(covs: np.ndarray) -> np.ndarray:
    """exp(mean(log Y_k)) of SPD matrices (numpy [M, 6, 6]): the geometric mean, which sits in the
    middle of labels that span orders of magnitude (the arithmetic mean is the largest ones')."""
    w, v = np.linalg.eigh(covs)
    logs = (v * np.log(w)[..., None, :]) @ np.swapaxes(v, -1, -2)
    w, v = np.linalg.eigh(logs.mean(axis=0))
    return (v * np.exp(w)) @ v.T


def kl_agreement_cases(count: int = 8, seed: int = 7) -> list[dict]:
    """Deterministic (prediction, label, KL(N(0,P) ‖ N(0,Ȳ_reg))) triples in SI, from this
    module's definitions, for `tests/fixtures/kl_agreement.json`: the Rust metrics
    (`geometry::covariance`) must give the same numbers. Labels include rank-deficient ones (a
    tunnel-like label with one large direction), where the regulariser decides the value."""
    rng = np.random.default_rng(seed)
    cases = []
    for k in range(count):
        q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        p = q @ np.diag(10.0 ** rng.uniform(-7, 0, size=6)) @ q.T
        if k % 2:
            axis = rng.normal(size=6)
            label = np.outer(axis, axis) * 10.0 ** rng.uniform(-3, 1)
        else:
            q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
            label = q @ np.diag(10.0 ** rng.uniform(-9, -1, size=6)) @ q.T
        if k % 4 == 0:  # a prediction near the label: KL of order one
            p = regularize(label) * 10.0 ** rng.uniform(-0.5, 0.5)
        p, label = 0.5 * (p + p.T), 0.5 * (label + label.T)
        kl = kl_gaussian(torch.as_tensor(p), regularize(torch.as_tensor(label))).item()
        cases.append({"prediction": p.tolist(), "label": label.tolist(), "kl": kl})
    return cases
