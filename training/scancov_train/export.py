"""ONNX export of a trained network under the model contract of DESIGN §5, validated against
PyTorch with onnxruntime before it is written where the server could see it."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from .models import SiCholesky

#: The newest IR version ONNX Runtime 1.31 loads (newer onnx/torch may write 11 or later).
MAX_IR_VERSION = 10
OPSET = 18
#: Exported graph vs PyTorch: |onnx − torch| ≤ RTOL·|torch| + ATOL, elementwise on L (SI).
RTOL = 1e-4
ATOL = 1e-7


class ExportError(Exception):
    pass


def metadata(preprocess: dict, scenario: str, arch: str, trained_on: str, sensor: str,
             label_spec: dict) -> dict[str, str]:
    """The `scancov.*` metadata_props (DESIGN §5), preprocessing copied from the dataset manifest
    so the server applies exactly what `scancov export` did."""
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
    }


def to_onnx(net: torch.nn.Module, num_points: int, meta: dict[str, str]) -> onnx.ModelProto:
    """Traces SiCholesky(net) with a dynamic batch and fixed N; IR version lowered to ≤ 10."""
    model = SiCholesky(net).eval().cpu()
    example = torch.zeros(2, num_points, 3)
    batch = torch.export.Dim("batch", min=1, max=4096)
    with torch.no_grad():
        program = torch.onnx.export(
            model,
            (example,),
            input_names=["points"],
            output_names=["cholesky"],
            dynamic_shapes={"points": {0: batch}},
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


def validate(proto: onnx.ModelProto, net: torch.nn.Module, points: np.ndarray) -> float:
    """Runs the graph in onnxruntime on `points` [B, N, 3] and compares with PyTorch; returns the
    largest relative deviation, raises ExportError beyond the tolerance."""
    session = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    got = session.run(["cholesky"], {"points": points.astype(np.float32)})[0]
    with torch.no_grad():
        want = SiCholesky(net).eval().cpu()(torch.as_tensor(points, dtype=torch.float32)).numpy()
    if got.shape != want.shape:
        raise ExportError(f"onnxruntime output shape {got.shape}, PyTorch {want.shape}")
    err = np.abs(got - want)
    bound = RTOL * np.abs(want) + ATOL
    if not np.all(err <= bound):
        worst = np.unravel_index(np.argmax(err - bound), err.shape)
        raise ExportError(
            f"onnxruntime differs from PyTorch at {worst}: {got[worst]} vs {want[worst]} "
            f"(tolerance {RTOL} relative + {ATOL})"
        )
    nonzero = np.abs(want) > ATOL
    return float((err[nonzero] / np.abs(want[nonzero])).max()) if nonzero.any() else 0.0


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


def export_model(net, num_points, meta, validation_points, path) -> dict:
    """to_onnx → validate → write; returns a summary for the training record."""
    proto = to_onnx(net, num_points, meta)
    rel = validate(proto, net, validation_points)
    sha = write(proto, path)
    size = Path(path).stat().st_size
    return {
        "path": str(path),
        "sha256": sha,
        "size_bytes": size,
        "ir_version": proto.ir_version,
        "opset": OPSET,
        "max_relative_deviation": rel,
        "validated_rows": int(len(validation_points)),
    }
