"""The loss ablation of `make model-report`: runs found by the loss in their training.json, every
loss scored beside the card's baselines on the test split and a held-out set, the loss chosen on
val, the verdicts, and the files it writes."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

import synthetic
from scancov_train import ablation as ab
from scancov_train import card
from scancov_train import dataset as ds
from scancov_train import train as tr

torch.set_num_threads(1)

SPLITS = ["train"] * 10 + ["test"] * 2 + ["val"] * 4


def test_verdict_names_the_best_rows_and_who_beats_every_baseline():
    rows = {
        "PointNet, mixture": {"inlier_nll": -12.0, "mixture_nll": -9.0},
        "PointNet, paper": {"inlier_nll": -10.5, "mixture_nll": -6.0},
        "constant mean": {"inlier_nll": -11.0, "mixture_nll": -7.0},
        "s·σ̂²H⁻¹ (post-ICP)": {"inlier_nll": -8.0, "mixture_nll": -8.5},
    }
    v = ab.verdict({"rows": rows}, ["PointNet, mixture", "PointNet, paper"])
    assert v["best_learned"] == "PointNet, mixture"
    assert v["best_baseline"] == "constant mean"
    assert v["best_baseline_mixture"] == "s·σ̂²H⁻¹ (post-ICP)"
    assert v["beats_baselines"] == {"PointNet, mixture": True, "PointNet, paper": False}
    assert v["beats_baselines_mixture"] == {"PointNet, mixture": True, "PointNet, paper": False}


def test_ablation_end_to_end(tmp_path):
    """Three 1-epoch runs (mixture, gaussian, paper; the gaussian one in a folder named for no
    loss) are found by their training.json, listed in LOSS_ORDER, scored on the test split and a
    held-out dataset beside the card's baselines with the same numbers the card computes; the
    loss chosen is the lowest calibrated val inlier NLL; ABLATION.md and strict ablation.json are
    written; a second run of one arch and loss is refused; no runs is an error naming the
    scenario."""
    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=16, n=16, samples=4, splits=SPLITS)
    real = tmp_path / "real"
    synthetic.write_dataset(real, rows=4, n=16, samples=4, seed=5, splits=["test"] * 4)
    root = tmp_path / "ablation"
    folders = {"mixture": "mixture", "gaussian": "something-else", "paper": "paper"}
    for loss, folder in folders.items():
        out = root / folder / "slam-pointnet"
        tr.train(tr.TrainConfig(data=str(data), arch="pointnet", out=str(out), epochs=1,
                                batch_size=4, loss=loss, prior="scan", threads=1),
                 log=lambda _m: None)
    runs = ab.loss_runs(root, "slam")
    assert list(runs) == ["PointNet, mixture", "PointNet, gaussian", "PointNet, paper"]
    assert runs["PointNet, gaussian"].parent.name == "something-else"

    times = tmp_path / "times"
    times.mkdir()
    (times / "train").write_text("7")
    recipe = {"worlds": "w", "seeds": "1", "frames": 10, "stride": 1, "samples": 4,
              "surface_roughness": 0.02, "archs": "pointnet", "epochs": 2, "prior": "scan"}
    summary = ab.ablation(root, {"slam": data}, {"slam": [real]}, times, recipe)
    s = summary["scenarios"]["slam"]
    scores = {n: json.loads((r / "training.json").read_text())["val_calibrated"]["inlier_nll"]
              for n, r in runs.items()}
    assert s["val_inlier_nll"] == pytest.approx(scores)
    assert s["chosen_on_val"] == min(scores, key=scores.get)
    assert list(s["tables"]) == ["test split", card.dataset_name(ds.load(real), "real")]
    direct = card.scenario_table(data, runs)
    test = s["tables"]["test split"]
    assert test["rows_scored"] == 2
    for name in list(runs) + ["constant mean", "scan-only s·P (serving estimate)"]:
        assert test["rows"][name]["inlier_nll"] == pytest.approx(direct["rows"][name]["inlier_nll"])
    held = next(t for k, t in s["tables"].items() if k != "test split")
    assert held["rows_scored"] == 4
    assert set(held["verdict"]["beats_baselines"]) == set(runs)

    models = tmp_path / "models"
    ab.write(summary, models)
    stored = json.loads((models / "ablation.json").read_text(),
                        parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    assert stored["scenarios"]["slam"]["chosen_on_val"] == s["chosen_on_val"]
    text = (models / "ABLATION.md").read_text()
    assert f"chosen: **{s['chosen_on_val']}**" in text
    assert "### slam, test split (2 frames)" in text and "train 7" in text
    for name in runs:
        assert f"| {name} |" in text

    shutil.copytree(root / "paper", root / "paper-again")
    with pytest.raises(SystemExit, match="same arch and loss"):
        ab.loss_runs(root, "slam")
    with pytest.raises(SystemExit, match="localization"):
        ab.ablation(root, {"localization": data}, {}, times, recipe)
