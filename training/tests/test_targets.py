"""Issue 15's targets in the model card: each measured figure against its threshold, met or missed
and by how much; Table III's rows from table3.write's JSON; the card re-rendered with them."""

import json
import shutil
from pathlib import Path

import pytest

from scancov_train import card, table3, targets

REPO = Path(__file__).resolve().parents[2]


def _row(nll, mix, cov, frames=40, brier=None, const=None, reliability=()):
    return {"inlier_nll": nll, "mixture_nll": mix, "coverage95": cov,
            "coverage95_ci": [cov - 0.1, min(cov + 0.05, 1.0)], "inlier_frames": frames,
            "brier": brier, "brier_constant": const, "reliability": list(reliability)}


def _summary():
    test = {"rows": {
        "PointNet": _row(-20.0, -19.0, 0.995, 120, 0.01, 0.02,
                         [{"bin": [0.0, 0.1], "frames": 100, "mean_p": 0.02, "observed": 0.05},
                          {"bin": [0.1, 0.2], "frames": 20, "mean_p": 0.15, "observed": 0.3},
                          {"bin": [0.2, 0.3], "frames": 0, "mean_p": 0.0, "observed": 0.0}]),
        "constant mean": _row(-14.0, -18.5, 0.9),
        "s·H_self⁻¹ (scan-only)": _row(-10.0, -12.0, 0.9)},
        "by_world": {"open": {"frames": 10, "observed": 0.12, "mean_p": {"PointNet": 0.03}},
                     "urban": {"frames": 10, "observed": 0.01, "mean_p": {"PointNet": 0.02}}}}
    real = {"rows": {"PointNet": _row(-12.0, -11.0, 0.79, 39, 0.012, 0.008),
                     "constant mean": _row(60.0, 3.0, 0.0),
                     "s·H_self⁻¹ (scan-only)": _row(-12.5, -10.0, 1.0)}}
    return {"scenarios": {"localization": {"sha256": "aa" * 32, "table": test,
                                            "heldout": {"nuscenes_keyframes": real}}}}


def _find(recs, target, where, model="localization"):
    hits = [r for r in recs if r["target"].startswith(target) and r["set"] == where
            and r["model"] == model]
    assert len(hits) == 1, (target, where, hits)
    return hits[0]


def test_covariance_targets_met_and_missed_with_margins():
    recs = targets.covariance_targets(_summary())
    sim, real = "simulated test split", "nuscenes_keyframes"
    nll = _find(recs, "inlier NLL", sim)
    assert nll["met"] and nll["margin"] == pytest.approx(6.0)  # the best baseline: −14
    assert "constant mean" in nll["goal"]
    assert _find(recs, "mixture NLL", sim)["margin"] == pytest.approx(0.5)
    # real: the scan-only baseline (−12.5) beats the model's −12.0
    miss = _find(recs, "inlier NLL", real)
    assert miss["met"] is False and miss["margin"] == pytest.approx(-0.5)
    # coverage: above the simulated band's 0.99 top; 0.01 short of the real 0.80
    cov = _find(recs, "95 % coverage", sim)
    assert cov["met"] is False and cov["margin"] == pytest.approx(-0.005)
    cov = _find(recs, "95 % coverage", real)
    assert cov["met"] is False and cov["margin"] == pytest.approx(-0.01)
    assert "39 frames" in cov["measured"]
    assert _find(recs, "p: Brier", sim)["met"] is True
    assert _find(recs, "p: Brier", real)["met"] is False
    # reliability: the populated 0.1–0.2 decile is 0.15 off; the empty one is ignored
    rel = _find(recs, "p: reliability", sim)
    assert rel["met"] is False and rel["margin"] == pytest.approx(-0.05)
    assert "2 populated deciles" in rel["measured"]
    world = _find(recs, "p: mean p per world", sim)
    assert world["met"] is True and world["margin"] == pytest.approx(0.01)
    assert "open" in world["measured"]
    # the real set has no reliability or per-world records
    assert not [r for r in recs if r["set"] == real and r["target"].startswith("p: rel")]


def _t3_rows(tmp_path, sha="aa" * 32):
    def run(name, ape, rpe, nees=None):
        return {"name": name, "mean_nis": 1.0, "gated_frames": 0, "outlier_gated_frames": None,
                "windows": {"mean_ape_translation_rmse": ape, "mean_rpe_translation_rmse": rpe},
                "measurement_nees": nees}

    inside = {"mean": 6.0, "lower": 5.0, "upper": 7.0, "frames": 40}
    paths = {}
    for seq, ours in (("mixed-3", (0.99, 0.0998)), ("riverside02-125-165", (0.5, 0.05))):
        result = {"frames": 100, "window": 20,
                  "model": {"name": "slam", "version": 3, "sha256": sha},
                  "runs": [run("odometry", 2.0, 0.2), run("fixed", 1.0, 0.1, inside),
                           run("per_frame", *ours, inside), run("per_frame_hessian", 0.9, 0.1)]}
        paths[seq] = tmp_path / f"{seq}.json"
        paths[seq].write_text(json.dumps(result))
    out = tmp_path / "TABLE3.md"
    table3.write(paths, out, "## T")
    return json.loads(out.with_suffix(".json").read_text())


def test_table3_json_and_its_targets(tmp_path):
    t3 = _t3_rows(tmp_path)
    assert t3["models"] == [{"name": "slam", "version": 3, "sha256": "aa" * 32}]
    assert {r["run"] for r in t3["rows"]} == {"odometry", "fixed", "per_frame",
                                              "per_frame_hessian"}
    recs = targets.table3_targets(t3)
    model = "Table III `per_frame`"
    gain = _find(recs, "beats EKF fixed", "mixed-3", model)
    assert gain["met"] is False and gain["margin"] == pytest.approx(0.2 - 3.0)  # +1 % / +0.2 %
    assert _find(recs, "no worse than −1 %", "mixed-3", model)["met"] is True
    # per-frame 0.99 vs the Hessian's 0.9: worse
    assert _find(recs, "beats EKF per-frame scaled Hessian", "mixed-3", model)["met"] is False
    assert _find(recs, "mean measurement NEES", "mixed-3", model)["met"] is True
    # the ≥ 3 % gain is a target on the simulated sequences only
    assert not [r for r in recs if r["set"].startswith("riverside")
                and r["target"].startswith("beats EKF fixed")]
    assert _find(recs, "beats EKF per-frame scaled Hessian", "riverside02-125-165", model)["met"]


@pytest.fixture
def repo_models(tmp_path):
    """A copy of the shipped card's summary (models/metrics.json) and nothing else."""
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(REPO / "models" / "metrics.json", models / "metrics.json")
    return models


def test_render_card_adds_the_targets_and_names_what_is_missing(repo_models, tmp_path):
    out = card.render_card(repo_models)
    text = out.read_text()
    assert "## Targets (issue 15), as measured" in text
    assert "Table III is not in this card" in text
    assert "The loss ablation is not in this card" in text
    summary = json.loads((repo_models / "metrics.json").read_text())
    n = len(targets.check(summary))
    assert f" of {n} met" in text
    # the rest of the card is what `card` renders from the same summary
    assert text.split("## Data", 1)[1] == card.render(summary).split("## Data", 1)[1]

    # a Table III measured with a model the card does not ship is named as such
    t3 = _t3_rows(tmp_path, sha="bb" * 32)
    (repo_models / "TABLE3.json").write_text(json.dumps(t3))
    text = card.render_card(repo_models).read_text()
    assert "not a model this card ships" in text
    assert "| Table III `per_frame` | mixed-3 |" in text
    assert f" of {n + len(targets.table3_targets(t3))} met" in text


def test_render_card_without_a_summary_says_so(tmp_path):
    with pytest.raises(SystemExit, match="metrics.json"):
        card.render_card(tmp_path)


def test_ablation_lines_flag_a_val_choice_that_is_not_the_shipped_loss():
    rows = {"PointNet, mixture": {"inlier_nll": -13.0, "coverage95": 0.84},
            "PointNet, gaussian": {"inlier_nll": -9.8, "coverage95": 0.55}}
    ablation = {"scenarios": {
        "slam": {"chosen_on_val": "PointNet, gaussian",
                 "val_inlier_nll": {"PointNet, mixture": -16.5, "PointNet, gaussian": -19.7},
                 "tables": {"nuscenes_keyframes": {
                     "rows": rows, "verdict": {"best_learned": "PointNet, mixture"}}}},
        "localization": {"chosen_on_val": "PointNet, mixture",
                         "val_inlier_nll": {"PointNet, mixture": -25.5},
                         "tables": {}}}}
    slam, loc = targets.ablation_lines(ablation, "mixture")
    assert "not the shipped loss, mixture" in slam
    assert "lowest inlier NLL PointNet, mixture (-13" in slam
    assert "mixture 0.84, gaussian 0.55" in slam
    assert "not the shipped loss" not in loc
