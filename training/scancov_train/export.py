"""ONNX export of a trained network under the model contract of DESIGN §5, validated against
PyTorch with onnxruntime before it is written where the server could see it.

A model trained with `--prior scan` has two inputs, in this order: `points` float32 [B, N, 3] and
`scan_prior_cholesky` float32 [B, 6, 6] (SI L_p, exactly the dataset's array; the server computes
it), both with the same dynamic batch; its metadata adds `scancov.prior` = PRIOR_METADATA
("scan_self_hessian_v1"). Outputs are unchanged."""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from .covariance import FLOOR_SI
from .models import PRIOR_INPUT, PRIOR_METADATA, SiCholesky

#: The newest IR version ONNX Runtime 1.31 loads (newer onnx/torch may write 11 or later).
MAX_IR_VERSION = 10
OPSET = 18
#: Exported graph vs PyTorch: |onnx − torch| ≤ RTOL·|torch| + ATOL, elementwise on L (SI).
RTOL = 1e-4
ATOL = 1e-7


class ExportError(Exception):
    pass


#: The `fitted_on` of `scancov.calibration`'s `baseline_scales` (what its scales minimised).
BASELINE_SCALES_FITTED_ON = "train inlier NLL"


def calibration_record(s_t: float, s_r: float, p_logit_offset, outlier_cov, inlier_rule: str,
                       fitted_on: str, baseline_scales: dict | None = None) -> dict:
    """`scancov.calibration` (DESIGN §4; informational, already folded into the graph): s_t, s_r
    (D = blockdiag(√s_t I₃, √s_r I₃)), p_logit_offset (None for a one-part model), floor (Λ's 6
    diagonal entries, SI), outlier_covariance (Σ_out, 36 numbers row-major, SI; None for a
    one-part model), inlier_rule (the dataset's), fitted_on (what it was fitted on).

    With `baseline_scales` ({key: s}, keys of metrics.BASELINE_SCALE_KEYS: `hessian`,
    `self_hessian`, `scan_prior`; a key whose fit failed left out) also `baseline_scales` = those
    scales plus `fitted_on` = "train inlier NLL": the one s of each baseline s·C + Λ fitted on the
    train split (metrics.train_baseline_scales), for a consumer fusing e.g. s_H·σ̂²H⁻¹. Every
    scale must be finite and positive (the record is strict JSON)."""
    record = {
        "s_t": float(s_t),
        "s_r": float(s_r),
        "p_logit_offset": None if p_logit_offset is None else float(p_logit_offset),
        "floor": [float(x) for x in FLOOR_SI],
        "outlier_covariance": (None if outlier_cov is None
                               else [float(x) for x in np.asarray(outlier_cov).reshape(36)]),
        "inlier_rule": str(inlier_rule),
        "fitted_on": str(fitted_on),
    }
    if baseline_scales is not None:
        scales = {}
        for key, s in baseline_scales.items():
            s = float(s)
            if not (math.isfinite(s) and s > 0):
                raise ValueError(f"baseline scale {key} = {s!r}: must be finite and positive")
            scales[str(key)] = s
        record["baseline_scales"] = {**scales, "fitted_on": BASELINE_SCALES_FITTED_ON}
    return record


def metadata(preprocess: dict, scenario: str, arch: str, trained_on: str, sensor: str,
             label_spec: dict, loss: str = "mixture", calibration: dict | None = None,
             prior: str = "none") -> dict[str, str]:
    """The `scancov.*` metadata_props (DESIGN §5), preprocessing copied from the dataset manifest
    so the server applies exactly what `scancov export` did; `scancov.floor` = JSON array of Λ's
    diagonal (SI), `scancov.loss`, `scancov.calibration` = JSON of calibration_record (default:
    not calibrated); with `prior` = "scan" also `scancov.prior` = "scan_self_hessian_v1" (absent
    otherwise)."""
    if calibration is None:
        calibration = calibration_record(1.0, 1.0, None, None, "", "not calibrated")
    if prior not in ("none", "scan"):
        raise ValueError(f"prior {prior!r}: one of none, scan")
    extra = {"scancov.prior": PRIOR_METADATA} if prior == "scan" else {}
    return {
        "scancov.num_points": str(int(preprocess["num_points"])),
        "scancov.voxel_size": repr(float(preprocess["voxel_size"])),
        "scancov.sampling": str(preprocess["sampling"]),
        "scancov.max_range": repr(float(preprocess["max_range"])),
        "scancov.seed": str(int(preprocess["seed"])),
        "scancov.scenario": scenario,
        "scancov.arch": arch,
        "scancov.trained_on": trained_on,
        "scancov.sensor": sensor,
        "scancov.label_spec": json.dumps(label_spec, sort_keys=True),
        "scancov.floor": json.dumps([float(x) for x in FLOOR_SI]),
        "scancov.loss": loss,
        "scancov.calibration": json.dumps(calibration, sort_keys=True, allow_nan=False),
        **extra,
    }


def _served(net) -> SiCholesky:
    return net if isinstance(net, SiCholesky) else SiCholesky(net)


def example_prior(batch: int) -> torch.Tensor:
    """A valid L_p batch for tracing: distinct lower-triangular factors with a positive diagonal."""
    lower = torch.tril(torch.full((6, 6), 1e-3), diagonal=-1)
    diag = torch.diag(torch.tensor([0.1, 0.1, 0.05, 0.01, 0.01, 0.02]))
    return torch.stack([(diag + lower) * (1.0 + 0.5 * b) for b in range(batch)])


def to_onnx(net: torch.nn.Module, num_points: int, meta: dict[str, str]) -> onnx.ModelProto:
    """Traces SiCholesky(net) (or the given SiCholesky, calibration folded in) with a dynamic batch
    and fixed N; inputs `points` (and `scan_prior_cholesky` for a prior net), outputs `cholesky`
    (and `outlier_probability` for a two-part net); IR version lowered to ≤ 10."""
    model = _served(net).eval().cpu()
    if model.has_prior != (meta.get("scancov.prior") == PRIOR_METADATA):
        raise ExportError(f"metadata scancov.prior {meta.get('scancov.prior')!r} does not match a "
                          f"model {'with' if model.has_prior else 'without'} the scan-prior input")
    example = torch.zeros(2, num_points, 3)
    batch = torch.export.Dim("batch", min=1, max=4096)
    args = (example, example_prior(2)) if model.has_prior else (example,)
    shapes = {name: {0: batch} for name in ("points", "scan_prior_cholesky")[: len(args)]}
    with torch.no_grad(), warnings.catch_warnings():
        # Both inputs share the one batch Dim; the exporter says it keeps one name for it.
        warnings.filterwarnings("ignore", message=".*shares the same shape constraints.*")
        program = torch.onnx.export(
            model,
            args,
            input_names=model.input_names,
            output_names=model.output_names,
            dynamic_shapes=shapes,
            opset_version=OPSET,
            dynamo=True,
            verbose=False,
        )
    proto = program.model_proto
    proto.ir_version = min(proto.ir_version, MAX_IR_VERSION)
    del proto.metadata_props[:]
    for key, value in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto, full_check=True)
    return proto


def validate(proto: onnx.ModelProto, net: torch.nn.Module, points: np.ndarray,
             prior_cholesky: np.ndarray | None = None) -> float:
    """Runs the graph in onnxruntime on `points` [B, N, 3] (and, for a prior net,
    `prior_cholesky` [B, 6, 6]) and compares every output with PyTorch (SiCholesky(net), or the
    given SiCholesky); returns the largest relative deviation, raises ExportError beyond the
    tolerance or when the inputs or outputs differ in name or shape."""
    served = _served(net).eval().cpu()
    session = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    inputs = [i.name for i in session.get_inputs()]
    if inputs != served.input_names:
        raise ExportError(f"graph inputs {inputs}, want {served.input_names}")
    names = [o.name for o in session.get_outputs()]
    if names != served.output_names:
        raise ExportError(f"graph outputs {names}, want {served.output_names}")
    feed = {"points": points.astype(np.float32)}
    args = [torch.as_tensor(feed["points"])]
    if served.has_prior:
        if prior_cholesky is None:
            raise ExportError(f"validating a prior model needs {PRIOR_INPUT} rows")
        feed[PRIOR_INPUT] = np.asarray(prior_cholesky, dtype=np.float32)
        args.append(torch.as_tensor(feed[PRIOR_INPUT]))
    got_all = session.run(names, feed)
    with torch.no_grad():
        want_all = served(*args)
    if not isinstance(want_all, tuple):
        want_all = (want_all,)
    rel = 0.0
    for name, got, want in zip(names, got_all, want_all):
        want = want.numpy()
        if got.shape != want.shape:
            raise ExportError(f"{name}: onnxruntime output shape {got.shape}, PyTorch {want.shape}")
        err = np.abs(got - want)
        bound = RTOL * np.abs(want) + ATOL
        if not np.all(err <= bound):
            worst = np.unravel_index(np.argmax(err - bound), err.shape)
            raise ExportError(
                f"{name}: onnxruntime differs from PyTorch at {worst}: {got[worst]} vs "
                f"{want[worst]} (tolerance {RTOL} relative + {ATOL})"
            )
        if name == "outlier_probability" and not np.all((got >= 0) & (got <= 1)):
            raise ExportError("outlier_probability outside [0, 1]")
        nonzero = np.abs(want) > ATOL
        if nonzero.any():
            rel = max(rel, float((err[nonzero] / np.abs(want[nonzero])).max()))
    return rel


def write(proto: onnx.ModelProto, path: Path) -> str:
    """Writes atomically (sibling temp file + rename) so the server's watcher never sees a
    partial model; returns the file's sha256."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = proto.SerializeToString()
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return hashlib.sha256(data).hexdigest()


def export_model(net, num_points, meta, validation_points, path, validation_prior=None) -> dict:
    """to_onnx → validate → write; returns a summary for the training record."""
    proto = to_onnx(net, num_points, meta)
    rel = validate(proto, net, validation_points, validation_prior)
    sha = write(proto, path)
    size = Path(path).stat().st_size
    return {
        "path": str(path),
        "inputs": [i.name for i in proto.graph.input],
        "outputs": [o.name for o in proto.graph.output],
        "sha256": sha,
        "size_bytes": size,
        "ir_version": proto.ir_version,
        "opset": OPSET,
        "max_relative_deviation": rel,
        "validated_rows": int(len(validation_points)),
    }
