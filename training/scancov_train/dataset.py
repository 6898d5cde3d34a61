"""The training dataset that `scancov export` writes (DESIGN §5), in memory, plus the paper's
weighted sampling and yaw augmentation (§III-C).

Format version 3 (the only one read): `points.npy` <f4 [M, N, 3], `covariance.npy` <f8 [M, 6, 6]
(the Monte Carlo labels Ȳ), `hessian_covariance.npy` <f8 [M, 6, 6] (post-ICP σ̂²H⁻¹),
`self_hessian_covariance.npy` <f8 [M, 6, 6] (the scan-only floored pseudo-inverse H_self⁻¹,
unscaled), `samples.npy` <f8 [M, S, 6] (NaN after each row's sample_count), `inliers.npy` |u1
[M, S] (1 where sample i is an inlier by DESIGN §4's model-free rule, 0 otherwise and in the
padding), `index.json` (per row: sequence, frame, split, scenario, sample_count, outlier_fraction)
and `manifest.json` (with `label_definitions`: the inlier rule the flags were made with).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .covariance import regularize, rotate_covariance, to_scaled, yaw_adjoint

FORMAT = "scancov-dataset"
FORMAT_VERSIONS = (3,)
#: What format 3 added, each with the words an error names it by.
V3_FILES = {
    "inliers": "inliers.npy (per-sample inlier flags, dataset format 3)",
    "self_hessian_covariance": "self_hessian_covariance.npy (scan-only H_self⁻¹ baseline, dataset format 3)",
}
V3_INDEX_FIELDS = {"outlier_fraction": "index.json field outlier_fraction (dataset format 3)"}
V3_MANIFEST_FIELDS = {"label_definitions": "manifest.json field label_definitions (dataset format 3)"}
LABEL_DEFINITION_KEYS = ("version", "inlier_rule", "degeneracy_ratio", "converged_translation",
                         "converged_rotation", "self_hessian_rule")
REEXPORT = "re-export it with this scancov (`scancov export`, dataset format 3)"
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
    inliers: np.ndarray  # bool [M, S], False in the padding
    self_hessian_covariance: np.ndarray  # float64 [M, 6, 6], SI, scan-only H_self⁻¹ (unscaled)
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
        return self.rows(np.flatnonzero(self.splits == split))

    def rows(self, rows) -> "Dataset":
        """The given rows (an index array), in that order."""
        rows = np.asarray(rows, dtype=np.int64)
        return Dataset(
            points=self.points[rows],
            covariance=self.covariance[rows],
            hessian_covariance=self.hessian_covariance[rows],
            samples=self.samples[rows],
            inliers=self.inliers[rows],
            self_hessian_covariance=self.self_hessian_covariance[rows],
            index=[self.index[i] for i in rows],
            manifest=self.manifest,
            root=self.root,
        )

    @property
    def sample_counts(self) -> np.ndarray:
        return np.array([int(e["sample_count"]) for e in self.index], dtype=np.int64)

    @property
    def sample_mask(self) -> np.ndarray:
        """bool [M, S]: True for the stored samples (index < sample_count)."""
        return np.arange(self.samples.shape[1])[None, :] < self.sample_counts[:, None]

    @property
    def inlier_mask(self) -> np.ndarray:
        """bool [M, S]: the inlier samples (DESIGN §4's model-free rule, stored per sample)."""
        return self.inliers & self.sample_mask

    @property
    def outlier_fraction(self) -> np.ndarray:
        """float [M]: 1 − inliers / sample_count per row, from index.json."""
        return np.array([float(e["outlier_fraction"]) for e in self.index], dtype=np.float64)

    def outlier_rate(self) -> float:
        """The pooled fraction of samples that are outliers (the constant p of the two-part
        baselines; NaN without samples)."""
        total = int(self.sample_mask.sum())
        return float(1.0 - self.inlier_mask.sum() / total) if total else float("nan")

    @property
    def label_definitions(self) -> dict:
        return self.manifest["label_definitions"]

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
    """Reads and checks a format-3 export; DatasetError names the first problem (a format-2
    export names what it lacks and says to re-export)."""
    root = Path(root)
    manifest_path = root / "manifest.json"
    if not manifest_path.is_file():
        raise DatasetError(f"{root}: no manifest.json (not a `scancov export` directory)")
    manifest = json.loads(manifest_path.read_text())
    version = manifest.get("format_version")
    if manifest.get("format") != FORMAT or version not in FORMAT_VERSIONS:
        lacks = ""
        if manifest.get("format") == FORMAT and isinstance(version, int) and version < 3:
            lacks = (" — it lacks " + ", ".join([*V3_FILES.values(), *V3_INDEX_FIELDS.values(),
                                                 *V3_MANIFEST_FIELDS.values()]))
        raise DatasetError(
            f"{manifest_path}: format {manifest.get('format')!r} version {version!r}; this "
            f"trainer reads {FORMAT} {FORMAT_VERSIONS}{lacks}; {REEXPORT}"
        )
    for key, what in V3_MANIFEST_FIELDS.items():
        if key not in manifest:
            raise DatasetError(f"{manifest_path}: missing {what}; {REEXPORT}")
    defs = manifest["label_definitions"]
    missing_defs = [k for k in LABEL_DEFINITION_KEYS if not isinstance(defs, dict) or k not in defs]
    if missing_defs:
        raise DatasetError(f"{manifest_path}: label_definitions lacks {', '.join(missing_defs)}; "
                           f"{REEXPORT}")
    files = manifest.get("files", {})
    arrays = {}
    for key in ("points", "covariance", "hessian_covariance", "samples", *V3_FILES):
        what = V3_FILES.get(key, f"{key}.npy")
        if key not in files:
            raise DatasetError(f"{manifest_path}: files has no entry for {what}; {REEXPORT}")
        path = root / files[key]["file"]
        if not path.is_file():
            raise DatasetError(f"{path}: missing ({what})"
                               + (f"; {REEXPORT}" if key in V3_FILES else ""))
        a = np.load(path)
        if list(a.shape) != files[key]["shape"]:
            raise DatasetError(f"{path}: shape {list(a.shape)}, manifest says {files[key]['shape']}")
        arrays[key] = a
    index = json.loads((root / files["index"]).read_text())
    if len(index) != manifest["rows"]:
        raise DatasetError(f"{root}: index.json has {len(index)} rows, manifest {manifest['rows']}")
    for key, what in V3_INDEX_FIELDS.items():
        bad = [i for i, e in enumerate(index) if key not in e]
        if bad:
            raise DatasetError(f"{root}: row {bad[0]} has no {what}; {REEXPORT}")
    for name in ("covariance", "hessian_covariance", "self_hessian_covariance"):
        if not np.isfinite(arrays[name]).all():
            raise DatasetError(f"{root}: {name}.npy has non-finite entries")
    if not np.isfinite(arrays["points"]).all():
        raise DatasetError(f"{root}: points.npy has non-finite entries")
    m, s = arrays["samples"].shape[:2]
    if arrays["inliers"].shape != (m, s) or arrays["inliers"].dtype != np.uint8:
        raise DatasetError(f"{root}: inliers.npy is {arrays['inliers'].dtype} "
                           f"{list(arrays['inliers'].shape)}, want uint8 [{m}, {s}] like samples.npy")
    if np.any(arrays["inliers"] > 1):
        raise DatasetError(f"{root}: inliers.npy holds values other than 0 and 1")
    inliers = arrays.pop("inliers").astype(bool)
    counts = np.array([int(e["sample_count"]) for e in index], dtype=np.int64)
    valid = np.arange(s)[None, :] < counts[:, None]
    if np.any(inliers & ~valid):
        raise DatasetError(f"{root}: inliers.npy flags padding after a row's sample_count")
    for i, e in enumerate(index):
        f = float(e["outlier_fraction"])
        if not 0.0 <= f <= 1.0:
            raise DatasetError(f"{root}: row {i} outlier_fraction {f} is outside [0, 1]")
        if counts[i] and abs(f - (1.0 - inliers[i].sum() / counts[i])) > 1e-6:
            raise DatasetError(f"{root}: row {i} outlier_fraction {f} disagrees with inliers.npy "
                               f"({int(inliers[i].sum())} of {counts[i]} inliers)")
    return Dataset(index=index, manifest=manifest, root=root, inliers=inliers, **arrays)


def sampling_weights(covariance_si: np.ndarray, power: float = 1.0) -> np.ndarray:
    """The paper's weighted sampling: a row's weight is its largest |Ȳ_ij| in scaled units (raised
    to `power`; 1 is the paper, 0 uniform), normalised to sum to 1. A row whose label is all zeros
    gets the smallest positive weight, so every row stays reachable."""
    w = np.abs(to_scaled(covariance_si)).reshape(len(covariance_si), -1).max(axis=1)
    positive = w[w > 0]
    floor = positive.min() if positive.size else 1.0
    w = np.where(w > 0, w, floor) ** power
    return w / w.sum()


def augment_yaw(points: np.ndarray, covariance_si: np.ndarray, yaw: np.ndarray, samples=None):
    """Rotates each scan about the sensor origin's z axis by `yaw` [B] (rad) and transforms its
    label with Ad = blockdiag(R_z, R_z): (points [B, N, 3], covariance [B, 6, 6]); with `samples`
    [B, S, 6] also ξ_i → Ad ξ_i (NaN padding stays NaN): (points, covariance, samples)."""
    ad = yaw_adjoint(yaw)
    r = ad[:, :3, :3]
    rotated = np.einsum("bij,bnj->bni", r, points.astype(np.float64)).astype(np.float32)
    if samples is None:
        return rotated, rotate_covariance(covariance_si, ad)
    return rotated, rotate_covariance(covariance_si, ad), np.einsum("bij,bsj->bsi", ad, samples)


def batch_tensors(points, covariance_si, device):
    """(points, Ȳ scaled, Ȳ_reg scaled) as tensors for the loss."""
    cov = to_scaled(covariance_si)
    cov_reg = to_scaled(regularize(covariance_si))
    return (
        torch.as_tensor(points, dtype=torch.float32, device=device),
        torch.as_tensor(cov, dtype=torch.float32, device=device),
        torch.as_tensor(cov_reg, dtype=torch.float64, device=device),
    )
