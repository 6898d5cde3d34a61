"""`scancov.calibration`'s `baseline_scales`: every model `train` exports carries the baselines'
train-split scales (s_H of s·σ̂²H⁻¹, s of s·H_self⁻¹, s₀ of s·P for `--prior scan`), exactly the
scales of the card's baseline rows, in strict JSON; training.json records them and any fit left
out."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import synthetic
from scancov_train import calibrate as cal
from scancov_train import card
from scancov_train import dataset as ds
from scancov_train import export
from scancov_train import metrics
from scancov_train import train as tr

torch.set_num_threads(1)

SPLITS = ["train"] * 10 + ["test"] * 2 + ["val"] * 4
#: scancov.calibration's keys before baseline_scales (unchanged).
OLD_KEYS = {"s_t", "s_r", "p_logit_offset", "floor", "outlier_covariance", "inlier_rule",
            "fitted_on"}


def strict(text: str):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))


def run(tmp_path, data: Path, prior: str = "none", name: str = "run") -> tuple[dict, dict, Path]:
    """A 2-step training run; (calibration from the model's metadata, training.json, out)."""
    out = tmp_path / "runs" / name
    cfg = tr.TrainConfig(data=str(data), arch="pointnet", out=str(out), epochs=1, batch_size=4,
                         max_steps=2, loss="mixture", prior=prior, threads=1)
    tr.train(cfg, log=lambda _m: None)
    props = {e.key: e.value for e in onnx.load(str(out / "model.onnx")).metadata_props}
    return strict(props["scancov.calibration"]), strict((out / "training.json").read_text()), out


def test_exported_model_carries_the_cards_train_hessian_scale(tmp_path):
    """Without a prior: baseline_scales = {hessian, self_hessian, fitted_on}, hessian equal (1e-9
    relative) to the scale of the card's s·σ̂²H⁻¹ row (card.scenario_table, fitted on the same
    train split), positive, finite and not the val split's fit; the older keys are unchanged;
    training.json has the same scales, nothing omitted."""
    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=16, n=16, samples=4, splits=SPLITS)
    c, stored, out = run(tmp_path, data)
    assert set(c) == OLD_KEYS | {"baseline_scales"}
    assert "val split" in c["fitted_on"]
    b = c["baseline_scales"]
    assert set(b) == {"hessian", "self_hessian", "fitted_on"}
    assert b["fitted_on"] == "train inlier NLL"
    for key in ("hessian", "self_hessian"):
        assert isinstance(b[key], float) and math.isfinite(b[key]) and b[key] > 0, key

    table = card.scenario_table(data, {"pointnet": out})
    card_s = table["baseline_scales"][card.BASELINE_LABEL["scaled hessian"]]
    assert b["hessian"] == pytest.approx(card_s, rel=1e-9)
    assert b["self_hessian"] == pytest.approx(
        table["baseline_scales"][card.BASELINE_LABEL["scaled self-hessian"]], rel=1e-9)
    loaded = ds.load(data)
    train_set, val = loaded.subset("train"), loaded.subset("val")
    assert b["hessian"] == pytest.approx(cal.fit_scale(train_set.hessian_covariance, train_set),
                                         rel=1e-9)
    assert b["hessian"] != pytest.approx(cal.fit_scale(val.hessian_covariance, val), rel=1e-6)
    assert b["hessian"] != pytest.approx(1.0, rel=0.05)  # σ̂²H⁻¹ is half the labels: s_H matters

    assert stored["calibration"] == c
    rec = stored["baseline_scales"]
    assert {k: rec[k] for k in ("hessian", "self_hessian", "fitted_on")} == b
    assert rec["omitted"] == {} and "scan_prior" not in rec
    assert "10 frames, 10 with inliers" in rec["split"]


def test_prior_model_carries_s0_as_scan_prior(tmp_path):
    """With --prior scan: baseline_scales.scan_prior = training.json's prior.s0 = the card's
    "scan-only s·P" scale; hessian as without the prior."""
    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=16, n=16, samples=4, splits=SPLITS)
    c, stored, out = run(tmp_path, data, prior="scan")
    b = c["baseline_scales"]
    assert set(b) == {"hessian", "self_hessian", "scan_prior", "fitted_on"}
    assert b["scan_prior"] == stored["prior"]["s0"] and b["scan_prior"] > 0
    table = card.scenario_table(data, {"pointnet": out})
    for key, name in metrics.BASELINE_SCALE_KEYS.items():
        assert b[key] == pytest.approx(table["baseline_scales"][card.BASELINE_LABEL[name]],
                                       rel=1e-9), key
    assert stored["baseline_scales"]["omitted"] == {}


def test_failed_fit_is_left_out_and_named(tmp_path):
    """A train split without any inlier sample: no scale can be fitted, so baseline_scales holds
    only fitted_on (still strict JSON) and training.json names every omitted key with the reason;
    train_baseline_scales agrees; calibration_record refuses a non-finite or non-positive scale."""
    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=16, n=16, samples=4, splits=SPLITS)
    inl = np.load(data / "inliers.npy")
    index = json.loads((data / "index.json").read_text())
    for i, split in enumerate(SPLITS):
        if split == "train":
            inl[i] = 0
            index[i]["outlier_fraction"] = 1.0
    np.save(data / "inliers.npy", inl)
    (data / "index.json").write_text(json.dumps(index))

    train_set = ds.load(data).subset("train")
    scales, omitted = metrics.train_baseline_scales(train_set, prior=True)
    assert scales == {} and set(omitted) == {"hessian", "self_hessian", "scan_prior"}
    assert all("no inlier sample" in why for why in omitted.values())

    c, stored, _ = run(tmp_path, data)
    assert c["baseline_scales"] == {"fitted_on": "train inlier NLL"}
    assert set(stored["baseline_scales"]["omitted"]) == {"hessian", "self_hessian"}

    for bad in (float("nan"), float("inf"), 0.0, -1.0):
        with pytest.raises(ValueError, match="finite and positive"):
            export.calibration_record(1.0, 1.0, None, None, "", "t", baseline_scales={"hessian": bad})
    ok = export.calibration_record(1.0, 1.0, None, None, "", "t", baseline_scales={"hessian": 2.0})
    assert ok["baseline_scales"] == {"hessian": 2.0, "fitted_on": "train inlier NLL"}
    assert set(export.calibration_record(1.0, 1.0, None, None, "", "t")) == OLD_KEYS
    # a partial train split (one row left with inliers) fits again
    one = replace(train_set, inliers=train_set.inliers.copy())
    one.inliers[0, :2] = True
    assert set(metrics.train_baseline_scales(one)[0]) == {"hessian", "self_hessian"}
