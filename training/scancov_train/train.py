"""The training loop (paper §III-C with DESIGN §4's units, floor, losses and calibration).

Per epoch: len(train) rows drawn with replacement ∝ (max |Ȳ_ij|, scaled)^weight_power (the default
power is 1 — the paper's — for `--loss paper` and 0, uniform, for the likelihood losses, whose
per-frame NLL needs no re-weighting), each rotated by a uniform random yaw about the sensor origin
with its label and samples transformed by blockdiag(R_z, R_z); Adam with a cosine learning-rate
schedule (batch size, lr and gradient clip by loss: TrainConfig.resolved); then the validation
metrics (metrics.py). The kept epoch (`best.pt`) is the one with the
lowest val **inlier NLL** for `mixture`/`gaussian`, the lowest val KL for `paper`. Every epoch
writes `checkpoint.pt`; `--resume` continues from it; all randomness is derived from (seed, epoch),
so a resumed run equals an uninterrupted one.

Head start (DESIGN §4): `mixture`/`gaussian` begin at Σ₀ = O = diag(LabelSpec σ²) and p₀ = 0.05 (a
tight start would give a tunnel's spread samples no inlier responsibility and let p → 1); `paper`
at the train labels' geometric mean, as before.

`--prior scan` (models.ScanPrior): the net also takes the scan-only prior L_p
(`scan_prior_cholesky.npy`; an export without it is refused). Before training, s₀ is fitted on the
train split (metrics.fit_prior_scale: the scale of s·P + Λ by inlier NLL, like the baselines) and
the log-diagonal features' mean and std are taken over the train rows; the head starts at T = I,
i.e. at Σ = s₀·P + Λ. Augmentation rotates the prior with the scan: the Cholesky factor of A P Aᵀ
is recomputed in float64 (dataset.rotate_prior_cholesky).

After training the best weights are calibrated on val (calibrate.py: D = blockdiag(√s_t I₃,
√s_r I₃) by inlier NLL and, two-part, the logit offset by Bernoulli NLL; `--no-calibrate` skips
it), folded into the graph, exported to `model.onnx` (validated against PyTorch) and recorded,
with everything else, in `training.json`.

Every export also carries the baselines' train-split scales (`baseline_scales`: s_H of s·σ̂²H⁻¹,
s of s·H_self⁻¹, s₀ of s·P with `--prior scan`; metrics.train_baseline_scales, the card's
baseline fits) in `scancov.calibration`, and training.json records them with any fit left out.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from . import calibrate as cal
from . import dataset as ds
from . import export as onnx_export
from . import losses
from . import metrics
from .covariance import (
    SCALE,
    log_euclidean_mean,
    loss_terms,
    outlier_covariance,
    regularize,
    start_covariance,
    to_scaled,
    to_si,
)
from .models import PRIORS, SiCholesky, build

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
#: The two-part head's starting outlier probability (DESIGN §4).
P0 = 0.05


#: Defaults of batch size, learning rate and gradient clip per loss family (TrainConfig.resolved).
PAPER_DYNAMICS = {"batch_size": 32, "lr": 1e-3, "clip": 10.0}
LIKELIHOOD_DYNAMICS = {"batch_size": 16, "lr": 3e-3, "clip": 0.0}


@dataclass
class TrainConfig:
    data: str
    arch: str
    out: str
    epochs: int = 100
    #: None: by loss (LIKELIHOOD_DYNAMICS / PAPER_DYNAMICS, see `resolved`).
    batch_size: int | None = None
    #: None: by loss.
    lr: float | None = None
    weight_decay: float = 1e-5
    seed: int = 0
    device: str = "cpu"
    #: Stop after this many optimiser steps in total (tests); None: run every epoch.
    max_steps: int | None = None
    augment: bool = True
    weighted: bool = True
    #: Exponent on the sampling weights max |Ȳ_ij| (1: the paper); None: 1 for `paper`, else 0.
    weight_power: float | None = None
    sensor: str = "unknown"
    trained_on: str = ""
    threads: int = 0
    #: `mixture` (two-part, labelled components, default), `mixture-latent`, `gaussian` or
    #: `paper` (losses.py).
    loss: str = "mixture"
    #: `mixture` only: the Σ term per sample (`sample`, the plain likelihood) or per frame's
    #: inliers (`frame`) — losses.labelled_mixture_loss.
    inlier_weighting: str = "sample"
    #: Gradient-norm clip (≤ 0: no clipping; None: by loss).
    clip: float | None = None
    #: BatchNorm on the pooled global feature (models._feature_norm).
    feature_norm: bool = True
    #: Fit D (and the logit offset) on val after training and fold them into the graph.
    calibrate: bool = True
    #: `none`, or `scan`: the scan-only prior L_p as a second input (models.ScanPrior).
    prior: str = "none"

    def resolved(self) -> "TrainConfig":
        """This config with batch size, lr and clip filled in by loss where None: the paper loss
        keeps v1's (32, 1e-3, clip 10); the likelihood losses use (16, 3e-3, no clip), chosen on
        out/trial's val split (training/README.md): at 140 train rows a batch of 32 is 5 Adam steps
        an epoch, too few for the log-diagonal to travel from Σ₀ = O to mm on a street and tens of
        m on an open field in 40 epochs, and a norm clip of 10 against per-frame NLLs in the
        thousands (inliers tens of metres along an open field's degenerate axes) rescaled every
        step by the batch's worst frame, which starved the outlier logit of a usable gradient."""
        table = PAPER_DYNAMICS if self.loss == "paper" else LIKELIHOOD_DYNAMICS
        return replace(self, **{k: v for k, v in table.items() if getattr(self, k) is None})

    def power(self) -> float:
        if self.weight_power is not None:
            return float(self.weight_power)
        return 1.0 if self.loss == "paper" else 0.0


def json_safe(obj):
    """obj with every non-finite float replaced by None, so the file is strict JSON (serde_json
    and other readers refuse NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    return obj


def _log(msg):
    print(msg, flush=True)


def _rng(seed, epoch, stream):
    return np.random.default_rng([seed, epoch, stream])


def _epoch_batches(train: ds.Dataset, cfg: TrainConfig, epoch: int):
    """The row indices and yaws of one epoch's batches (deterministic in (seed, epoch))."""
    rng = _rng(cfg.seed, epoch, 0)
    m = len(train)
    if cfg.weighted:
        rows = rng.choice(m, size=m, replace=True, p=ds.sampling_weights(train.covariance, cfg.power()))
    else:
        rows = rng.permutation(m)
    yaws = rng.uniform(0.0, 2.0 * math.pi, size=m) if cfg.augment else np.zeros(m)
    for start in range(0, m, cfg.batch_size):
        yield rows[start : start + cfg.batch_size], yaws[start : start + cfg.batch_size]


def batch_arrays(train_set: ds.Dataset, rows, yaws, augment: bool, prior: bool):
    """(points, Ȳ, samples, L_p or None) of one batch: the rows, each rotated by its yaw when
    `augment` — points and samples by R_z / Ad, the label by Ad Ȳ Adᵀ and the scan prior by
    re-factoring A P Aᵀ (dataset.rotate_prior_cholesky), one A = Ad per row for all four."""
    pts, cov, xi = train_set.points[rows], train_set.covariance[rows], train_set.samples[rows]
    lp = train_set.scan_prior_cholesky[rows] if prior else None
    if augment:
        pts, cov, xi = ds.augment_yaw(pts, cov, yaws, samples=xi)
        if lp is not None:
            lp = ds.rotate_prior_cholesky(lp, yaws)
    return pts, cov, xi, lp


def _has_prior(net) -> bool:
    return getattr(net, "prior", None) is not None


def predict(net, points: np.ndarray, device, batch_size=64, prior_cholesky=None):
    """(C, logits): the network's raw C = L Lᵀ (SI, float64 [M, 6, 6], no floor, no calibration)
    and its outlier logits [M] (None for a one-part net), no augmentation; a prior net also takes
    `prior_cholesky` [M, 6, 6] (the rows' L_p, SI)."""
    net.eval()
    covs, logits = [], []
    if _has_prior(net) and prior_cholesky is None:
        raise ValueError("predict: this net takes the scan prior; pass prior_cholesky")
    with torch.no_grad():
        for start in range(0, len(points), batch_size):
            x = torch.as_tensor(points[start : start + batch_size], device=device)
            lp = None
            if _has_prior(net):
                lp = torch.as_tensor(prior_cholesky[start : start + batch_size],
                                     dtype=torch.float32, device=device)
            chol, logit = net.outputs(x, lp)
            chol = chol.double()
            covs.append(to_si(chol @ chol.transpose(-1, -2)).cpu().numpy())
            if logit is not None:
                logits.append(logit.double().cpu().numpy())
    c = np.concatenate(covs) if covs else np.zeros((0, 6, 6))
    if not getattr(net.head, "two_part", False):
        return c, None
    return c, (np.concatenate(logits) if logits else np.zeros(0))


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-np.asarray(z, dtype=np.float64)))


def evaluate_net(net, data: ds.Dataset, device, constant_p, outlier_cov, s_t=1.0, s_r=1.0,
                 logit_offset=0.0) -> dict:
    """metrics.frame_metrics of the net on `data`, with a calibration applied."""
    c, logits = predict(net, data.points, device, prior_cholesky=data.scan_prior_cholesky)
    d = np.sqrt(np.array([s_t] * 3 + [s_r] * 3))
    p = None if logits is None else _sigmoid(logits + logit_offset)
    return metrics.frame_metrics(c * d[:, None] * d[None, :], data, p=p,
                                      constant_p=constant_p, outlier_cov=outlier_cov)


def _score(loss: str, val: dict) -> float:
    """The selection score (lower is better): val KL for `paper`, val inlier NLL otherwise."""
    v = val["kl"] if loss == "paper" else val["inlier_nll"]
    return v if math.isfinite(v) else math.inf


def make_net(cfg: TrainConfig, data: ds.Dataset, train_set: ds.Dataset):
    """(net, prior record): the network at its start (DESIGN §4), seeded by cfg.seed. Without a
    prior: `mixture`/`gaussian` at Σ₀ = O (+ Λ) and p₀, `paper` at the train labels' geometric
    mean; the record is None. With `--prior scan`: T = I exactly (the Cholesky layer's weights
    zero), p₀ for two-part nets, s₀ fitted on train and the feature statistics set, so the net
    starts at Σ = s₀·P + Λ; the record is {kind, s0, feature_mean, feature_std, rule, input}."""
    if cfg.prior not in PRIORS:
        raise ValueError(f"unknown prior {cfg.prior!r}; one of {', '.join(PRIORS)}")
    preprocess = data.manifest["preprocess"]
    two_part = cfg.loss in losses.TWO_PART
    with_prior = cfg.prior == "scan"
    if with_prior:
        ds.require_scan_prior(data, "--prior scan")
    torch.manual_seed(cfg.seed)
    net = build(cfg.arch, float(preprocess["max_range"]), data.num_points, two_part=two_part,
                feature_norm=cfg.feature_norm, prior=with_prior)
    p0 = P0 if two_part else None
    if with_prior:
        # Σ = s₀·P + Λ at the start: T = I (scaled units are unit-free for T), p₀ as usual.
        net.head.init_from(np.eye(6), p0=p0, weight_scale=0.0)
        s0 = metrics.fit_prior_scale(train_set)
        net.prior.set_statistics(s0, train_set.scan_prior_cholesky)
        record = {"kind": cfg.prior, "s0": s0, "input": "scan_prior_cholesky",
                  "feature_mean": net.prior.feature_mean.tolist(),
                  "feature_std": net.prior.feature_std.tolist(),
                  "rule": ds.scan_prior_rule(data),
                  "fitted_on": f"train split of {cfg.data}: {len(train_set)} frames (inlier NLL of "
                               "s·P + Λ)"}
        return net, record
    if cfg.loss == "paper":
        # Start at the geometric mean of the (regularised, scaled) train labels.
        net.head.init_from(log_euclidean_mean(to_scaled(regularize(train_set.covariance))))
    else:
        # Σ₀ = O (+ Λ, so that a σ of 0 in the spec still gives an SPD start), p₀ = 0.05.
        net.head.init_from(to_scaled(regularize(start_covariance(data.label_spec))), p0=p0)
    return net, None


def baseline_scales(cfg: TrainConfig, train_set: ds.Dataset, prior_record) -> tuple[dict, dict]:
    """(scales, record): the train-split scales of the baselines (metrics.train_baseline_scales:
    s·σ̂²H⁻¹ as `hessian`, s·H_self⁻¹ as `self_hessian` and, for a `--prior scan` net, s·P as
    `scan_prior` = the net's s₀, the same fit), exactly those of the card's baseline rows, for
    `scancov.calibration`'s `baseline_scales`; the record (training.json `baseline_scales`) adds
    fitted_on, the frame counts and `omitted` ({key: why} for every fit left out)."""
    scales, omitted = metrics.train_baseline_scales(train_set, prior=prior_record is not None)
    if "scan_prior" in scales:
        scales["scan_prior"] = float(prior_record["s0"])  # the same fit; the net's own s₀
    frames = int(np.any(train_set.inlier_mask, axis=1).sum()) if len(train_set) else 0
    record = {**scales, "fitted_on": onnx_export.BASELINE_SCALES_FITTED_ON,
              "split": f"train split of {cfg.data}: {len(train_set)} frames, {frames} with inliers",
              "omitted": omitted}
    return scales, record


def train(cfg: TrainConfig, resume: bool = False, log=_log) -> dict:
    cfg = cfg.resolved()
    if cfg.loss not in losses.LOSSES:
        raise ValueError(f"unknown loss {cfg.loss!r}; one of {', '.join(losses.LOSSES)}")
    if cfg.inlier_weighting not in losses.INLIER_WEIGHTINGS:
        raise ValueError(f"unknown inlier weighting {cfg.inlier_weighting!r}; one of "
                         f"{', '.join(losses.INLIER_WEIGHTINGS)}")
    if cfg.prior not in PRIORS:
        raise ValueError(f"unknown prior {cfg.prior!r}; one of {', '.join(PRIORS)}")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device is available here (use --device cpu)")
    data = ds.load(cfg.data)
    if cfg.prior == "scan":
        ds.require_scan_prior(data, "--prior scan")  # before anything is written
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    train_set, val_set = data.subset("train"), data.subset("val")
    if len(train_set) == 0:
        raise SystemExit(f"{cfg.data}: the train split is empty")
    val_name = "val"
    if len(val_set) == 0:
        val_set, val_name = data.subset("test"), "test"
        log("note: the val split is empty; validating (and calibrating) on the test split")
    preprocess = data.manifest["preprocess"]
    scenario = data.index[0]["scenario"]
    spec = data.label_spec
    two_part = cfg.loss in losses.TWO_PART
    sigma_out = outlier_covariance(spec)
    sigma_out_scaled = torch.as_tensor(outlier_covariance(spec, scaled=True), device=device)
    train_rate = train_set.outlier_rate()

    net, prior_record = make_net(cfg, data, train_set)
    if prior_record is not None:
        log(f"scan prior: s0 = {prior_record['s0']:.4g} (s·P + Λ fitted on train by inlier NLL)")
    base_scales, base_record = baseline_scales(cfg, train_set, prior_record)
    log("baseline scales (train inlier NLL): "
        + ", ".join([f"{k} {v:.4g}" for k, v in base_scales.items()]
                    + [f"{k} omitted ({why})" for k, why in base_record["omitted"].items()]))
    net.to(device)
    optimiser = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=max(cfg.epochs, 1))
    history, start_epoch, steps, best_score, seconds = [], 0, 0, math.inf, 0.0

    ckpt_path = out / CHECKPOINT
    if resume and ckpt_path.exists():
        ckpt = torch.load(ckpt_path, map_location=device, weights_only=False)
        old = {"loss": "paper", "prior": "none"}
        for key in ("data", "arch", "loss", "prior"):
            if ckpt["config"].get(key, old.get(key)) != getattr(cfg, key):
                raise SystemExit(f"{ckpt_path}: trained with {key} {ckpt['config'].get(key)!r}, "
                                 f"not this run's {getattr(cfg, key)!r}")
        net.load_state_dict(ckpt["model"])
        optimiser.load_state_dict(ckpt["optimiser"])
        schedule.load_state_dict(ckpt["schedule"])
        history, steps, best_score = ckpt["history"], ckpt["steps"], ckpt["best_score"]
        seconds = ckpt["seconds"]
        start_epoch = ckpt["epoch"] + 1
        log(f"resuming from {ckpt_path} after epoch {ckpt['epoch'] + 1}")

    scale = torch.as_tensor(SCALE, device=device)
    log(f"{cfg.arch} ({cfg.loss} loss, prior {cfg.prior}) on {cfg.data}: {len(train_set)} train / {len(val_set)} "
        f"{val_name} rows, N = {data.num_points}, {sum(p.numel() for p in net.parameters())} "
        f"parameters, device {device}")
    for epoch in range(start_epoch, cfg.epochs):
        if cfg.max_steps is not None and steps >= cfg.max_steps:
            break
        t0 = time.perf_counter()
        net.train()
        sums = np.zeros(3)
        batches = 0
        for rows, yaws in _epoch_batches(train_set, cfg, epoch):
            if cfg.max_steps is not None and steps >= cfg.max_steps:
                break
            if cfg.feature_norm and len(rows) < 2:
                continue  # BatchNorm needs two rows for batch statistics
            pts, cov, xi, lp = batch_arrays(train_set, rows, yaws, cfg.augment,
                                            prior_record is not None)
            mask = torch.as_tensor(train_set.sample_mask[rows], device=device)
            x, y, y_reg = ds.batch_tensors(pts, cov, device)
            if lp is not None:
                lp = torch.as_tensor(lp, dtype=torch.float32, device=device)
            chol, logit = net.outputs(x, lp)
            if cfg.loss == "paper":
                per_frame, kl, hub = loss_terms(chol, y, y_reg)
                loss = per_frame.mean()
                extra = [kl.mean().item(), hub.mean().item()]
            else:
                xi_scaled = torch.as_tensor(xi, device=device) * scale
                if cfg.loss == "mixture":
                    inl = torch.as_tensor(train_set.inlier_mask[rows], device=device)
                    per_frame = losses.labelled_mixture_loss(chol, logit, xi_scaled, mask, inl,
                                                             sigma_out_scaled, cfg.inlier_weighting)
                elif cfg.loss == "mixture-latent":
                    per_frame = losses.mixture_loss(chol, logit, xi_scaled, mask, sigma_out_scaled)
                else:
                    per_frame = losses.gaussian_loss(chol, xi_scaled, mask)
                loss = losses.batch_mean(per_frame, mask)
                extra = [math.nan, math.nan]
                if loss is None:  # no frame of this batch has samples
                    continue
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.clip is not None and cfg.clip > 0:
                torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.clip)
            optimiser.step()
            sums += [loss.item(), *extra]
            batches += 1
            steps += 1
        schedule.step()
        val = evaluate_net(net, val_set, device, train_rate, sigma_out)
        seconds += time.perf_counter() - t0
        row = {
            "epoch": epoch + 1,
            "steps": steps,
            "lr": optimiser.param_groups[0]["lr"],
            "loss": sums[0] / max(batches, 1),
            "train_kl": sums[1] / max(batches, 1),
            "train_huber": sums[2] / max(batches, 1),
            "val_inlier_nll": val["inlier_nll"],
            "val_mixture_nll": val["mixture_nll"],
            "val_coverage95": val["coverage95"],
            "val_brier": val["brier"],
            "val_kl": val["kl"],
            "val_mae_xx": val["mae_xx"],
            "val_mae_yy": val["mae_yy"],
            "val_mae_yawyaw": val["mae_yawyaw"],
            "seconds": seconds,
        }
        history.append(row)
        log(f"epoch {epoch + 1}/{cfg.epochs}  loss {row['loss']:.4g}  val inlier NLL "
            f"{val['inlier_nll']:.4g}  mixture NLL {val['mixture_nll']:.4g}  in 95% "
            f"{val['coverage95']:.2f}  Brier {val['brier']:.3g}  KL {val['kl']:.4g}  "
            f"({time.perf_counter() - t0:.1f} s)")
        score = _score(cfg.loss, val)
        if score < best_score:
            best_score = score
            torch.save({"model": net.state_dict(), "epoch": epoch}, out / BEST)
        ckpt = {
            "config": asdict(cfg),
            "model": net.state_dict(),
            "optimiser": optimiser.state_dict(),
            "schedule": schedule.state_dict(),
            "history": history,
            "steps": steps,
            "best_score": best_score,
            "epoch": epoch,
            "seconds": seconds,
        }
        torch.save(ckpt, out / f"{CHECKPOINT}.partial")
        (out / f"{CHECKPOINT}.partial").replace(ckpt_path)

    if (out / BEST).exists():
        best = torch.load(out / BEST, map_location=device, weights_only=False)
        net.load_state_dict(best["model"])
        best_epoch = best["epoch"] + 1
    else:
        best_epoch = None

    # Calibration on val (DESIGN §4), folded into the exported graph.
    s_t = s_r = 1.0
    offset = 0.0 if two_part else None
    fitted_on = "not calibrated (--no-calibrate): D = I, logit offset 0"
    if cfg.calibrate:
        c_val, logits_val = predict(net, val_set.points, device,
                                    prior_cholesky=val_set.scan_prior_cholesky)
        fit = cal.fit_scales(c_val, val_set)
        s_t, s_r = fit["s_t"], fit["s_r"]
        if two_part:
            offset = cal.fit_logit_offset(logits_val, val_set)
        fitted_on = (f"{val_name} split of {cfg.data}: {len(val_set)} frames, {fit['frames']} "
                     f"with inliers, {int(val_set.inlier_mask.sum())} inlier of "
                     f"{int(val_set.sample_mask.sum())} samples")
        if not fit["fitted"]:
            fitted_on += " (no inlier samples: D = I)"
        log(f"calibration on {val_name}: s_t {s_t:.4g}, s_r {s_r:.4g}"
            + (f", logit offset {offset:.4g}" if two_part else ""))
    calibration = onnx_export.calibration_record(
        s_t, s_r, offset, sigma_out if two_part else None,
        data.label_definitions.get("inlier_rule", ""), fitted_on, baseline_scales=base_scales)
    val_calibrated = evaluate_net(net, val_set, device, train_rate, sigma_out, s_t, s_r,
                                  offset or 0.0)

    net = net.cpu().eval()
    meta = onnx_export.metadata(preprocess, scenario, cfg.arch, cfg.trained_on or str(cfg.data),
                                cfg.sensor, spec, loss=cfg.loss, calibration=calibration,
                                prior=cfg.prior)
    check = data.points[: min(8, len(data))]
    check_prior = (data.scan_prior_cholesky[: min(8, len(data))] if prior_record is not None
                   else None)
    served = SiCholesky(net, s_t, s_r, offset or 0.0)
    exported = onnx_export.export_model(served, data.num_points, meta, check, out / "model.onnx",
                                        check_prior)
    record = {
        "config": asdict(cfg),
        "rows": {"train": len(train_set), "val": len(val_set)},
        "best_epoch": best_epoch,
        "selected_by": "val KL" if cfg.loss == "paper" else "val inlier NLL",
        "parameters": sum(p.numel() for p in net.parameters()),
        "history": history,
        "train_seconds": seconds,
        "train_outlier_rate": train_rate,
        "prior": prior_record or {"kind": "none", "s0": None},
        "calibration": calibration,
        "baseline_scales": base_record,
        "val_calibrated": val_calibrated,
        "export": exported,
        "metadata": meta,
    }
    (out / "training.json").write_text(json.dumps(json_safe(record), indent=2, allow_nan=False))
    log(f"wrote {exported['path']} ({exported['size_bytes']} bytes, sha256 {exported['sha256'][:12]}…, "
        f"onnxruntime vs PyTorch ≤ {exported['max_relative_deviation']:.2g} relative)")
    return record
