"""Covariance metrics (DESIGN §4 "Evaluation"), per frame, and the baselines.

Every method is scored on Σ = C + Λ, C its raw output in SI (a model's D·L Lᵀ·D as served, a
baseline's s·C), Λ added by covariance.regularize — nothing else is added. A frame is one draw of
the ICP error, so every number is a mean over frames, with the frame count and a 95 % interval.

- `inlier_nll`: per frame, the mean −log N(ξ; 0, Σ) of the frame's inlier samples (DESIGN §4's
  model-free inlier flags, stored in the dataset); mean over the frames that have inliers (SI
  units, so compare methods, not datasets). `inlier_nll_ci`: ± 1.96 standard errors over frames.
- `coverage68/95/99`: per frame, the fraction of its inlier samples with ξᵀΣ⁻¹ξ ≤ the χ²₆ quantile;
  mean over those frames (0.68/0.95/0.99 when calibrated). `coverage95_ci`: the Wilson 95 %
  interval for a proportion of `inlier_frames` draws.
- `mixture_nll`: per frame, the mean −log[(1 − p)·N(ξ; 0, Σ) + p·N(ξ; 0, Σ_out)] of all samples,
  Σ_out = OUTLIER_FACTOR·O + Λ; p is the model's own for a two-part model and the train split's
  outlier rate for everything else (the two-part version of a baseline).
- `brier`: mean over frames with samples of (p − observed outlier fraction)²; `brier_constant`:
  the same for the constant train rate. `reliability`: frames binned by p into deciles, each with
  its count, mean p and mean observed outlier fraction.
- Table II of the paper, for comparability: `kl` = KL(N(0, Σ) ‖ N(0, Ȳ + Λ)) (`kl_t`, `kl_r` on the
  translation / rotation blocks) and `mae_xx`, `mae_yy` (m²), `mae_yawyaw` (rad²) of C's diagonal
  against Ȳ's.

`covariance_metrics` keeps the v1 definitions (pooled over samples, no inlier flags) that the
Rust metrics are checked against.

Baselines (`baselines`), each with one scale s fitted on the **train** split by inlier NLL
(calibrate.fit_scale): the train split's mean label for every frame, s·σ̂²H⁻¹ (post-ICP Censi,
`hessian_covariance`) and the scan-only s·H_self⁻¹ (`self_hessian_covariance`) that a pre-ICP
method must beat; where both splits have `scan_prior_cholesky.npy`, also the scan-only s·P with
P = L_p L_pᵀ, the serving estimate the server computes (and a `--prior scan` model starts from:
its s₀ is this s). `train_baseline_scales` gives the same fits by key (`hessian`,
`self_hessian`, `scan_prior`) for the exported model's `scancov.calibration` `baseline_scales`.

Sim-to-real (`hessian_scale`, issue 15): per dataset, the same one-s fit of s·σ̂²H⁻¹, s·P and
s·H_self⁻¹ on that dataset's own frames, and the per-frame best scale's median and 10th/90th
percentiles (`frame_best_scales`, the same NLL restricted to one frame's inlier samples).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from . import calibrate
from .covariance import FLOOR_SI, kl_gaussian, outlier_covariance, regularize
from .likelihood import clean, frame_mean, mahalanobis, mixture_nll

LOG_2PI = float(np.log(2.0 * np.pi))
LEVELS = (0.68, 0.95, 0.99)


def chi2_6_cdf(x: float) -> float:
    """P(χ²₆ ≤ x) = 1 − e^{−x/2}(1 + x/2 + x²/8)."""
    return 1.0 - math.exp(-x / 2.0) * (1.0 + x / 2.0 + x * x / 8.0)


def chi2_6_quantile(p: float) -> float:
    lo, hi = 0.0, 200.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2_6_cdf(mid) < p else (lo, mid)
    return 0.5 * (lo + hi)


CHI2_6 = {p: chi2_6_quantile(p) for p in LEVELS}
CHI2_6_95 = CHI2_6[0.95]


def wilson(fraction: float, n: int, z: float = 1.959963984540054) -> list[float]:
    """Wilson 95 % interval of a proportion observed over n draws ([nan, nan] for n = 0)."""
    if n == 0 or not math.isfinite(fraction):
        return [float("nan"), float("nan")]
    denom = 1.0 + z * z / n
    centre = (fraction + z * z / (2 * n)) / denom
    half = z * math.sqrt(fraction * (1 - fraction) / n + z * z / (4 * n * n)) / denom
    return [max(0.0, centre - half), min(1.0, centre + half)]


def _kl(p, q):
    """The training loss's KL (covariance.kl_gaussian), float64, on numpy arrays."""
    return kl_gaussian(torch.as_tensor(p), torch.as_tensor(q)).numpy()


def _symmetric(c):
    return 0.5 * (c + np.swapaxes(c, -1, -2))


def reliability(p: np.ndarray, observed: np.ndarray) -> list[dict]:
    """Deciles of p: [{bin: [lo, hi], frames, mean_p, observed}] (empty bins left out)."""
    out = []
    edges = np.linspace(0.0, 1.0, 11)
    which = np.clip(np.floor(p * 10).astype(int), 0, 9)
    for b in range(10):
        keep = which == b
        if keep.any():
            out.append({"bin": [float(edges[b]), float(edges[b + 1])], "frames": int(keep.sum()),
                        "mean_p": float(p[keep].mean()), "observed": float(observed[keep].mean())})
    return out


def frame_metrics(cov_si, data, p=None, constant_p=None, outlier_cov=None) -> dict:
    """The metrics above for raw covariances C [M, 6, 6] (SI) on the rows of `data` (a
    dataset.Dataset). `p` [M]: a two-part model's outlier probabilities (None: use `constant_p`);
    `constant_p`: the train split's outlier rate (default: `data`'s own); `outlier_cov`: Σ_out
    (default: from `data`'s LabelSpec)."""
    m = len(data)
    if constant_p is None:
        constant_p = data.outlier_rate() if m else float("nan")
    if m == 0:
        nan = float("nan")
        return {k: nan for k in ("inlier_nll", "coverage68", "coverage95", "coverage99",
                                 "mixture_nll", "brier", "brier_constant", "kl", "kl_t", "kl_r",
                                 "mae_xx", "mae_yy", "mae_yawyaw")} | {
            "rows": 0, "inlier_frames": 0, "sample_frames": 0, "reliability": []}
    if outlier_cov is None:
        outlier_cov = outlier_covariance(data.label_spec)
    raw = _symmetric(np.asarray(cov_si, dtype=np.float64))
    sigma = regularize(raw)
    label = regularize(data.covariance)
    inl, valid = data.inlier_mask, data.sample_mask
    has_inl, has_any = inl.any(axis=1), valid.any(axis=1)
    with torch.no_grad():
        xi = clean(data.samples, valid)
        maha = mahalanobis(xi, torch.as_tensor(sigma)).numpy()
        logdet = np.linalg.slogdet(sigma)[1]
        nll = 0.5 * (maha + logdet[:, None] + 6 * LOG_2PI)
        inlier_frames = frame_mean(torch.as_tensor(nll), inl).numpy()[has_inl]
        probs = (np.full(m, float(constant_p)) if p is None
                 else np.asarray(p, dtype=np.float64).reshape(m))
        with np.errstate(divide="ignore"):
            logits = np.log(probs) - np.log1p(-probs)
        mix = mixture_nll(xi, valid, torch.as_tensor(sigma), torch.as_tensor(logits),
                          torch.as_tensor(np.asarray(outlier_cov, dtype=np.float64))).numpy()
    out = {"rows": m, "inlier_frames": int(has_inl.sum()), "sample_frames": int(has_any.sum())}
    k = len(inlier_frames)
    out["inlier_nll"] = float(inlier_frames.mean()) if k else float("nan")
    sd = float(inlier_frames.std(ddof=1)) if k > 1 else float("nan")
    out["inlier_nll_ci"] = [out["inlier_nll"] - 1.96 * sd / math.sqrt(k),
                            out["inlier_nll"] + 1.96 * sd / math.sqrt(k)] if k > 1 else [float("nan")] * 2
    for level, q in CHI2_6.items():
        inside = frame_mean(torch.as_tensor((maha <= q).astype(np.float64)), inl).numpy()[has_inl]
        key = f"coverage{round(level * 100)}"
        out[key] = float(inside.mean()) if k else float("nan")
        out[key + "_ci"] = wilson(out[key], k)
    mix = mix[has_any]
    out["mixture_nll"] = float(mix.mean()) if mix.size else float("nan")
    observed = data.outlier_fraction[has_any]
    out["brier"] = float(np.mean((probs[has_any] - observed) ** 2)) if has_any.any() else float("nan")
    out["brier_constant"] = (float(np.mean((constant_p - observed) ** 2)) if has_any.any()
                             else float("nan"))
    out["outlier_rate_constant"] = float(constant_p)
    out["reliability"] = reliability(probs[has_any], observed)
    out["kl"] = float(_kl(sigma, label).mean())
    out["kl_t"] = float(_kl(sigma[:, :3, :3], label[:, :3, :3]).mean())
    out["kl_r"] = float(_kl(sigma[:, 3:, 3:], label[:, 3:, 3:]).mean())
    for key, i in (("mae_xx", 0), ("mae_yy", 1), ("mae_yawyaw", 5)):
        out[key] = float(np.abs(raw[:, i, i] - data.covariance[:, i, i]).mean())
    return out


def covariance_metrics(pred_si: np.ndarray, data) -> dict:
    """The v1 (paper Table II) metrics of predictions [M, 6, 6] (SI, raw: Λ is added here) on the
    rows of `data` (reads only `covariance` and `sample_list`), pooled over *samples*: `kl`,
    `kl_t`, `kl_r`, `mae_xx`, `mae_yy`, `mae_yawyaw` as in frame_metrics, `nll` the mean over rows
    of the mean −log N(ξ; 0, Σ) of all the row's samples, `coverage95` the fraction of all samples
    inside the 95 % ellipsoid. The Rust metrics (`tests/fixtures/eval_covariance.py`) match these;
    the evaluation reports frame_metrics."""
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


BASELINES = ("constant mean", "scaled hessian", "scaled self-hessian")
#: The optional baseline, present where both splits have scan_prior_cholesky.npy.
PRIOR_BASELINE = "scaled scan prior"


def fit_prior_scale(train) -> float:
    """s₀: the one s of s·P + Λ (P = L_p L_pᵀ from scan_prior_cholesky.npy) minimising the mean
    per-frame inlier NLL on `train` (calibrate.fit_scale, as every baseline)."""
    return calibrate.fit_scale(train.scan_prior_covariance, train)


def baselines(train, test) -> dict[str, dict]:
    """{name: {"covariance": raw C [M_test, 6, 6] (scale applied), "scale": s}} of the baselines,
    each s fitted on `train` by inlier NLL (the scan prior's only where both have the file)."""
    mean = train.covariance.mean(axis=0)
    out = {}
    cases = [
        ("constant mean", np.broadcast_to(mean, train.covariance.shape),
         np.broadcast_to(mean, test.covariance.shape)),
        ("scaled hessian", train.hessian_covariance, test.hessian_covariance),
        ("scaled self-hessian", train.self_hessian_covariance, test.self_hessian_covariance),
    ]
    if train.has_scan_prior and test.has_scan_prior:
        cases.append((PRIOR_BASELINE, train.scan_prior_covariance, test.scan_prior_covariance))
    for name, tr, te in cases:
        s = calibrate.fit_scale(tr, train)
        out[name] = {"covariance": s * np.array(te, dtype=np.float64), "scale": s}
    return out


#: The keys of `scancov.calibration`'s `baseline_scales` (export.calibration_record) → the
#: baselines' names here: s_H of s·σ̂²H⁻¹, s of s·H_self⁻¹ and s₀ of s·P (`--prior scan` only).
BASELINE_SCALE_KEYS = {"hessian": "scaled hessian", "self_hessian": "scaled self-hessian",
                       "scan_prior": PRIOR_BASELINE}


def train_baseline_scales(train, prior: bool = False) -> tuple[dict, dict]:
    """({key: s}, {key: why omitted}) for the keys of BASELINE_SCALE_KEYS (`scan_prior` only with
    `prior`): each s exactly the scale `baselines` gives that baseline when `train` is the train
    split — calibrate.fit_scales(C, train, tied=True), i.e. calibrate.fit_scale, the one s of
    s·C + Λ (Λ = FLOOR_SI) minimising the mean per-frame inlier NLL. A fit that fails (no inlier
    sample, no finite NLL at any scale, or a scale that is not finite and positive) is left out of
    the scales and named, with the reason, in the second dict."""
    shapes = {"hessian": lambda: train.hessian_covariance,
              "self_hessian": lambda: train.self_hessian_covariance}
    if prior:
        shapes["scan_prior"] = lambda: train.scan_prior_covariance
    scales, omitted = {}, {}
    for key, cov in shapes.items():
        fit = calibrate.fit_scales(cov(), train, tied=True)
        s = float(fit["s_t"])
        if not fit["fitted"]:
            omitted[key] = "no inlier sample in the train split"
        elif not math.isfinite(fit["inlier_nll"]):
            omitted[key] = "the train inlier NLL is not finite at any scale"
        elif not (math.isfinite(s) and s > 0):
            omitted[key] = f"the fitted scale {s!r} is not finite and positive"
        else:
            scales[key] = s
    return scales, omitted


# ------------------------------------------------------------------ sim-to-real: Hessian scale

#: Frames with fewer inlier samples than this get no per-frame best scale (counted as skipped).
MIN_FRAME_INLIERS = 2
#: The covariance shapes whose scale `hessian_scale` measures (metrics.baselines' names): the
#: post-ICP Censi σ̂²H⁻¹, the scan prior P (where the dataset has the file) and H_self⁻¹.
SCALE_SHAPES = ("scaled hessian", PRIOR_BASELINE, "scaled self-hessian")


def frame_best_scales(cov_si, data, min_inliers: int = MIN_FRAME_INLIERS) -> np.ndarray:
    """Per frame, the s minimising that frame's inlier NLL under Σ = s·C + Λ (the baselines' NLL
    and floor, restricted to the frame's inlier samples) → [M], NaN for a frame with fewer than
    `min_inliers` inlier samples.

    Vectorised over frames: with W = Λ^{-1/2} and W C W = U diag(a) Uᵀ, Σ = W⁻¹U diag(s·a + 1)UᵀW⁻¹,
    so the frame's mean −log N(ξ; 0, Σ) is ½ Σ_k [q_k / (s·a_k + 1) + ln(s·a_k + 1)] + const,
    q_k the mean over the inlier samples of (Uᵀ W ξ)_k². That is minimised in log10 s by the
    same deterministic search as calibrate.fit_scale (grid of step COARSE_STEP over LOG_RANGE,
    then LEVELS refinements), run for every frame at once."""
    m = len(data)
    out = np.full(m, np.nan)
    if m == 0:
        return out
    inl = data.inlier_mask
    counts = inl.sum(axis=1)
    keep = np.flatnonzero(counts >= min_inliers)
    if keep.size == 0:
        return out
    w = 1.0 / np.sqrt(FLOOR_SI)
    c = _symmetric(np.asarray(cov_si, dtype=np.float64)[keep]) * w[:, None] * w[None, :]
    a, u = np.linalg.eigh(c)
    a = np.clip(a, 0.0, None)  # C is PSD; rounding must not make s·a + 1 vanish
    xi = np.where(inl[keep, :, None], np.nan_to_num(data.samples[keep]), 0.0) * w
    z = np.einsum("mki,msk->msi", u, xi)
    q = (z * z).sum(axis=1) / counts[keep, None]

    def objective(log_s):  # log_s [K, G] → [K, G]
        t = (10.0 ** log_s)[..., None] * a[:, None, :] + 1.0
        return (q[:, None, :] / t + np.log(t)).sum(-1)

    lo, hi = calibrate.LOG_RANGE
    axis = np.arange(lo, hi + calibrate.COARSE_STEP / 2, calibrate.COARSE_STEP)
    grid = np.broadcast_to(axis, (keep.size, axis.size))
    vals = objective(grid)
    pick = np.argmin(vals, axis=1)
    rows = np.arange(keep.size)
    best, best_val = grid[rows, pick], vals[rows, pick]
    step = calibrate.COARSE_STEP
    for _ in range(calibrate.LEVELS):
        step /= 4.0
        local = np.clip(best[:, None] + step * np.arange(-4, 5)[None, :], lo, hi)
        v = objective(local)
        pick = np.argmin(v, axis=1)
        better = v[rows, pick] < best_val
        best = np.where(better, local[rows, pick], best)
        best_val = np.where(better, v[rows, pick], best_val)
    out[keep] = 10.0 ** best
    return out


def scale_summary(cov_si, data) -> dict:
    """The one s of s·C + Λ minimising `data`'s mean per-frame inlier NLL (calibrate.fit_scale, as
    every baseline; NaN without inlier samples) and the distribution over frames of the per-frame
    best scale (frame_best_scales): median, 10th and 90th percentiles, how many frames were fitted
    and how many of those ended at the search bound (10^LOG_RANGE)."""
    fit = calibrate.fit_scales(cov_si, data, tied=True)
    per = frame_best_scales(cov_si, data)
    per = per[np.isfinite(per)]
    nan = float("nan")
    p10, median, p90 = (np.percentile(per, [10, 50, 90]) if per.size else (nan, nan, nan))
    lo, hi = (10.0 ** b for b in calibrate.LOG_RANGE)
    return {"s": float(fit["s_t"]) if fit["fitted"] else nan, "median": float(median),
            "p10": float(p10), "p90": float(p90), "frames_fitted": int(per.size),
            "at_bound": int(np.sum((per <= lo * (1 + 1e-9)) | (per >= hi * (1 - 1e-9))))}


def hessian_scale(data) -> dict:
    """The sim-to-real measurement of one dataset (issue 15): the fitted scale of each covariance
    shape of SCALE_SHAPES (the scan prior's only where `data` has scan_prior_cholesky.npy), as
    scale_summary, with the frame counts: `frames` (rows), `inlier_frames` (with ≥ 1 inlier
    sample: what the one-s fit averages over) and `skipped_frames` (< MIN_FRAME_INLIERS inlier
    samples: no per-frame scale)."""
    counts = data.inlier_mask.sum(axis=1) if len(data) else np.zeros(0, dtype=int)
    shapes = {"scaled hessian": lambda: data.hessian_covariance,
              PRIOR_BASELINE: lambda: data.scan_prior_covariance,
              "scaled self-hessian": lambda: data.self_hessian_covariance}
    estimates = {name: scale_summary(shapes[name](), data) for name in SCALE_SHAPES
                 if name != PRIOR_BASELINE or data.has_scan_prior}
    return {"frames": int(len(data)), "inlier_frames": int((counts > 0).sum()),
            "skipped_frames": int((counts < MIN_FRAME_INLIERS).sum()), "estimates": estimates}
