"""Tests of the card's "Sim-to-real: Hessian scale" section: the one-s fit and the per-frame best
scales recover a known scale k of samples drawn from N(0, k·C); frames with < 2 inliers are
skipped and counted; the section (with its real/sim sentence) is in models/README.md and
metrics.json; two held-out sets for one scenario (riverside02, nuscenes_keyframes) are each
evaluated and shown under their own sequence name, in the card and in metrics.json.

No training: the runs are the committed linear.onnx fixture (N = 256) with a hand-written
training.json; datasets are tests/synthetic.py exports with their samples redrawn.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import synthetic
from scancov_train import calibrate as cal
from scancov_train import card
from scancov_train import covariance as cv
from scancov_train import dataset as ds
from scancov_train import fixtures as fx
from scancov_train import metrics
from test_training import make_dataset, random_spd

torch.set_num_threads(1)

LINEAR = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "models" / "linear.onnx"


def draws(rng, cov, k, n):
    """n samples per frame from N(0, k·C_m) [M, n, 6]."""
    chol = np.linalg.cholesky(k * cov)
    return np.einsum("mij,msj->msi", chol, rng.standard_normal((len(cov), n, 6)))


def test_fit_recovers_known_scale_and_per_frame_matches_fit_scale():
    """Samples from N(0, k·C) with C ≫ Λ: the one-s fit and the per-frame median ≈ k for each
    shape (hessian C, self-hessian C/4 ⇒ 4k); one frame's vectorised best scale equals
    calibrate.fit_scale on that frame alone; a frame with one inlier is skipped and counted, and
    the per-frame scale is the minimum of that frame's inlier NLL."""
    rng = np.random.default_rng(7)
    m, n, k = 40, 30, 5.0
    c = random_spd(rng, m, low=1e-3, high=1e-1)
    samples = draws(rng, c, k, n)
    inliers = np.ones((m, n), dtype=bool)
    inliers[0, 1:] = False  # one inlier sample: no per-frame fit
    inliers[1, :] = False  # none at all
    data = make_dataset(c, hess=c, self_hess=c / 4.0, samples=samples, inliers=inliers)
    out = metrics.hessian_scale(data)
    assert out["frames"] == m and out["inlier_frames"] == m - 1 and out["skipped_frames"] == 2
    assert set(out["estimates"]) == {"scaled hessian", "scaled self-hessian"}  # no prior file
    h, self_h = out["estimates"]["scaled hessian"], out["estimates"]["scaled self-hessian"]
    assert h["s"] == pytest.approx(k, rel=0.05)
    assert h["s"] == pytest.approx(cal.fit_scale(c, data), rel=1e-12)
    assert self_h["s"] == pytest.approx(4 * k, rel=0.05)
    assert h["frames_fitted"] == m - 2 and h["at_bound"] == 0
    assert h["median"] == pytest.approx(k, rel=0.1)
    assert h["p10"] < h["median"] < h["p90"]
    assert self_h["median"] == pytest.approx(4 * h["median"], rel=1e-3)

    per = metrics.frame_best_scales(c, data)
    assert np.isnan(per[:2]).all() and np.isfinite(per[2:]).all()
    for i in (2, 17):
        one = data.rows([i])
        assert per[i] == pytest.approx(cal.fit_scale(c[[i]], one), rel=1e-9)
        f = lambda t: cal.inlier_nll(cv.regularize(t * c[[i]]), one)  # noqa: E731
        assert f(per[i]) <= min(f(per[i] * 1.01), f(per[i] / 1.01))


def test_floor_matters_and_tiny_errors_hit_the_bound():
    """With C comparable to Λ the fit still recovers k (closed form ξᵀC⁻¹ξ/6 would not); errors
    far inside Λ drive the per-frame scale to the lower search bound, counted as at_bound."""
    rng = np.random.default_rng(3)
    m, n, k = 20, 50, 8.0
    floor = np.diag(cv.FLOOR_SI)
    c = np.broadcast_to(floor, (m, 6, 6)).copy()
    xi = draws(rng, c * k + floor, 1.0, n)  # Σ = k·C + Λ exactly
    got = metrics.scale_summary(c, make_dataset(c, hess=c, samples=xi))
    assert got["s"] == pytest.approx(k, rel=0.1) and got["median"] == pytest.approx(k, rel=0.2)
    tiny = metrics.scale_summary(c, make_dataset(c, hess=c, samples=xi * 1e-3))
    assert tiny["at_bound"] == m and tiny["median"] == pytest.approx(10.0 ** cal.LOG_RANGE[0])


def redraw(root: Path, k: float, seed: int) -> None:
    """Replaces a synthetic export's hessian_covariance with a random SPD C (≫ Λ) and every stored
    sample with a draw from N(0, k·C) (padding and inlier flags kept)."""
    rng = np.random.default_rng(seed)
    samples = np.load(root / "samples.npy")
    m, s, _ = samples.shape
    c = random_spd(rng, m, low=1e-3, high=1e-1)
    new = draws(rng, c, k, s)
    np.save(root / "samples.npy", np.where(np.isnan(samples), np.nan, new))
    np.save(root / "hessian_covariance.npy", c)


def rename_sequence(root: Path, name: str) -> None:
    """Renames a synthetic export's one sequence (index.json and manifest) to `name`."""
    index = json.loads((root / "index.json").read_text())
    for e in index:
        e["sequence"] = f"seq/{name}"
    (root / "index.json").write_text(json.dumps(index))
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["sequences"] = [{**q, "name": name, "dir": f"seq/{name}"} for q in manifest["sequences"]]
    (root / "manifest.json").write_text(json.dumps(manifest))


def fake_run(run: Path) -> None:
    """A run directory the card accepts without training: the linear fixture and a training.json."""
    run.mkdir(parents=True)
    shutil.copyfile(LINEAR, run / "model.onnx")
    record = {"history": [{"val_inlier_nll": 1.0}], "best_epoch": 0,
              "config": {"loss": "mixture", "prior": "none"}, "train_seconds": 1.0,
              "export": {"sha256": "0" * 64, "size_bytes": LINEAR.stat().st_size}}
    (run / "training.json").write_text(json.dumps(record))


def test_card_has_the_hessian_scale_section(tmp_path):
    """card() writes the section with one row per dataset (simulated train and test splits, the
    held-out one named by its sequence) and the real/sim sentence from the numbers; metrics.json
    has the same numbers under hessian_scale; on the train split s_H is the baseline's scale."""
    n = fx.LINEAR_NUM_POINTS
    splits = ["train"] * 10 + ["test"] * 6 + ["val"] * 2
    sim, real = tmp_path / "sim", tmp_path / "real"
    synthetic.write_dataset(sim, rows=18, n=n, samples=30, splits=splits, seed=0)
    synthetic.write_dataset(real, rows=8, n=n, samples=30, splits=["test"] * 8, seed=1)
    redraw(sim, 2.0, seed=10)
    redraw(real, 50.0, seed=11)
    fake_run(tmp_path / "runs" / "slam-pointnet")
    times = tmp_path / "times"
    times.mkdir()
    (times / "train").write_text("1")
    recipe = {"worlds": "w", "seeds": "1", "frames": 10, "stride": 1, "samples": 30,
              "num_points": n, "voxel": 0.0, "max_range": 50, "sampling": "fps", "epochs": 1,
              "weight_power": 0, "loss": "mixture", "archs": "pointnet", "device": "cpu"}
    models = tmp_path / "models"
    summary = card.card(tmp_path / "runs", {"slam": sim}, "best", models, times, recipe,
                        heldout={"slam": real})
    sec = summary["scenarios"]["slam"]["hessian_scale"]
    assert [r["dataset"] for r in sec["rows"]] == ["simulated train split", "simulated test split", "s"]
    assert [r["frames"] for r in sec["rows"]] == [10, 6, 8]
    h = card.BASELINE_LABEL["scaled hessian"]
    train_row, test_row, real_row = sec["rows"]
    assert train_row["estimates"][h]["s"] == pytest.approx(
        summary["scenarios"]["slam"]["table"]["baseline_scales"][h], rel=1e-12)
    assert test_row["estimates"][h]["s"] == pytest.approx(2.0, rel=0.15)
    assert real_row["estimates"][h]["s"] == pytest.approx(50.0, rel=0.15)
    assert set(real_row["estimates"]) == {card.BASELINE_LABEL[k] for k in metrics.SCALE_SHAPES}
    ratio = real_row["estimates"][h]["s"] / test_row["estimates"][h]["s"]
    assert ratio == pytest.approx(25.0, rel=0.25)
    (sentence,) = sec["sentences"]
    assert sentence.startswith(f"s's Hessian scale is {ratio:.3g}× the simulated test split's")

    text = (models / "README.md").read_text()
    assert "## Sim-to-real: Hessian scale" in text and sentence in text
    assert "| simulated test split | 6 |" in text and "| s | 8 |" in text
    stored = json.loads((models / "metrics.json").read_text())
    got = stored["scenarios"]["slam"]["hessian_scale"]["rows"][2]["estimates"][h]
    assert got["s"] == pytest.approx(real_row["estimates"][h]["s"])
    assert set(got) >= {"s", "median", "p10", "p90", "frames_fitted"}

    # two held-out datasets for one scenario (as --heldout slam=… twice): each under its own
    # sequence name, with its own numbers, in the card text and metrics.json
    river, nus = tmp_path / "riverside", tmp_path / "nuscenes"
    synthetic.write_dataset(river, rows=8, n=n, samples=30, splits=["test"] * 8, seed=1)
    synthetic.write_dataset(nus, rows=5, n=n, samples=30, splits=["test"] * 5, seed=2)
    redraw(river, 50.0, seed=11)
    redraw(nus, 400.0, seed=12)
    rename_sequence(river, "riverside02")
    rename_sequence(nus, "nuscenes_keyframes")
    summary = card.card(tmp_path / "runs", {"slam": sim}, "best", models, times,
                        recipe | {"real_sets": "riverside02:125..166 nuscenes_keyframes:0..39",
                                  "real_stride": 1},
                        heldout={"slam": [river, nus]})
    s = summary["scenarios"]["slam"]
    assert list(s["heldout"]) == ["riverside02", "nuscenes_keyframes"]
    r_tab, n_tab = s["heldout"]["riverside02"], s["heldout"]["nuscenes_keyframes"]
    assert (r_tab["test_rows"], n_tab["test_rows"]) == (8, 5)
    assert r_tab["dataset"] == str(river) and n_tab["dataset"] == str(nus)
    assert set(r_tab["rows"]) == set(n_tab["rows"]) >= {"PointNet", h}
    assert r_tab["rows"]["PointNet"]["inlier_nll"] != n_tab["rows"]["PointNet"]["inlier_nll"]
    for tab in (r_tab, n_tab):  # each set's coverage interval from its own frame count
        row = tab["rows"]["PointNet"]
        assert row["coverage95_ci"] == pytest.approx(metrics.wilson(row["coverage95"],
                                                                    row["inlier_frames"]))
    sec = s["hessian_scale"]
    assert [r["dataset"] for r in sec["rows"]] == [
        "simulated train split", "simulated test split", "riverside02", "nuscenes_keyframes"]
    r_s, n_s = (r["estimates"][h]["s"] for r in sec["rows"][2:])
    assert r_s == pytest.approx(50.0, rel=0.15) and n_s == pytest.approx(400.0, rel=0.15)
    assert len(sec["sentences"]) == 2
    assert sec["sentences"][0].startswith("riverside02's Hessian scale is")
    assert sec["sentences"][1].startswith("nuscenes_keyframes's Hessian scale is")

    text = (models / "README.md").read_text()
    assert "#### slam on real data never trained on: riverside02 (8 labelled scans)" in text
    assert "#### slam on real data never trained on: nuscenes_keyframes (5 labelled scans)" in text
    assert "riverside02 frames 125..166, nuscenes_keyframes frames 0..39, every 1th" in text
    assert "| riverside02 | 8 |" in text and "| nuscenes_keyframes | 5 |" in text
    for tab in (r_tab, n_tab):
        assert card.markdown_table(tab) in text and card.coverage_line(tab) in text
    assert all(x in text for x in sec["sentences"])
    stored = json.loads((models / "metrics.json").read_text())["scenarios"]["slam"]
    assert list(stored["heldout"]) == ["riverside02", "nuscenes_keyframes"]
    for name, tab in (("riverside02", r_tab), ("nuscenes_keyframes", n_tab)):
        got = stored["heldout"][name]
        assert got["name"] == name and got["test_rows"] == tab["test_rows"]
        assert got["rows"]["PointNet"]["inlier_nll"] == pytest.approx(
            tab["rows"]["PointNet"]["inlier_nll"])
        assert got["rows"]["PointNet"]["coverage95_ci"] == pytest.approx(
            tab["rows"]["PointNet"]["coverage95_ci"])
    assert [r["dataset"] for r in stored["hessian_scale"]["rows"][2:]] == [
        "riverside02", "nuscenes_keyframes"]

    # the CLI: --heldout repeated for one scenario reaches card() as that scenario's list
    from scancov_train.__main__ import main
    main(["card", "--runs", str(tmp_path / "runs"), "--scenario", f"slam={sim}",
          "--heldout", f"slam={river}", "--heldout", f"slam={nus}", "--models", str(models),
          "--times", str(times), "--recipe", json.dumps(recipe)])
    stored = json.loads((models / "metrics.json").read_text())["scenarios"]["slam"]
    assert list(stored["heldout"]) == ["riverside02", "nuscenes_keyframes"]
    assert stored["heldout"]["nuscenes_keyframes"]["dataset"] == str(nus)

    # without a held-out dataset: the simulated rows only, and the card says there is no ratio
    summary = card.card(tmp_path / "runs", {"slam": sim}, "best", models, times, recipe)
    assert len(summary["scenarios"]["slam"]["hessian_scale"]["rows"]) == 2
    assert "no real/sim ratio" in (models / "README.md").read_text().replace("\n", " ")


def test_cli_prints_the_measurement_of_each_dataset_and_refuses_bad_arguments(tmp_path, capsys):
    """`python -m scancov_train hessian-scale --data NAME=DIR`: the JSON is metrics.hessian_scale
    of each dataset under its name, the table has a row per dataset; a malformed --data or a
    directory that is not an export is one error line and exit 2."""
    from scancov_train.__main__ import main

    a, b = tmp_path / "a", tmp_path / "b"
    synthetic.write_dataset(a, rows=12, seed=1)
    synthetic.write_dataset(b, rows=9, seed=2)
    assert main(["hessian-scale", "--data", f"flat={a}", "--data", f"rough={b}", "--json"]) is None
    out = json.loads(capsys.readouterr().out)
    assert list(out) == ["flat", "rough"]
    assert out["flat"] == json.loads(json.dumps(metrics.hessian_scale(ds.load(a))))
    assert out["rough"]["frames"] == 9
    assert main(["hessian-scale", "--data", f"flat={a}"]) is None
    table = capsys.readouterr().out.splitlines()
    assert len(table) == 3 and table[2].startswith("| flat | 12 | ")
    assert main(["hessian-scale", "--data", str(a)]) == 2
    assert "NAME=DATASET_DIR" in capsys.readouterr().err
    assert main(["hessian-scale", "--data", f"x={tmp_path / 'missing'}"]) == 2
    assert "error:" in capsys.readouterr().err
