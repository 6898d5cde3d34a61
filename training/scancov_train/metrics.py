"""Covariance metrics of the paper's Table II (DESIGN §4), and the baselines.

For predictions Ŷ and Monte Carlo labels Ȳ (SI, sensor frame), per row, averaged over rows:
- `kl`: KL(N(0, Ŷ_reg) ‖ N(0, Ȳ_reg)); `kl_t`, `kl_r`: the same on the translation and the
  rotation 3×3 blocks. Both sides get the same regulariser diag(λ_t I₃, λ_r I₃) (covariance.py),
  so a singular prediction (a raw Hessian in a degenerate scene) has a finite KL. KL is the same
  in SI and in scaled units (both sides transform alike).
- `mae_xx`, `mae_yy` (m²), `mae_yawyaw` (rad²): mean |Ŷ_ii − Ȳ_ii| for x, y and yaw.
- `nll`: mean over rows of the mean over the row's samples ξ_i of −ln N(ξ_i; 0, Ŷ_reg) (SI units,
  so it depends on the unit choice; compare methods, not datasets).
- `coverage95`: the fraction of all samples inside Ŷ_reg's 95% ellipsoid (ξᵀŶ⁻¹ξ ≤ χ²₆(0.95)).
  A calibrated covariance gives 0.95; much less is overconfident.

Baselines: `constant mean` (the train split's mean label, for every row), `hessian` (the raw
Censi σ̂²H⁻¹ of each row) and `scaled hessian` (s·σ̂²H⁻¹ with one s for all rows,
s = 6M / Σ tr(Ȳ_reg⁻¹ σ̂²H⁻¹) over the train split — the closed-form minimiser of the mean
KL(N(0, s·σ̂²H⁻¹) ‖ N(0, Ȳ_reg)); the table then scores s·σ̂²H⁻¹ regularised like every method).
"""

from __future__ import annotations

import numpy as np
import torch

from .covariance import kl_gaussian, regularize

CHI2_6_95 = 12.591587243743977  # χ²₆ 0.95 quantile
LOG_2PI = float(np.log(2.0 * np.pi))


def _kl(p, q):
    """The training loss's KL (covariance.kl_gaussian), float64, on numpy arrays."""
    return kl_gaussian(torch.as_tensor(p), torch.as_tensor(q)).numpy()


def _symmetric(c):
    return 0.5 * (c + np.swapaxes(c, -1, -2))


def covariance_metrics(pred_si: np.ndarray, data) -> dict:
    """The metrics above for predictions [M, 6, 6] on the rows of `data` (a dataset.Dataset)."""
    pred = regularize(_symmetric(np.asarray(pred_si, dtype=np.float64)))
    label = regularize(data.covariance)
    if len(label) == 0:
        nan = float("nan")
        return {k: nan for k in ("kl", "kl_t", "kl_r", "mae_xx", "mae_yy", "mae_yawyaw", "nll",
                                 "coverage95")} | {"rows": 0}
    kl = _kl(pred, label)
    kl_t = _kl(pred[:, :3, :3], label[:, :3, :3])
    kl_r = _kl(pred[:, 3:, 3:], label[:, 3:, 3:])
    diag = lambda c, i: c[:, i, i]  # noqa: E731
    raw = np.asarray(pred_si, dtype=np.float64)
    nll_rows, inside, total = [], 0, 0
    lp = np.linalg.cholesky(pred)
    logdet = 2.0 * np.log(np.diagonal(lp, axis1=-2, axis2=-1)).sum(-1)
    for m in range(len(label)):
        xi = data.sample_list(m)
        z = np.linalg.solve(lp[m], xi.T)
        maha = (z * z).sum(axis=0)
        nll_rows.append(float(np.mean(0.5 * (maha + logdet[m] + 6 * LOG_2PI))))
        inside += int((maha <= CHI2_6_95).sum())
        total += len(maha)
    return {
        "kl": float(kl.mean()),
        "kl_t": float(kl_t.mean()),
        "kl_r": float(kl_r.mean()),
        "mae_xx": float(np.abs(diag(raw, 0) - diag(data.covariance, 0)).mean()),
        "mae_yy": float(np.abs(diag(raw, 1) - diag(data.covariance, 1)).mean()),
        "mae_yawyaw": float(np.abs(diag(raw, 5) - diag(data.covariance, 5)).mean()),
        "nll": float(np.mean(nll_rows)),
        "coverage95": inside / total if total else float("nan"),
        "rows": int(len(label)),
    }


def hessian_scale(train) -> float:
    """The one factor s of the scaled-Hessian baseline, fitted on the train split (see above)."""
    y = regularize(train.covariance)
    h = _symmetric(train.hessian_covariance)
    tr = np.trace(np.linalg.solve(y, h), axis1=-2, axis2=-1)
    return float(6 * len(y) / tr.sum())


def baselines(train, test) -> dict[str, np.ndarray]:
    """Predictions [M_test, 6, 6] of the three baselines on the test rows."""
    mean = train.covariance.mean(axis=0)
    s = hessian_scale(train)
    return {
        "constant mean": np.broadcast_to(mean, test.covariance.shape).copy(),
        "hessian": test.hessian_covariance.copy(),
        f"scaled hessian (s = {s:.3g})": s * test.hessian_covariance,
    }
