"""The training dataset that `scancov export` writes (DESIGN §5), in memory, plus the paper's
weighted sampling and yaw augmentation (§III-C)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .covariance import regularize, rotate_covariance, to_scaled, yaw_adjoint

FORMAT = "scancov-dataset"
FORMAT_VERSIONS = (2,)
SPLITS = ("train", "test", "val")


class DatasetError(Exception):
    """A dataset directory that is missing a file or does not follow DESIGN §5."""


@dataclass
class Dataset:
    """All rows of one export, or the rows of one split of it (see `subset`)."""

    points: np.ndarray  # float32 [M, N, 3], sensor frame, m
    covariance: np.ndarray  # float64 [M, 6, 6], SI, the Monte Carlo labels Ȳ
    hessian_covariance: np.ndarray  # float64 [M, 6, 6], SI, σ̂²H⁻¹ at the reference
    samples: np.ndarray  # float64 [M, S, 6], NaN-padded after sample_count
    index: list  # index.json entries
    manifest: dict
    root: Path

    def __len__(self):
        return len(self.index)

    @property
    def num_points(self) -> int:
        return self.points.shape[1]

    @property
    def splits(self) -> np.ndarray:
        return np.array([e["split"] for e in self.index])

    def subset(self, split: str) -> "Dataset":
        rows = np.flatnonzero(self.splits == split)
        return Dataset(
            points=self.points[rows],
            covariance=self.covariance[rows],
            hessian_covariance=self.hessian_covariance[rows],
            samples=self.samples[rows],
            index=[self.index[i] for i in rows],
            manifest=self.manifest,
            root=self.root,
        )

    def sample_list(self, row: int) -> np.ndarray:
        """The row's Monte Carlo samples ξ_i [n, 6], SI."""
        return self.samples[row, : self.index[row]["sample_count"]]

    @property
    def label_spec(self) -> dict:
        specs = self.manifest["label_specs"]
        if len(specs) != 1:
            raise DatasetError(
                f"{self.root}: {len(specs)} different label specs; a model is trained on labels "
                "of one spec (export one dataset per scenario)"
            )
        return specs[0]["spec"]


def load(root) -> Dataset:
    root = Path(root)
    manifest_path = root / "manifest.json"
    if not manifest_path.is_file():
        raise DatasetError(f"{root}: no manifest.json (not a `scancov export` directory)")
    manifest = json.loads(manifest_path.read_text())
    if manifest.get("format") != FORMAT or manifest.get("format_version") not in FORMAT_VERSIONS:
        raise DatasetError(
            f"{manifest_path}: format {manifest.get('format')!r} version "
            f"{manifest.get('format_version')!r}; this trainer reads {FORMAT} {FORMAT_VERSIONS}"
        )
    files = manifest["files"]
    arrays = {}
    for key in ("points", "covariance", "hessian_covariance", "samples"):
        path = root / files[key]["file"]
        if not path.is_file():
            raise DatasetError(f"{path}: missing")
        a = np.load(path)
        if list(a.shape) != files[key]["shape"]:
            raise DatasetError(f"{path}: shape {list(a.shape)}, manifest says {files[key]['shape']}")
        arrays[key] = a
    index = json.loads((root / files["index"]).read_text())
    if len(index) != manifest["rows"]:
        raise DatasetError(f"{root}: index.json has {len(index)} rows, manifest {manifest['rows']}")
    for name in ("covariance", "hessian_covariance"):
        if not np.isfinite(arrays[name]).all():
            raise DatasetError(f"{root}: {name}.npy has non-finite entries")
    if not np.isfinite(arrays["points"]).all():
        raise DatasetError(f"{root}: points.npy has non-finite entries")
    return Dataset(index=index, manifest=manifest, root=root, **arrays)


def sampling_weights(covariance_si: np.ndarray, power: float = 1.0) -> np.ndarray:
    """The paper's weighted sampling: a row's weight is its largest |Ȳ_ij| in scaled units (raised
    to `power`; 1 is the paper, 0 uniform), normalised to sum to 1. A row whose label is all zeros
    gets the smallest positive weight, so every row stays reachable."""
    w = np.abs(to_scaled(covariance_si)).reshape(len(covariance_si), -1).max(axis=1)
    positive = w[w > 0]
    floor = positive.min() if positive.size else 1.0
    w = np.where(w > 0, w, floor) ** power
    return w / w.sum()


def augment_yaw(points: np.ndarray, covariance_si: np.ndarray, yaw: np.ndarray):
    """Rotates each scan about the sensor origin's z axis by `yaw` [B] (rad) and transforms its
    label with Ad = blockdiag(R_z, R_z): (points [B, N, 3], covariance [B, 6, 6])."""
    ad = yaw_adjoint(yaw)
    r = ad[:, :3, :3]
    rotated = np.einsum("bij,bnj->bni", r, points.astype(np.float64)).astype(np.float32)
    return rotated, rotate_covariance(covariance_si, ad)


def batch_tensors(points, covariance_si, device):
    """(points, Ȳ scaled, Ȳ_reg scaled) as tensors for the loss."""
    cov = to_scaled(covariance_si)
    cov_reg = to_scaled(regularize(covariance_si))
    return (
        torch.as_tensor(points, dtype=torch.float32, device=device),
        torch.as_tensor(cov, dtype=torch.float32, device=device),
        torch.as_tensor(cov_reg, dtype=torch.float64, device=device),
    )
