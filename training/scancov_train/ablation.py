"""The loss ablation of `make model-report` (issue 15 item 9, training/model_report.sh): the
shipped recipe trained once per loss (mixture, gaussian, paper), every run scored as the model
card scores it — per frame on the test split and on each held-out real set, beside the same
train-scaled baselines — and written to models/ABLATION.md and models/ablation.json.

The loss is chosen on val, never on test or the real sets: the run with the lowest calibrated
val inlier NLL (`val_calibrated.inlier_nll` in its training.json), one score every loss is
measured by (each run's own epoch selection stays its loss's: val KL for `paper`)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from . import card as cd

# Losses in the order the tables list them (any other loss found is listed after these).
LOSS_ORDER = ("mixture", "gaussian", "paper")


def loss_runs(root: Path, scenario: str) -> dict[str, Path]:
    """The finished runs of one scenario under root/<loss>/<scenario>-<arch>/, keyed by the row
    name "<arch label>, <loss>" — the loss read from the run's own training.json, not the folder."""
    found = []
    for run in sorted(Path(root).glob(f"*/{scenario}-*")):
        if not (run / "model.onnx").exists():
            continue
        record = json.loads((run / "training.json").read_text())
        arch = record["config"]["arch"]
        loss = record["config"]["loss"]
        found.append((loss, f"{cd.ARCH_LABEL.get(arch, arch)}, {loss}", run))
    rank = {loss: i for i, loss in enumerate(LOSS_ORDER)}
    found.sort(key=lambda f: (rank.get(f[0], len(rank)), f[1]))
    names = [name for _, name, _ in found]
    if len(set(names)) != len(names):
        raise SystemExit(f"{root}: two runs of {scenario} with the same arch and loss")
    return {name: run for _, name, run in found}


def val_score(run: Path) -> float:
    """The calibrated val inlier NLL per frame the loss is chosen by (inf when not recorded)."""
    record = json.loads((Path(run) / "training.json").read_text())
    v = (record.get("val_calibrated") or {}).get("inlier_nll")
    return float(v) if v is not None and math.isfinite(v) else math.inf


def verdict(table: dict, learned: list[str]) -> dict:
    """Which learned row has the lowest inlier NLL, the best baseline's, and whether each learned
    row beats every baseline on inlier NLL and on mixture NLL (the issue's first two targets)."""
    rows = table["rows"]
    baselines = [n for n in rows if n not in learned]
    best_base = min(baselines, key=lambda n: rows[n]["inlier_nll"])
    best_base_mix = min(baselines, key=lambda n: rows[n]["mixture_nll"])
    return {
        "best_learned": min(learned, key=lambda n: rows[n]["inlier_nll"]),
        "best_baseline": best_base,
        "best_baseline_mixture": best_base_mix,
        "beats_baselines": {n: rows[n]["inlier_nll"] < rows[best_base]["inlier_nll"]
                            for n in learned},
        "beats_baselines_mixture": {n: rows[n]["mixture_nll"] < rows[best_base_mix]["mixture_nll"]
                                    for n in learned},
    }


def ablation(root: Path, scenarios: dict[str, Path], heldout: dict[str, list[Path]],
             times: Path, recipe: dict) -> dict:
    """Scores every loss run of each scenario on its test split and held-out sets."""
    summary = {"recipe": recipe, "times_s": {}, "scenarios": {}}
    for f in sorted(Path(times).glob("*")):
        summary["times_s"][f.name] = int(f.read_text().strip() or 0)
    for scenario, data_dir in scenarios.items():
        runs = loss_runs(root, scenario)
        if not runs:
            raise SystemExit(f"no trained loss runs for {scenario} under {root}/<loss>/")
        tables = {"test split": cd.scenario_table(data_dir, runs)}
        held = [cd.scenario_table(data_dir, runs, d) for d in heldout.get(scenario, [])]
        for name, t in zip(cd.unique_names([t["name"] for t in held]), held):
            tables[name] = t
        scores = {n: val_score(r) for n, r in runs.items()}
        summary["scenarios"][scenario] = {
            "runs": {n: str(r) for n, r in runs.items()},
            "val_inlier_nll": scores,
            "chosen_on_val": min(scores, key=scores.get),
            "tables": {k: {"rows": t["rows"], "rows_scored": t["test_rows"],
                           "verdict": verdict(t, list(runs))} for k, t in tables.items()},
        }
    return summary


def _nll(v: float) -> str:
    return f"{v:.3g}" if math.isfinite(v) else "—"


def render(summary: dict) -> str:
    r = summary["recipe"]
    lines = ["# Loss ablation (issue 15 item 9)", "",
             "Written by `make model-report` (`training/model_report.sh`); do not edit by hand. "
             "Machine-readable: `models/ablation.json`.", "",
             f"The shipped recipe ({r.get('worlds')}, seeds {r.get('seeds')}, "
             f"{r.get('frames')} frames, every {r.get('stride')}th, n = {r.get('samples')}, "
             f"surface roughness {r.get('surface_roughness')} m; {r.get('archs')}, "
             f"{r.get('epochs')} epochs, prior {r.get('prior')}) trained once per loss. Metrics "
             "as in the model card (`models/README.md`): per frame, the learned rows are the "
             "exported ONNX files, the baselines' scales fitted on the train split by inlier NLL. "
             "The loss is chosen on val by calibrated val inlier NLL, never on test or the "
             "real sets.", ""]
    if summary["times_s"]:
        lines.append("Wall-clock time of `make model-report`'s stages (seconds): " + ", ".join(
            f"{k} {v}" for k, v in summary["times_s"].items()) + ".")
        lines.append("")
    for scenario, s in summary["scenarios"].items():
        lines += [f"## {scenario}", "",
                  "Calibrated val inlier NLL per frame: " + "; ".join(
                      f"{n} {_nll(v)}" for n, v in s["val_inlier_nll"].items())
                  + f" → chosen: **{s['chosen_on_val']}**.", ""]
        for name, t in s["tables"].items():
            v = t["verdict"]
            lines += [f"### {scenario}, {name} ({t['rows_scored']} frames)", "",
                      cd.markdown_table({"rows": t["rows"]}), ""]
            beats = [n for n, ok in v["beats_baselines"].items() if ok]
            beats_mix = [n for n, ok in v["beats_baselines_mixture"].items() if ok]
            lines += [f"Lowest inlier NLL: {v['best_learned']} "
                      f"({_nll(t['rows'][v['best_learned']]['inlier_nll'])}); best baseline "
                      f"{v['best_baseline']} ({_nll(t['rows'][v['best_baseline']]['inlier_nll'])}). "
                      f"Beating every baseline on inlier NLL: {' and '.join(beats) or 'none'}; "
                      f"on mixture NLL: {' and '.join(beats_mix) or 'none'}.", ""]
    return "\n".join(lines)


def write(summary: dict, models: Path) -> None:
    from .train import json_safe

    models = Path(models)
    models.mkdir(parents=True, exist_ok=True)
    (models / "ablation.json").write_text(json.dumps(json_safe(summary), indent=2, allow_nan=False)
                                          + "\n")
    (models / "ABLATION.md").write_text(render(summary))
