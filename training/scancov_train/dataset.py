"""The training dataset that `scancov export` writes (DESIGN §5), in memory, plus the paper's
weighted sampling and yaw augmentation (§III-C).

Format version 3 (the only one read): `points.npy` <f4 [M, N, 3], `covariance.npy` <f8 [M, 6, 6]
(the Monte Carlo labels Ȳ), `hessian_covariance.npy` <f8 [M, 6, 6] (post-ICP σ̂²H⁻¹),
`self_hessian_covariance.npy` <f8 [M, 6, 6] (the scan-only floored pseudo-inverse H_self⁻¹,
unscaled), `samples.npy` <f8 [M, S, 6] (NaN after each row's sample_count), `inliers.npy` |u1
[M, S] (1 where sample i is an inlier by DESIGN §4's model-free rule, 0 otherwise and in the
padding), `index.json` (per row: sequence, frame, split, scenario, sample_count, outlier_fraction)
and `manifest.json` (with `label_definitions`: the inlier rule the flags were made with).

Optional in format 3 (newer `scancov export`): `scan_prior_cholesky.npy` <f4 [M, 6, 6], the lower
Cholesky factor L_p (positive diagonal) of the scan-only prior P = L_p L_pᵀ (SI: m, rad; ρ then φ;
sensor frame; unscaled — no fitted scale), computed by the same Rust function the server runs at
predict time; described by `manifest["files"]["scan_prior_cholesky"]` and
`manifest["label_definitions"]["scan_prior_rule"]`. Models trained with `--prior scan` take it as
their second input; `require_scan_prior` refuses an export without it.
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
#: The optional scan-prior file (see the module docstring) and how an error names it.
SCAN_PRIOR = "scan_prior_cholesky"
SCAN_PRIOR_FILE = "scan_prior_cholesky.npy"
SCAN_PRIOR_REEXPORT = (f"it has no {SCAN_PRIOR_FILE} (the scan-only prior's Cholesky factor, needed "
                       "by --prior scan and by models that take the prior); re-export it with a "
                       "current `scancov export`")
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
    #: float32 [M, 6, 6], SI, lower Cholesky factor L_p of the scan-only prior P (unscaled), or
    #: None for an export without scan_prior_cholesky.npy.
    scan_prior_cholesky: np.ndarray | None = None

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
            scan_prior_cholesky=(None if self.scan_prior_cholesky is None
                                 else self.scan_prior_cholesky[rows]),
        )

    @property
    def has_scan_prior(self) -> bool:
        return self.scan_prior_cholesky is not None

    @property
    def scan_prior_covariance(self) -> np.ndarray:
        """P = L_p L_pᵀ (SI, float64 [M, 6, 6], unscaled) of scan_prior_cholesky.npy."""
        require_scan_prior(self)
        lp = self.scan_prior_cholesky.astype(np.float64)
        return lp @ np.swapaxes(lp, -1, -2)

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
    prior = _load_scan_prior(root, manifest_path, files, m) if SCAN_PRIOR in files else None
    return Dataset(index=index, manifest=manifest, root=root, inliers=inliers,
                   scan_prior_cholesky=prior, **arrays)


def _load_scan_prior(root: Path, manifest_path: Path, files: dict, rows: int) -> np.ndarray:
    """scan_prior_cholesky.npy, checked: [M, 6, 6], finite, lower-triangular, positive diagonal
    (as float32, what the model's second input takes)."""
    entry = files[SCAN_PRIOR]
    path = root / entry["file"]
    if not path.is_file():
        raise DatasetError(f"{path}: missing ({SCAN_PRIOR_FILE}, listed in {manifest_path}); "
                           "re-export it with a current `scancov export`")
    a = np.load(path)
    if list(a.shape) != entry["shape"] or a.shape != (rows, 6, 6):
        raise DatasetError(f"{path}: shape {list(a.shape)}, manifest says {entry['shape']}, want "
                           f"[{rows}, 6, 6]")
    if not np.issubdtype(a.dtype, np.floating):
        raise DatasetError(f"{path}: dtype {a.dtype}, want float32 (<f4)")
    a = a.astype(np.float32)
    if not np.isfinite(a).all():
        raise DatasetError(f"{path}: non-finite entries")
    upper = np.triu_indices(6, 1)
    bad = np.flatnonzero(np.any(a[:, upper[0], upper[1]] != 0, axis=1))
    if bad.size:
        raise DatasetError(f"{path}: row {bad[0]} is not lower-triangular (want the Cholesky "
                           "factor L_p, not P)")
    bad = np.flatnonzero(np.any(np.diagonal(a, axis1=1, axis2=2) <= 0, axis=1))
    if bad.size:
        raise DatasetError(f"{path}: row {bad[0]} has a diagonal entry ≤ 0 (want a Cholesky "
                           "factor with a positive diagonal)")
    return a


def require_scan_prior(data: "Dataset", why: str = "") -> None:
    """DatasetError (naming scan_prior_cholesky.npy and saying to re-export) when `data` lacks
    the scan prior."""
    if data.scan_prior_cholesky is None:
        raise DatasetError(f"{data.root}: {SCAN_PRIOR_REEXPORT}" + (f" ({why})" if why else ""))


def scan_prior_rule(data: "Dataset") -> str | None:
    """manifest label_definitions.scan_prior_rule (None when the export does not state it)."""
    defs = data.manifest.get("label_definitions") or {}
    rule = defs.get("scan_prior_rule")
    return None if rule is None else str(rule)


#: Added (× the largest diagonal entry, then × 10 per retry) to a rotated prior whose float64
#: Cholesky fails (a numerically singular P).
PRIOR_JITTER = 1e-12


def rotate_prior_cholesky(prior_cholesky: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """The lower Cholesky factor of A P Aᵀ, A = blockdiag(R_z, R_z) (yaw [B], rad), for P = L_p L_pᵀ
    given as L_p [B, 6, 6] (SI): the scan prior of the rotated scan (rotating L_p itself would not
    stay lower-triangular). In float64 (torch.linalg.cholesky_ex), a row that fails retried with a
    tiny jitter (PRIOR_JITTER × its largest diagonal entry, ×10 per retry); float32 out."""
    lp = torch.as_tensor(np.asarray(prior_cholesky), dtype=torch.float64)
    ad = torch.as_tensor(yaw_adjoint(yaw), dtype=torch.float64)
    a = ad @ lp
    p = a @ a.transpose(-1, -2)
    p = 0.5 * (p + p.transpose(-1, -2))
    chol, info = torch.linalg.cholesky_ex(p)
    jitter = PRIOR_JITTER
    eye = torch.eye(6, dtype=torch.float64)
    for _ in range(12):
        bad = info != 0
        if not bool(bad.any()):
            break
        top = torch.diagonal(p[bad], dim1=-2, dim2=-1).amax(-1).clamp(min=1e-300)
        fixed, info_bad = torch.linalg.cholesky_ex(p[bad] + (jitter * top)[:, None, None] * eye)
        chol[bad] = fixed
        info[bad] = info_bad
        jitter *= 10.0
    if bool((info != 0).any()):
        raise ValueError("rotate_prior_cholesky: Cholesky of a rotated scan prior failed even "
                         "with jitter")
    return chol.to(torch.float32).numpy()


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
