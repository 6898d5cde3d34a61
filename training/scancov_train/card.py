"""Evaluation of exported models on a dataset's test split (Table II), shipping the chosen model
into the repository layout, and the model card `models/README.md`.

The learned rows are computed from the exported `model.onnx` run in onnxruntime — the artefact the
server serves — with Σ = L Lᵀ + 1e-12·I in float64, as the server forms it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import onnxruntime as ort

from . import dataset as ds
from . import metrics

SERVER_EPSILON = 1e-12
ARCH_LABEL = {"pointnet2": "PointNet++", "pointnet": "PointNet"}
COLUMNS = [
    ("kl", "KL", "{:.3g}"),
    ("kl_t", "KL trans", "{:.3g}"),
    ("kl_r", "KL rot", "{:.3g}"),
    ("mae_xx", "MAE σ²x (m²)", "{:.3g}"),
    ("mae_yy", "MAE σ²y (m²)", "{:.3g}"),
    ("mae_yawyaw", "MAE σ²yaw (rad²)", "{:.3g}"),
    ("nll", "NLL", "{:.3g}"),
    ("coverage95", "in 95% ellipsoid", "{:.2f}"),
]


def onnx_covariances(model_path, points: np.ndarray, batch_size=64) -> np.ndarray:
    """Σ (SI, float64 [M, 6, 6]) of an exported model on preprocessed points, as the server."""
    session = ort.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
    out = []
    for start in range(0, len(points), batch_size):
        l = session.run(["cholesky"], {"points": points[start : start + batch_size]})[0]
        l = l.astype(np.float64)
        out.append(l @ np.swapaxes(l, -1, -2) + SERVER_EPSILON * np.eye(6))
    return np.concatenate(out) if out else np.zeros((0, 6, 6))


def scenario_table(data_dir, runs: dict[str, Path], heldout_dir=None) -> dict:
    """Table II on the test split of one dataset — or, with `heldout_dir`, on every row of that
    other dataset (data never trained on) — for each run's exported model and the baselines,
    whose mean and Hessian scale always come from `data_dir`'s train split."""
    data = ds.load(data_dir)
    train, test = data.subset("train"), data.subset("test")
    if heldout_dir is not None:
        test = ds.load(heldout_dir)
        if test.manifest["preprocess"] != data.manifest["preprocess"]:
            raise SystemExit(f"{heldout_dir}: preprocessed differently from {data_dir}")
    preds = {ARCH_LABEL.get(a, a): onnx_covariances(Path(r) / "model.onnx", test.points)
             for a, r in runs.items()}
    preds.update(metrics.baselines(train, test))
    rows = {name: metrics.covariance_metrics(p, test) for name, p in preds.items()}
    # The same per test sequence (KL and 95% coverage), to show where each method wins.
    names = np.array([Path(e["sequence"]).name for e in test.index])
    by_sequence = {}
    for seq in dict.fromkeys(names):
        keep = np.flatnonzero(names == seq)
        sub = ds.Dataset(test.points[keep], test.covariance[keep], test.hessian_covariance[keep],
                         test.samples[keep], [test.index[i] for i in keep], test.manifest, test.root)
        by_sequence[seq] = {n: {k: v for k, v in metrics.covariance_metrics(p[keep], sub).items()
                                if k in ("kl", "coverage95")} for n, p in preds.items()}
    return {"test_rows": len(test), "train_rows": len(train), "rows": rows,
            "by_sequence": by_sequence}


def markdown_table(table: dict) -> str:
    head = "| method | " + " | ".join(c[1] for c in COLUMNS) + " |"
    rule = "|---|" + "---|" * len(COLUMNS)
    lines = [head, rule]
    for name, row in table["rows"].items():
        cells = [fmt.format(row[key]) for key, _, fmt in COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sequence_table(table: dict) -> str:
    """KL (and 95% coverage) per test sequence and method."""
    methods = list(table["rows"])
    lines = ["| test sequence | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for seq, row in table["by_sequence"].items():
        cells = [f"{row[m]['kl']:.3g} ({row[m]['coverage95']:.2f})" for m in methods]
        lines.append(f"| {seq} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _best_val_kl(run: Path) -> float:
    record = json.loads((run / "training.json").read_text())
    return min(h["val_kl"] for h in record["history"])


def ship(run: Path, models: Path, scenario: str) -> Path:
    """Copies run/model.onnx (and its training.json) to models/<scenario>/1/, atomically."""
    dest = models / scenario / "1"
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "training.json", dest / "training.json")
    tmp = dest / ".model.onnx.partial"
    shutil.copyfile(run / "model.onnx", tmp)
    tmp.replace(dest / "model.onnx")
    return dest / "model.onnx"


def card(runs_root: Path, scenarios: dict[str, Path], ship_arch: str, models: Path,
         times: Path, recipe: dict, heldout: dict[str, Path] | None = None) -> dict:
    """Evaluates every run under runs_root/<scenario>-<arch>/, ships one per scenario (`best`:
    the lower best validation KL — chosen on val, never on test), writes models/README.md and
    models/metrics.json, and returns the summary."""
    summary = {"recipe": recipe, "scenarios": {}, "times_s": {}}
    for f in sorted(Path(times).glob("*")):
        summary["times_s"][f.name] = int(f.read_text().strip() or 0)
    for scenario, data_dir in scenarios.items():
        runs = {p.name.split("-", 1)[1]: p for p in sorted(runs_root.glob(f"{scenario}-*"))
                if (p / "model.onnx").exists()}
        if not runs:
            raise SystemExit(f"no trained runs for {scenario} under {runs_root}")
        table = scenario_table(data_dir, runs)
        real = None
        if heldout and scenario in heldout:
            real = scenario_table(data_dir, runs, heldout[scenario])
            real["dataset"] = str(heldout[scenario])
        if ship_arch == "best":
            chosen = min(runs, key=lambda a: _best_val_kl(runs[a]))
        elif ship_arch in runs:
            chosen = ship_arch
        else:
            raise SystemExit(f"--ship {ship_arch}: no such run for {scenario} ({', '.join(runs)})")
        path = ship(runs[chosen], models, scenario)
        records = {a: json.loads((r / "training.json").read_text()) for a, r in runs.items()}
        manifest = json.loads((Path(data_dir) / "manifest.json").read_text())
        summary["scenarios"][scenario] = {
            "shipped": chosen,
            "model": str(path),
            "sha256": records[chosen]["export"]["sha256"],
            "size_bytes": records[chosen]["export"]["size_bytes"],
            "table": table,
            "heldout": real,
            "training": {
                a: {
                    "epochs": len(r["history"]),
                    "best_epoch": r["best_epoch"],
                    "best_val_kl": min(h["val_kl"] for h in r["history"]),
                    "train_seconds": r["train_seconds"],
                    "parameters": r.get("parameters"),
                    "config": r["config"],
                }
                for a, r in records.items()
            },
            "dataset": {
                "rows": manifest["rows"],
                "splits": manifest["splits"],
                "preprocess": manifest["preprocess"],
                "label_spec": manifest["label_specs"][0]["spec"],
                "sequences": [s["name"] for s in manifest["sequences"]],
            },
        }
    (models / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    (models / "README.md").write_text(render(summary))
    return summary


def render(summary: dict) -> str:
    r = summary["recipe"]
    t = summary["times_s"]
    lines = [
        "# scancov default models",
        "",
        "Written by `make default-models` (`training/default_models.sh`); do not edit by hand —",
        "rerun it. Machine-readable: `models/metrics.json`; per model: `<scenario>/1/training.json`.",
        "",
        "| model | arch | file | size | sha256 |",
        "|---|---|---|---|---|",
    ]
    for scenario, s in summary["scenarios"].items():
        lines.append(f"| `{scenario}` version 1 | {ARCH_LABEL.get(s['shipped'], s['shipped'])} | "
                     f"`models/{scenario}/1/model.onnx` | {s['size_bytes'] / 1e6:.2f} MB | "
                     f"`{s['sha256'][:16]}…` |")
    lines += [
        "",
        "**These are small models trained on simulated data only**, with a recipe much cheaper",
        "than the paper's so that it runs in under 2 hours on 2 CPU cores. Treat their covariances",
        "as a starting point for your own sensor: label your sequences (`scancov label`), export",
        "(`scancov export`) and train (`python -m scancov_train train`) with the full defaults.",
        "",
        "## Data",
        "",
        f"- Sequences: `scancov simulate` worlds {r['worlds']} × seeds {r['seeds']}, "
        f"{r['frames']} frames each (10 Hz, the default 64-beam sensor).",
        f"- Labels: every {r['stride']}th frame, **n = {r['samples']}** Monte Carlo ICP runs per frame "
        "(paper and `scancov label` default: 100), the LabelSpec defaults otherwise (DESIGN §4).",
        f"- Preprocessing: range ≤ {r['max_range']} m, {r['voxel']} m voxel, "
        f"**N = {r['num_points']}** points by {r['sampling']} sampling.",
        *([f"- Real data (evaluation only): riverside02 frames {r['real_frames']} every "
           f"{r['real_stride']}th, labelled with the same n and LabelSpec."]
          if r.get("real_frames") else []),
        "- Split: each sequence 70/20/10 into consecutive train/test/val (`scancov export`). The",
        "  tables below are on the **test** split; the shipped arch is chosen on **val**.",
        "",
        "## Training",
        "",
        "- Loss: 0.01·KL(N(0,Ŷ) ‖ N(0,Ȳ_reg)) + 1.0·Σ Huber(upper triangle of Ŷ − Ȳ), scaled units",
        "  (m, deg), Huber δ = 1.0; random yaw augmentation; Adam, cosine schedule, batch 32, lr 1e-3;",
        f"  **{r['epochs']} epochs** (the trainer's default: 100), device {r['device']}.",
        f"- Sampling: P(row) ∝ (max |Ȳ_ij|)^**{r['weight_power']}** (the paper and the trainer's",
        "  default: 1). The simulated labels span 1e-6 (streets) to 1e4 (open field) in scaled units,",
        "  so with the paper's weights nearly every draw is an open-field or tunnel scan.",
        "",
        "| scenario | arch | rows train/test/val | epochs (best) | best val KL | train time |",
        "|---|---|---|---|---|---|",
    ]
    for scenario, s in summary["scenarios"].items():
        sp = s["dataset"]["splits"]
        for arch, tr in s["training"].items():
            lines.append(f"| {scenario} | {ARCH_LABEL.get(arch, arch)} | {sp['train']}/{sp['test']}/"
                         f"{sp['val']} | {tr['epochs']} ({tr['best_epoch']}) | "
                         f"{tr['best_val_kl']:.3g} | {tr['train_seconds'] / 60:.1f} min |")
    lines += ["", "Wall-clock time of each stage of the last run (seconds, summed over resumed runs):", ""]
    lines += [f"- {k}: {v} s" for k, v in t.items()]
    lines += [
        "",
        "## Test-split metrics (paper Table II)",
        "",
        "KL = KL(N(0,Ŷ_reg) ‖ N(0,Ȳ_reg)), both regularised with diag(1e-6 m² ×3, 1e-8 rad² ×3);",
        "NLL: mean −ln N(ξ_i; 0, Ŷ_reg) of the stored Monte Carlo samples (SI units); the last",
        "column is the fraction of those samples inside Ŷ's 95% ellipsoid (0.95 when calibrated).",
        "Learned rows are the exported ONNX files run in onnxruntime. Baselines: the train split's",
        "mean label for every scan; the raw Censi σ̂²H⁻¹; the same times one factor s fitted on the",
        "train split (definitions in `training/scancov_train/metrics.py`).",
        "",
    ]
    for scenario, s in summary["scenarios"].items():
        tab = s["table"]
        lines += [f"### {scenario} ({tab['test_rows']} test scans)", "", markdown_table(tab), ""]
        lines += [verdict(tab), ""]
        lines += ["KL per test sequence (in parentheses: the fraction of samples inside the 95% "
                  "ellipsoid):", "", sequence_table(tab), ""]
        lines += calibration(tab)
        real = s.get("heldout")
        if real:
            lines += [f"#### {scenario} on real data never trained on: riverside02 "
                      f"({real['test_rows']} labelled scans)", "",
                      "Every labelled riverside02 scan (MulRan, Ouster OS1-64 on a car along a river; FAST-LIO2 keyframes, already downsampled; labelled like the "
                      "training data, see Data; its reference poses are the keyframe poses), the same preprocessing; baselines fitted on the "
                      "simulated train split.", "", markdown_table(real), "", verdict(real), ""]
    return "\n".join(lines) + "\n"


def verdict(table: dict) -> str:
    """One sentence per learned row: does it beat the constant mean and the scaled Hessian on KL."""
    rows = table["rows"]
    mean = rows["constant mean"]["kl"]
    scaled = next(v["kl"] for k, v in rows.items() if k.startswith("scaled hessian"))
    out = []
    for name in ARCH_LABEL.values():
        if name not in rows:
            continue
        kl = rows[name]["kl"]
        out.append(
            f"{name}: KL {kl:.3g} — {'beats' if kl < mean else 'does NOT beat'} the constant mean "
            f"({mean:.3g}) and {'beats' if kl < scaled else 'does NOT beat'} the scaled Hessian "
            f"({scaled:.3g})."
        )
    return " ".join(out)


def calibration(table: dict) -> list[str]:
    """A warning paragraph when a learned row's 95% ellipsoid holds under half the samples."""
    bad = [(n, table["rows"][n]) for n in ARCH_LABEL.values()
           if n in table["rows"] and table["rows"][n]["coverage95"] < 0.5]
    if not bad:
        return []
    held = ", ".join(f"{n} {r['coverage95']:.0%}" for n, r in bad)
    return [
            f"**Overconfident**: the 95% ellipsoid holds only part of the Monte Carlo samples "
            f"({held}). The likely cause: the training KL, "
            "KL(N(0,Ŷ) ‖ N(0,Ȳ)), grows linearly in Ŷ/Ȳ where Ŷ is too large but only "
            "logarithmically where it is too small, and the degenerate labels (tunnels, open "
            "ground) are nearly rank one — large along the unconstrained axis, at the 1e-6 m² / "
            "1e-8 rad² floor across it — so any error in the predicted axis costs more than "
            "predicting small everywhere. Do not fuse these covariances in degenerate scenes "
            "without checking them against your own labels.",
            "",
    ]
