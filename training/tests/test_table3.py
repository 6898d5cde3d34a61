"""Table III from evaluation results: rows in DESIGN §4's order, improvements by the evaluation's
definition, NEES outside its bounds flagged."""

import json

from scancov_train import table3


def _run(name, ape, rpe, nees=None, gated=None, outlier_gated=None):
    return {
        "name": name,
        "windows": {"mean_ape_translation_rmse": ape, "mean_rpe_translation_rmse": rpe},
        "mean_nis": None if name == "odometry" else 5.0,
        "gated_frames": gated,
        "outlier_gated_frames": outlier_gated,
        "measurement_nees": nees,
    }


def test_rows_improvements_and_flags(tmp_path):
    inside = {"mean": 6.1, "lower": 5.2, "upper": 6.9, "frames": 100}
    outside = {"mean": 300.0, "lower": 5.2, "upper": 6.9, "frames": 100}
    result = {
        "frames": 1000,
        "window": 200,
        "runs": [
            _run("odometry", 2.0, 0.2),
            _run("per_frame", 0.9, 0.09, inside, 3),
            _run("per_frame_p_gated", 0.8, 0.1, inside, 5, 2),
            _run("per_frame_hessian", 1.2, 0.1, outside, 1),
            _run("fixed", 1.0, 0.1, outside, 0),
        ],
    }
    path = tmp_path / "r.json"
    path.write_text(json.dumps(result))
    out = tmp_path / "T.md"
    rows = table3.write({"mixed-3": path}, out, "## T")
    assert [r["run"] for r in rows] == [
        "odometry", "fixed", "per_frame", "per_frame_p_gated", "per_frame_hessian"]
    by = {r["run"]: r for r in rows}
    assert abs(by["per_frame"]["vs_fixed"][0] - 10.0) < 1e-9
    assert abs(by["per_frame"]["vs_fixed"][1] - 10.0) < 1e-9
    assert abs(by["per_frame"]["vs_hessian"][0] - 25.0) < 1e-9
    assert abs(by["per_frame_hessian"]["vs_fixed"][0] + 20.0) < 1e-9
    assert "vs_fixed" not in by["fixed"] and "vs_fixed" not in by["odometry"]
    text = out.read_text()
    assert text.startswith("## T\n\n| sequence |")  # no model recorded: no model line
    assert "| mixed-3 | 1000, 200 | `per_frame_p_gated` |" in text
    assert "5 (2)" in text
    assert "300 [5.20, 6.90] ✗" in text and "6.1 [5.20, 6.90] |" in text


def test_the_table_names_the_model_the_results_predicted_with(tmp_path):
    paths = {}
    for name, version, sha in (("a", 3, "e3f1308987ccb06e"), ("b", 3, "e3f1308987ccb06e"),
                               ("c", 2, "0ac61efe30b5aacd")):
        result = {"frames": 10, "window": 5, "runs": [_run("odometry", 1.0, 0.1)],
                  "model": {"name": "slam", "root": "models", "version": version,
                            "sha256": sha}}
        paths[name] = tmp_path / f"{name}.json"
        paths[name].write_text(json.dumps(result))
    out = tmp_path / "T.md"
    table3.write(paths, out, "## T")
    second = out.read_text().split("\n")[2]
    assert second == ("Model: `slam` version 3 (sha256 e3f1308987cc…), "
                      "`slam` version 2 (sha256 0ac61efe30b5…).")
