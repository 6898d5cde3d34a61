"""The training loop (paper §III-C with DESIGN §4's units and regulariser).

Per epoch: len(train) rows drawn with replacement ∝ the largest |Ȳ_ij| (scaled), each rotated by
a uniform random yaw about the sensor origin with its label transformed by blockdiag(R_z, R_z);
Adam with a cosine learning-rate schedule; then validation KL and MAE. Every epoch writes
`checkpoint.pt` (model, optimiser, schedule, history) and, when the validation KL improves,
`best.pt`; `--resume` continues from `checkpoint.pt`. All randomness is derived from (seed,
epoch), so a resumed run equals an uninterrupted one. At the end the best weights are exported
to `model.onnx` (validated against PyTorch) and `training.json` records everything.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from . import dataset as ds
from . import export as onnx_export
from . import metrics
from .covariance import (
    covariance_from_cholesky,
    log_euclidean_mean,
    loss_terms,
    regularize,
    to_scaled,
    to_si,
)
from .models import build

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"


@dataclass
class TrainConfig:
    data: str
    arch: str
    out: str
    epochs: int = 100
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-5
    seed: int = 0
    device: str = "cpu"
    #: Stop after this many optimiser steps in total (tests); None: run every epoch.
    max_steps: int | None = None
    augment: bool = True
    weighted: bool = True
    #: Exponent on the sampling weights max |Ȳ_ij| (1: the paper).
    weight_power: float = 1.0
    sensor: str = "unknown"
    trained_on: str = ""
    threads: int = 0


def _log(msg):
    print(msg, flush=True)


def _rng(seed, epoch, stream):
    return np.random.default_rng([seed, epoch, stream])


def _epoch_batches(train: ds.Dataset, cfg: TrainConfig, epoch: int):
    """The row indices and yaws of one epoch's batches (deterministic in (seed, epoch))."""
    rng = _rng(cfg.seed, epoch, 0)
    m = len(train)
    if cfg.weighted:
        rows = rng.choice(m, size=m, replace=True, p=ds.sampling_weights(train.covariance, cfg.weight_power))
    else:
        rows = rng.permutation(m)
    yaws = rng.uniform(0.0, 2.0 * math.pi, size=m) if cfg.augment else np.zeros(m)
    for start in range(0, m, cfg.batch_size):
        yield rows[start : start + cfg.batch_size], yaws[start : start + cfg.batch_size]


def predict(net, points: np.ndarray, device, batch_size=64) -> np.ndarray:
    """Ŷ (SI, float64 [M, 6, 6]) of the network on `points`, no augmentation."""
    net.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(points), batch_size):
            x = torch.as_tensor(points[start : start + batch_size], device=device)
            chol = net(x).double()
            out.append(to_si(covariance_from_cholesky(chol, epsilon=0.0)).cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, 6, 6))


def train(cfg: TrainConfig, resume: bool = False, log=_log) -> dict:
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device is available here (use --device cpu)")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    data = ds.load(cfg.data)
    train_set, val_set = data.subset("train"), data.subset("val")
    if len(train_set) == 0:
        raise SystemExit(f"{cfg.data}: the train split is empty")
    if len(val_set) == 0:
        val_set = data.subset("test")
        log("note: the val split is empty; validating on the test split")
    preprocess = data.manifest["preprocess"]
    scenario = data.index[0]["scenario"]

    torch.manual_seed(cfg.seed)
    net = build(cfg.arch, float(preprocess["max_range"]), data.num_points)
    # Start at the geometric mean of the (regularised, scaled) train labels.
    net.head.init_from(log_euclidean_mean(to_scaled(regularize(train_set.covariance))))
    net.to(device)
    optimiser = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=max(cfg.epochs, 1))
    history, start_epoch, steps, best_kl, seconds = [], 0, 0, math.inf, 0.0

    ckpt_path = out / CHECKPOINT
    if resume and ckpt_path.exists():
        ckpt = torch.load(ckpt_path, map_location=device, weights_only=False)
        if ckpt["config"]["data"] != cfg.data or ckpt["config"]["arch"] != cfg.arch:
            raise SystemExit(f"{ckpt_path}: trained on {ckpt['config']['data']} / "
                             f"{ckpt['config']['arch']}, not this run's data / arch")
        net.load_state_dict(ckpt["model"])
        optimiser.load_state_dict(ckpt["optimiser"])
        schedule.load_state_dict(ckpt["schedule"])
        history, steps, best_kl = ckpt["history"], ckpt["steps"], ckpt["best_kl"]
        seconds = ckpt["seconds"]
        start_epoch = ckpt["epoch"] + 1
        log(f"resuming from {ckpt_path} after epoch {ckpt['epoch'] + 1}")

    log(f"{cfg.arch} on {cfg.data}: {len(train_set)} train / {len(val_set)} val rows, "
        f"N = {data.num_points}, {sum(p.numel() for p in net.parameters())} parameters, "
        f"device {device}")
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
            pts, cov = train_set.points[rows], train_set.covariance[rows]
            if cfg.augment:
                pts, cov = ds.augment_yaw(pts, cov, yaws)
            x, y, y_reg = ds.batch_tensors(pts, cov, device)
            loss, kl, hub = loss_terms(net(x), y, y_reg)
            optimiser.zero_grad(set_to_none=True)
            loss.mean().backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            optimiser.step()
            sums += [loss.mean().item(), kl.mean().item(), hub.mean().item()]
            batches += 1
            steps += 1
        schedule.step()
        pred = predict(net, val_set.points, device)
        val = metrics.covariance_metrics(pred, val_set)
        seconds += time.perf_counter() - t0
        row = {
            "epoch": epoch + 1,
            "steps": steps,
            "lr": optimiser.param_groups[0]["lr"],
            "loss": sums[0] / max(batches, 1),
            "train_kl": sums[1] / max(batches, 1),
            "train_huber": sums[2] / max(batches, 1),
            "val_kl": val["kl"],
            "val_mae_xx": val["mae_xx"],
            "val_mae_yy": val["mae_yy"],
            "val_mae_yawyaw": val["mae_yawyaw"],
            "seconds": seconds,
        }
        history.append(row)
        log(f"epoch {epoch + 1}/{cfg.epochs}  loss {row['loss']:.4g}  train KL {row['train_kl']:.4g}  "
            f"val KL {val['kl']:.4g}  val MAE σ²x {val['mae_xx']:.3g} σ²y {val['mae_yy']:.3g} "
            f"σ²yaw {val['mae_yawyaw']:.3g}  ({time.perf_counter() - t0:.1f} s)")
        if val["kl"] < best_kl:
            best_kl = val["kl"]
            torch.save({"model": net.state_dict(), "epoch": epoch}, out / BEST)
        ckpt = {
            "config": asdict(cfg),
            "model": net.state_dict(),
            "optimiser": optimiser.state_dict(),
            "schedule": schedule.state_dict(),
            "history": history,
            "steps": steps,
            "best_kl": best_kl,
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
    net = net.cpu().eval()
    meta = onnx_export.metadata(preprocess, scenario, cfg.arch, cfg.trained_on or str(cfg.data),
                                cfg.sensor, data.label_spec)
    check = data.points[: min(8, len(data))]
    exported = onnx_export.export_model(net, data.num_points, meta, check, out / "model.onnx")
    record = {
        "config": asdict(cfg),
        "rows": {"train": len(train_set), "val": len(val_set)},
        "best_epoch": best_epoch,
        "parameters": sum(p.numel() for p in net.parameters()),
        "history": history,
        "train_seconds": seconds,
        "export": exported,
        "metadata": meta,
    }
    (out / "training.json").write_text(json.dumps(record, indent=2))
    log(f"wrote {exported['path']} ({exported['size_bytes']} bytes, sha256 {exported['sha256'][:12]}…, "
        f"onnxruntime vs PyTorch ≤ {exported['max_relative_deviation']:.2g} relative)")
    return record
