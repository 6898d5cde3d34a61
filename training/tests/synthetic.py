"""Small synthetic `scancov export` datasets in format version 3, for the tests (written by hand
from the contract in dataset.py's docstring; never by the code under test)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

SIGMA = [1.0, 1.0, 0.2, np.deg2rad(5.0), np.deg2rad(5.0), np.deg2rad(10.0)]
LABEL_SPEC = {"scenario": "slam", "sigma": SIGMA, "samples": 10}
LABEL_DEFINITIONS = {
    "version": 1,
    "inlier_rule": "test rule: |P_c rho| < 0.5 m and |P_c phi| < 2 deg",
    "degeneracy_ratio": 0.01,
    "converged_translation": 0.5,
    "converged_rotation": float(np.deg2rad(2.0)),
    "self_hessian_rule": "test rule",
    "scan_prior_rule": "test rule: cholesky of a scaled self_hessian_covariance",
}


def frame_data(rng, rows, n, samples, outlier_every=3, spread=0.02):
    """Points and labels with a learnable link: each frame's inlier spread scales with its
    points' mean range; every `outlier_every`-th frame has one far (metres) outlier sample."""
    radius = rng.uniform(5.0, 30.0, size=rows)
    d = rng.standard_normal((rows, n, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    points = (d * radius[:, None, None]).astype(np.float32)
    sd = spread * radius / 15.0
    scale = np.array([1, 1, 1, 0.01, 0.01, 0.01])
    xi = rng.standard_normal((rows, samples, 6)) * scale * sd[:, None, None]
    inliers = np.ones((rows, samples), dtype=np.uint8)
    for m in range(0, rows, outlier_every):
        xi[m, 0] = rng.standard_normal(6) * np.array([2.0, 2.0, 0.4, 0.1, 0.1, 0.2])
        inliers[m, 0] = 0
    return points, xi, inliers


def write_dataset(root, rows=12, n=8, samples=4, pad=2, splits=None, format_version=3, seed=0,
                  label_spec=None, drop=()):
    """Writes a valid format-3 export (or format_version 2's layout, without what 3 added) and
    returns its manifest. Samples are NaN-padded with `pad` extra columns; `drop` names parts to
    leave out: file keys (`inliers`, `self_hessian_covariance`, `scan_prior_cholesky`),
    `outlier_fraction`, `label_definitions`.

    Format 3 also gets the optional `scan_prior_cholesky.npy` <f4 [M, 6, 6]: the lower Cholesky
    factor of 3·self_hessian_covariance (positive diagonal, upper triangle exactly 0)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    points, xi, inl = frame_data(rng, rows, n, samples)
    s = samples + pad
    padded = np.full((rows, s, 6), np.nan)
    padded[:, :samples] = xi
    inliers = np.zeros((rows, s), dtype=np.uint8)
    inliers[:, :samples] = inl
    cov = np.einsum("msi,msj->mij", xi, xi) / max(samples - 1, 1)
    arrays = {
        "points": points,
        "covariance": cov,
        "hessian_covariance": cov * 0.5 + np.eye(6) * 1e-6,
        "samples": padded,
    }
    if format_version >= 3:
        arrays["inliers"] = inliers
        arrays["self_hessian_covariance"] = cov * 2.0 + np.eye(6) * 1e-6
        arrays["scan_prior_cholesky"] = np.linalg.cholesky(
            3.0 * arrays["self_hessian_covariance"]).astype(np.float32)
    files = {}
    for name, a in arrays.items():
        if name in drop:
            continue
        np.save(root / f"{name}.npy", a)
        files[name] = {"file": f"{name}.npy", "dtype": a.dtype.str, "shape": list(a.shape)}
    files["index"] = "index.json"
    if splits is None:
        splits = ["train"] * rows
    index = []
    for i in range(rows):
        e = {"job_id": 1, "sequence": "seq/s", "frame": i, "split": splits[i], "scenario": "slam",
             "sample_count": samples}
        if format_version >= 3 and "outlier_fraction" not in drop:
            e["outlier_fraction"] = 1.0 - inl[i].sum() / samples
        index.append(e)
    (root / "index.json").write_text(json.dumps(index))
    counts = {k: splits.count(k) for k in ("train", "test", "val")}
    manifest = {"format": "scancov-dataset", "format_version": format_version, "rows": rows,
                "splits": counts, "files": files,
                "preprocess": {"num_points": n, "voxel_size": 0.0, "max_range": 50.0,
                               "sampling": "fps", "seed": 0},
                "label_specs": [{"job_ids": [1], "spec": label_spec or LABEL_SPEC}],
                "sequences": [{"name": "s", "dir": "seq/s", "rows": rows}]}
    if format_version >= 3 and "label_definitions" not in drop:
        manifest["label_definitions"] = LABEL_DEFINITIONS
    (root / "manifest.json").write_text(json.dumps(manifest))
    return manifest
