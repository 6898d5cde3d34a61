"""Evaluation of exported models on a dataset's test split (DESIGN §4 "Evaluation", with the
paper's Table II columns kept), shipping the chosen model into the repository layout, and the model
card `models/README.md`.

The learned rows are computed from the exported `model.onnx` run in onnxruntime — the artefact the
server serves: C = L Lᵀ in float64 from its `cholesky` output (calibration already folded in), p
from its `outlier_probability` output where it has one; metrics.frame_metrics adds Λ, as the
server does from `scancov.floor`. A model with the second input `scan_prior_cholesky` (trained with
`--prior scan`) is fed the evaluated dataset's `scan_prior_cholesky.npy`, the array the server
computes from the scan at predict time.

The card's "Sim-to-real: Hessian scale" section (`hessian_scale_table`, metrics.json key
`hessian_scale` per scenario) fits, on each evaluated dataset's own frames (simulated train and
test splits, each held-out real dataset), the scale of s·σ̂²H⁻¹, s·P and s·H_self⁻¹ and prints the
real/sim ratio of s_H as computed.

A scenario may have several held-out (real) datasets (`card --heldout NAME=DIR`, repeated; e.g.
riverside02 and nuscenes_keyframes): each is evaluated on its own and shown under its sequence
name from its index.json (`dataset_name`) — its own Table II, 95 % coverage with Wilson
intervals, Hessian-scale row and real/sim sentence; metrics.json `scenarios.<s>.heldout` maps
that name to its table.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import onnxruntime as ort

from . import calibrate
from . import dataset as ds
from . import metrics
from .covariance import OUTLIER_FACTOR, outlier_covariance
from .models import PRIOR_INPUT

ARCH_LABEL = {"pointnet2": "PointNet++", "pointnet": "PointNet"}
BASELINE_LABEL = {"constant mean": "constant mean", "scaled hessian": "s·σ̂²H⁻¹ (post-ICP)",
                  "scaled self-hessian": "s·H_self⁻¹ (scan-only)",
                  "scaled scan prior": "scan-only s·P (serving estimate)"}
COLUMNS = [
    ("inlier_nll", "inlier NLL", "{:.3g}"),
    ("coverage68", "in 68%", "{:.2f}"),
    ("coverage95", "in 95%", "{:.2f}"),
    ("coverage99", "in 99%", "{:.2f}"),
    ("mixture_nll", "mixture NLL", "{:.3g}"),
    ("brier", "Brier p", "{:.3g}"),
    ("kl", "KL", "{:.3g}"),
    ("mae_xx", "MAE σ²x (m²)", "{:.3g}"),
    ("mae_yy", "MAE σ²y (m²)", "{:.3g}"),
    ("mae_yawyaw", "MAE σ²yaw (rad²)", "{:.3g}"),
]


def onnx_outputs(model_path, points: np.ndarray, batch_size=64, prior_cholesky=None):
    """(C, p) of an exported model on preprocessed points: C = L Lᵀ (SI, float64 [M, 6, 6], Λ not
    yet added) and p [M] from `outlier_probability` (None when the model has no such output). A
    model with the input `scan_prior_cholesky` is fed `prior_cholesky` [M, 6, 6] (the dataset's
    scan_prior_cholesky.npy); without it that is a DatasetError naming the file."""
    session = ort.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
    names = [o.name for o in session.get_outputs()]
    inputs = [i.name for i in session.get_inputs()]
    with_prior = PRIOR_INPUT in inputs
    if with_prior and prior_cholesky is None:
        raise ds.DatasetError(f"{model_path} takes the scan prior ({PRIOR_INPUT}) but the "
                              f"evaluated dataset has no {ds.SCAN_PRIOR_FILE}; re-export it with a "
                              "current `scancov export`")
    two_part = "outlier_probability" in names
    wanted = ["cholesky", "outlier_probability"] if two_part else ["cholesky"]
    covs, probs = [], []
    for start in range(0, len(points), batch_size):
        feed = {"points": np.asarray(points[start : start + batch_size], dtype=np.float32)}
        if with_prior:
            feed[PRIOR_INPUT] = np.asarray(prior_cholesky[start : start + batch_size],
                                           dtype=np.float32)
        got = session.run(wanted, feed)
        l = got[0].astype(np.float64)
        covs.append(l @ np.swapaxes(l, -1, -2))
        if two_part:
            probs.append(got[1].astype(np.float64))
    c = np.concatenate(covs) if covs else np.zeros((0, 6, 6))
    return c, ((np.concatenate(probs) if probs else np.zeros(0)) if two_part else None)


def onnx_covariances(model_path, points: np.ndarray, batch_size=64,
                     prior_cholesky=None) -> np.ndarray:
    """C = L Lᵀ of an exported model (see onnx_outputs)."""
    return onnx_outputs(model_path, points, batch_size, prior_cholesky)[0]


def scenario_table(data_dir, runs: dict[str, Path], heldout_dir=None) -> dict:
    """The metrics on the test split of one dataset — or, with `heldout_dir`, on every row of that
    other dataset (data never trained on) — for each run's exported model and the baselines,
    whose scales and outlier rate always come from `data_dir`'s train split. A held-out table
    also has `name` (dataset_name) and `dataset` (the directory)."""
    data = ds.load(data_dir)
    train, test = data.subset("train"), data.subset("test")
    extra = {}
    if heldout_dir is not None:
        test = ds.load(heldout_dir)
        if test.manifest["preprocess"] != data.manifest["preprocess"]:
            raise SystemExit(f"{heldout_dir}: preprocessed differently from {data_dir}")
        extra = {"name": dataset_name(test, Path(heldout_dir).name), "dataset": str(heldout_dir)}
    rate = train.outlier_rate()
    sigma_out = outlier_covariance(train.label_spec)
    preds = {ARCH_LABEL.get(a, a): onnx_outputs(Path(r) / "model.onnx", test.points,
                                                prior_cholesky=test.scan_prior_cholesky)
             for a, r in runs.items()}
    base = metrics.baselines(train, test)
    preds.update({BASELINE_LABEL[k]: (v["covariance"], None) for k, v in base.items()})
    score = lambda c, p, d: metrics.frame_metrics(c, d, p=p, constant_p=rate,  # noqa: E731
                                                  outlier_cov=sigma_out)
    rows = {name: score(c, p, test) for name, (c, p) in preds.items()}
    # The same per test sequence (inlier NLL and 95% coverage), to show where each method wins.
    names = np.array([Path(e["sequence"]).name for e in test.index])
    by_sequence = {}
    for seq in dict.fromkeys(names):
        keep = np.flatnonzero(names == seq)
        sub = test.rows(keep)
        by_sequence[seq] = {
            n: {k: v for k, v in score(c[keep], None if p is None else p[keep], sub).items()
                if k in ("inlier_nll", "coverage95", "inlier_frames")}
            for n, (c, p) in preds.items()}
    by_world = world_outlier_rates(names, test.sample_mask.any(axis=1), test.outlier_fraction,
                                   {n: p for n, (_, p) in preds.items() if p is not None})
    return {**extra, "test_rows": len(test), "train_rows": len(train), "rows": rows,
            "by_sequence": by_sequence, "by_world": by_world, "train_outlier_rate": rate,
            "baseline_scales": {BASELINE_LABEL[k]: v["scale"] for k, v in base.items()},
            "outlier_factor": OUTLIER_FACTOR}


# Within this distance of the observed outlier fraction, a world's mean p meets issue 15's target.
WORLD_P_TOLERANCE = 0.1


def world_of(sequence: str) -> str:
    """The world a sequence belongs to: its name without a trailing "-<seed>" (urban-2 → urban)."""
    head, _, tail = sequence.rpartition("-")
    return head if head and tail.isdigit() else sequence


def world_outlier_rates(sequences, has_samples, observed, probs: dict) -> dict:
    """Per world (world_of each row's sequence), over its frames with samples: the frame count,
    the mean observed outlier fraction and, for each two-part method in `probs` (name → p [M]),
    its mean predicted p — {world: {"frames", "observed", "mean_p": {name: p}}}."""
    worlds = np.array([world_of(s) for s in sequences])
    out = {}
    for world in dict.fromkeys(worlds):
        keep = (worlds == world) & np.asarray(has_samples, dtype=bool)
        if not keep.any():
            continue
        out[str(world)] = {"frames": int(keep.sum()),
                           "observed": float(np.mean(np.asarray(observed)[keep])),
                           "mean_p": {n: float(np.mean(np.asarray(p)[keep]))
                                      for n, p in probs.items()}}
    return out


def world_p_lines(table: dict) -> list[str]:
    """Mean predicted p against the observed outlier fraction per world, each marked by whether
    it is within WORLD_P_TOLERANCE (nothing when no method has a p)."""
    worlds = table.get("by_world") or {}
    methods = list(dict.fromkeys(m for w in worlds.values() for m in w["mean_p"]))
    if not methods:
        return []
    lines = [f"Mean predicted p per world against the observed outlier fraction (✓: within "
             f"{WORLD_P_TOLERANCE:g}, issue 15's target):", "",
             "| world | frames | observed | " + " | ".join(f"{m} p" for m in methods) + " |",
             "|---|---|---|" + "---|" * len(methods)]
    for world, w in worlds.items():
        cells = []
        for m in methods:
            p = w["mean_p"][m]
            ok = abs(p - w["observed"]) <= WORLD_P_TOLERANCE
            cells.append(f"{p:.3f} {'✓' if ok else '✗'}")
        lines.append(f"| {world} | {w['frames']} | {w['observed']:.3f} | " + " | ".join(cells) + " |")
    return lines + [""]


def markdown_table(table: dict) -> str:
    head = "| method | " + " | ".join(c[1] for c in COLUMNS) + " |"
    rule = "|---|" + "---|" * len(COLUMNS)
    lines = [head, rule]
    for name, row in table["rows"].items():
        cells = [fmt.format(row[key]) for key, _, fmt in COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sequence_table(table: dict) -> str:
    """Inlier NLL (and 95% coverage) per test sequence and method."""
    methods = list(table["rows"])
    lines = ["| test sequence | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for seq, row in table["by_sequence"].items():
        cells = [f"{row[m]['inlier_nll']:.3g} ({row[m]['coverage95']:.2f})" for m in methods]
        lines.append(f"| {seq} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


SIM_TEST = "simulated test split"


def dataset_name(data, fallback: str) -> str:
    """A held-out dataset's name in the card: its sequences' names (e.g. riverside02), else the
    directory's."""
    names = list(dict.fromkeys(Path(e["sequence"]).name for e in data.index))
    return "+".join(names) if names else fallback


def unique_names(names: list[str]) -> list[str]:
    """The names, a repeated one suffixed " (2)", " (3)", … so that each held-out set has its own."""
    out, seen = [], {}
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n} ({seen[n]})")
    return out


def hessian_scale_table(data_dir, heldout_dirs=(), names=None) -> dict:
    """Sim-to-real: metrics.hessian_scale on the simulated train split, the simulated test split
    and every held-out (real) dataset, each fitted on its own frames (named by `names`, default
    dataset_name); `sentences` says the ratio real/sim (test split) of s_H for each held-out
    dataset."""
    data = ds.load(data_dir)
    sets = [("simulated train split", "train", data.subset("train")),
            (SIM_TEST, "test", data.subset("test"))]
    for i, d in enumerate(heldout_dirs):
        real = ds.load(d)
        name = names[i] if names else dataset_name(real, Path(d).name)
        sets.append((name, "heldout", real))
    rows = [{"dataset": name, "split": split, **metrics.hessian_scale(sub)}
            for name, split, sub in sets]
    for row in rows:
        row["estimates"] = {BASELINE_LABEL[k]: v for k, v in row["estimates"].items()}
    return {"rows": rows, "sentences": scale_sentences(rows)}


def _ratio(r: float) -> str:
    return f"{r:.3g}" if 1e-3 <= r < 1e4 else f"{r:.2e}"


def scale_sentences(rows: list[dict]) -> list[str]:
    """For each held-out row, the ratio of its s_H to the simulated test split's (as computed;
    'undefined' where either is missing or the test split's is 0)."""
    key = BASELINE_LABEL["scaled hessian"]
    sim = next((r for r in rows if r["split"] == "test"), None)
    out = []
    for r in rows:
        if r["split"] != "heldout":
            continue
        real_s = r["estimates"][key]["s"]
        sim_s = sim["estimates"][key]["s"] if sim else float("nan")
        if not (math.isfinite(real_s) and math.isfinite(sim_s) and sim_s > 0):
            out.append(f"{r['dataset']}'s Hessian scale relative to the {SIM_TEST}'s is undefined "
                       f"(s_H {real_s:.3g} vs {sim_s:.3g}).")
            continue
        text = (f"{r['dataset']}'s Hessian scale is {_ratio(real_s / sim_s)}× the {SIM_TEST}'s "
                f"(s_H {real_s:.3g} vs {sim_s:.3g}")
        real_m, sim_m = r["estimates"][key]["median"], sim["estimates"][key]["median"]
        if math.isfinite(real_m) and math.isfinite(sim_m) and sim_m > 0:
            text += f"; per-frame medians {real_m:.3g} vs {sim_m:.3g}, {_ratio(real_m / sim_m)}×"
        out.append(text + ").")
    return out


def scale_markdown(section: dict) -> str:
    """The Hessian-scale table: per dataset, each shape's one-s fit and per-frame distribution."""
    shapes = [BASELINE_LABEL[k] for k in metrics.SCALE_SHAPES]
    shapes = [k for k in shapes if any(k in r["estimates"] for r in section["rows"])]
    head = ("| dataset | frames | per-frame fits (skipped: < "
            f"{metrics.MIN_FRAME_INLIERS} inliers) | "
            + " | ".join(f"s of {k} | per frame: median [p10, p90]" for k in shapes) + " |")
    lines = [head, "|---|---|---|" + "---|---|" * len(shapes)]
    for r in section["rows"]:
        est = r["estimates"]
        fitted = next(iter(est.values()))["frames_fitted"] if est else 0
        cells = [r["dataset"], str(r["frames"]), f"{fitted} ({r['skipped_frames']})"]
        for k in shapes:
            e = est.get(k)
            if e is None:
                cells += ["—", "—"]
                continue
            bound = f", {e['at_bound']} at the bound" if e["at_bound"] else ""
            cells += [f"{e['s']:.3g}", f"{e['median']:.3g} [{e['p10']:.3g}, {e['p90']:.3g}]{bound}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _score_key(record: dict) -> str:
    return "val_kl" if record["config"].get("loss", "paper") == "paper" else "val_inlier_nll"


def best_val_score(record: dict) -> float:
    """The training run's best validation score (what its epoch was selected by)."""
    key = _score_key(record)
    vals = [h.get(key) for h in record["history"]]
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return min(vals) if vals else math.inf


def _best_val_score(run: Path) -> float:
    return best_val_score(json.loads((run / "training.json").read_text()))


def ship(run: Path, models: Path, scenario: str, version: int = 2) -> Path:
    """Copies run/model.onnx (and its training.json) to models/<scenario>/<version>/, atomically
    (2: the v2 models of issue 15; the server serves the highest version)."""
    dest = models / scenario / str(version)
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "training.json", dest / "training.json")
    tmp = dest / ".model.onnx.partial"
    shutil.copyfile(run / "model.onnx", tmp)
    tmp.replace(dest / "model.onnx")
    return dest / "model.onnx"


def card(runs_root: Path, scenarios: dict[str, Path], ship_arch: str, models: Path,
         times: Path, recipe: dict, heldout: dict[str, list[Path] | Path] | None = None,
         version: int = 2) -> dict:
    """Evaluates every run under runs_root/<scenario>-<arch>/, ships one per scenario (`best`:
    the lower best validation KL — chosen on val, never on test), writes models/README.md and
    models/metrics.json, and returns the summary. `heldout` maps a scenario to its held-out
    (real) dataset directories (a single path is one); each is evaluated separately and keyed
    by its name (dataset_name, made unique) in the summary's `heldout`."""
    summary = {"recipe": recipe, "scenarios": {}, "times_s": {}, "version": version}
    for f in sorted(Path(times).glob("*")):
        summary["times_s"][f.name] = int(f.read_text().strip() or 0)
    for scenario, data_dir in scenarios.items():
        runs = {p.name.split("-", 1)[1]: p for p in sorted(runs_root.glob(f"{scenario}-*"))
                if (p / "model.onnx").exists()}
        if not runs:
            raise SystemExit(f"no trained runs for {scenario} under {runs_root}")
        table = scenario_table(data_dir, runs)
        dirs = (heldout or {}).get(scenario) or []
        dirs = [Path(dirs)] if isinstance(dirs, (str, Path)) else [Path(d) for d in dirs]
        tables = [scenario_table(data_dir, runs, d) for d in dirs]
        names = unique_names([t["name"] for t in tables])
        real = None
        if tables:
            real = {}
            for name, t in zip(names, tables):
                t["name"] = name
                real[name] = t
        scale = hessian_scale_table(data_dir, dirs, names)
        if ship_arch == "best":
            chosen = min(runs, key=lambda a: _best_val_score(runs[a]))
        elif ship_arch in runs:
            chosen = ship_arch
        else:
            raise SystemExit(f"--ship {ship_arch}: no such run for {scenario} ({', '.join(runs)})")
        path = ship(runs[chosen], models, scenario, version)
        records = {a: json.loads((r / "training.json").read_text()) for a, r in runs.items()}
        manifest = json.loads((Path(data_dir) / "manifest.json").read_text())
        summary["scenarios"][scenario] = {
            "shipped": chosen,
            "model": str(path),
            "sha256": records[chosen]["export"]["sha256"],
            "size_bytes": records[chosen]["export"]["size_bytes"],
            "table": table,
            "heldout": real,
            "hessian_scale": scale,
            "training": {
                a: {
                    "epochs": len(r["history"]),
                    "best_epoch": r["best_epoch"],
                    "selected_by": _score_key(r),
                    "best_val_score": best_val_score(r),
                    "calibration": r.get("calibration"),
                    "prior": r["config"].get("prior", "none"),
                    "s0": (r.get("prior") or {}).get("s0"),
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
    from .train import json_safe

    (models / "metrics.json").write_text(json.dumps(json_safe(summary), indent=2, allow_nan=False)
                                         + "\n")
    (models / "README.md").write_text(render(summary, *measured_elsewhere(models)))
    return summary


def measured_elsewhere(models: Path) -> tuple[dict | None, dict | None]:
    """Table III (`TABLE3.json`, `make table3`) and the loss ablation (`ablation.json`,
    `make model-report`) of a model repository, each None where it was never written."""
    found = []
    for name in ("TABLE3.json", "ablation.json"):
        path = Path(models) / name
        found.append(json.loads(path.read_text()) if path.exists() else None)
    return found[0], found[1]


def render_card(models: Path) -> Path:
    """Re-renders models/README.md from models/metrics.json and what `measured_elsewhere` finds
    (`python -m scancov_train render-card`; `make table3` and `make model-report` run it), so the
    card's Targets section shows the latest Table III and ablation without re-evaluating."""
    models = Path(models)
    metrics_path = models / "metrics.json"
    if not metrics_path.exists():
        raise SystemExit(f"{metrics_path}: no model card summary (run `make default-models`)")
    out = models / "README.md"
    tmp = out.with_suffix(".md.partial")
    tmp.write_text(render(json.loads(metrics_path.read_text()), *measured_elsewhere(models)))
    tmp.replace(out)
    return out


def render(summary: dict, table3: dict | None = None, ablation: dict | None = None) -> str:
    from . import targets

    r = summary["recipe"]
    t = summary["times_s"]
    v = summary.get("version", 1)
    lines = [
        "# scancov default models",
        "",
        "Written by `make default-models` (`training/default_models.sh`); do not edit by hand —",
        f"rerun it. Machine-readable: `models/metrics.json`; per model: `<scenario>/{v}/training.json`.",
        "",
        "| model | arch | file | size | sha256 |",
        "|---|---|---|---|---|",
    ]
    for scenario, s in summary["scenarios"].items():
        lines.append(f"| `{scenario}` version {v} | {ARCH_LABEL.get(s['shipped'], s['shipped'])} | "
                     f"`models/{scenario}/{v}/model.onnx` | {s['size_bytes'] / 1e6:.2f} MB | "
                     f"`{s['sha256'][:16]}…` |")
    lines += [
        "",
        "**These are small models trained on simulated data only**, with a recipe much cheaper",
        "than the paper's so that it runs in under 2 hours on 2 CPU cores. Treat their covariances",
        "as a starting point for your own sensor: label your sequences (`scancov label`), export",
        "(`scancov export`) and train (`python -m scancov_train train`) with the full defaults.",
        "",
        *targets.lines(summary, table3, ablation),
        "## Data",
        "",
        f"- Sequences: `scancov simulate` worlds {r['worlds']} × seeds {r['seeds']}, "
        f"{r['frames']} frames each (10 Hz, the default 64-beam sensor{texture_text(r)}).",
        f"- Labels: every {r['stride']}th frame, **n = {r['samples']}** Monte Carlo ICP runs per frame "
        f"(paper and `scancov label` default: 100), {start_text(r)}, the LabelSpec defaults "
        "otherwise (DESIGN §4).",
        f"- Preprocessing: range ≤ {r['max_range']} m, {r['voxel']} m voxel, "
        f"**N = {r['num_points']}** points by {r['sampling']} sampling.",
        *real_data_lines(r),
        "- Split: each sequence 70/20/10 into consecutive train/test/val (`scancov export`). The",
        "  tables below are on the **test** split; the shipped arch is chosen on **val**.",
        "",
        "## Training",
        "",
        *training_lines(summary),
        f"- Random yaw augmentation; Adam, cosine schedule, {optimiser_text(summary)}; "
        f"**{r['epochs']} epochs** (the trainer's default: 100), device {r['device']}.",
        f"- Sampling: P(row) ∝ (max |Ȳ_ij|)^**{r['weight_power']}** (the paper's: 1; the "
        "trainer's default: 1 for the paper loss, 0 = uniform for the likelihood losses).",
        "",
        "| scenario | arch | loss | prior (s₀) | rows train/test/val | epochs (best) | best val score "
        "| s_t | s_r | p logit offset | train time |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scenario, s in summary["scenarios"].items():
        sp = s["dataset"]["splits"]
        for arch, tr in s["training"].items():
            c = tr.get("calibration") or {}
            off = c.get("p_logit_offset")
            prior = tr.get("prior", "none")
            s0 = tr.get("s0")
            prior_cell = prior if s0 is None else f"{prior} ({s0:.3g})"
            lines.append(f"| {scenario} | {ARCH_LABEL.get(arch, arch)} | "
                         f"{tr['config'].get('loss', 'paper')} | {prior_cell} | "
                         f"{sp['train']}/{sp['test']}/"
                         f"{sp['val']} | {tr['epochs']} ({tr['best_epoch']}) | "
                         f"{tr['best_val_score']:.3g} ({tr['selected_by']}) | "
                         f"{c.get('s_t', float('nan')):.3g} | {c.get('s_r', float('nan')):.3g} | "
                         f"{'—' if off is None else f'{off:.3g}'} | "
                         f"{tr['train_seconds'] / 60:.1f} min |")
    lines += ["", "Wall-clock time of each stage of the last run (seconds, summed over resumed runs):", ""]
    lines += [f"- {k}: {v} s" for k, v in t.items()]
    lines += [
        "",
        "## Test-split metrics",
        "",
        "Per frame (a frame is one draw of the ICP error), averaged over frames; Σ = C + Λ for",
        "every method, Λ = diag(1e-6 m² ×3, 1e-8 rad² ×3), C the method's raw output (SI). Inlier",
        "NLL: mean −ln N(ξ; 0, Σ) of a frame's inlier samples (the dataset's model-free inlier",
        "flags); in 68/95/99%: the fraction of a frame's inlier samples inside Σ's ellipsoid (the",
        "level when calibrated); mixture NLL: all samples under (1 − p)·N(0, Σ) + p·N(0, Σ_out),",
        f"Σ_out = {OUTLIER_FACTOR:g}·diag(LabelSpec σ²) + Λ, p the model's own for a two-part model,",
        "else the train outlier rate; Brier: (p − observed outlier fraction)² per frame; KL =",
        "KL(N(0,Σ) ‖ N(0,Ȳ + Λ)) and the MAEs as in the paper's Table II. Learned rows are the",
        "exported ONNX files run in onnxruntime (calibration folded in). Baselines, each with one",
        "scale s fitted on the train split by inlier NLL: the train split's mean label; the",
        "post-ICP Censi s·σ̂²H⁻¹; the scan-only s·H_self⁻¹ a pre-ICP method must beat; where the",
        "datasets have `scan_prior_cholesky.npy`, the scan-only s·P, P the prior the server",
        "computes from the scan (the serving estimate; a `--prior scan` model starts at it)",
        "(definitions in `training/scancov_train/metrics.py`).",
        "",
    ]
    for scenario, s in summary["scenarios"].items():
        tab = s["table"]
        lines += [f"### {scenario} ({tab['test_rows']} test scans)", "", markdown_table(tab), ""]
        lines += [verdict(tab), ""]
        lines += [f"Frames with inliers: {_inlier_frames(tab)}; train outlier rate "
                  f"{tab['train_outlier_rate']:.3g}; baseline scales: "
                  + ", ".join(f"{k} s = {v:.3g}" for k, v in tab["baseline_scales"].items()) + ".",
                  ""]
        lines += reliability_lines(tab)
        lines += world_p_lines(tab)
        lines += ["Inlier NLL per test sequence (in parentheses: the fraction of inlier samples "
                  "inside the 95% ellipsoid):", "", sequence_table(tab), ""]
        lines += calibration(tab)
        for name, real in heldout_tables(s):
            lines += heldout_lines(scenario, name, real)
    lines += scale_lines(summary)
    return "\n".join(lines) + "\n"


# What each known real sequence is (the card's held-out sections); others get no description.
REAL_NOTES = {
    "riverside02": "MulRan, Ouster OS1-64 on a car along a river; FAST-LIO2 keyframes, already "
                   "downsampled; its reference poses are the keyframe poses",
    "nuscenes_keyframes": "nuScenes lidar keyframes, all of them held out from everything else: "
                          "the headline real number",
}


def texture_text(recipe: dict) -> str:
    """The simulated worlds' surface texture, when the recipe had one (recipes from before the
    knob had exact planes)."""
    rms = float(recipe.get("surface_roughness", 0) or 0)
    return (f", **surface texture {rms:g} m RMS** (`scancov simulate --surface-roughness`)"
            if rms > 0 else ", exact planes: no surface texture")


def start_text(recipe: dict) -> str:
    """Where the recipe's labelling runs started, and with which σ."""
    sigma = recipe.get("sigma", "paper")
    sigma = "the paper's σ (1, 1, 0.2 m, 5°, 5°, 10°)" if sigma == "paper" else \
        f"σ = ({sigma}) (m, rad)"
    if recipe.get("start", "reference") == "odometry":
        return ("**started from the odometry** (`--start odometry`: its map from its estimated poses, "
                f"its constant-velocity guess perturbed by {sigma}; a sample is the error of its "
                "increment k−1 → k)")
    return f"started from the reference pose perturbed by {sigma}"


def real_data_lines(recipe: dict) -> list[str]:
    """The Data section's real-data line: recipe `real_sets` ("name:frames …", the sets
    evaluated), or the older `real_frames` (riverside02 only)."""
    stride = recipe.get("real_stride", 1)
    sets = recipe.get("real_sets")
    if sets:
        parts = [f"{n} frames {f}" if f else n
                 for n, _, f in (e.partition(":") for e in sets.split())]
    elif recipe.get("real_frames"):
        parts = [f"riverside02 frames {recipe['real_frames']}"]
    else:
        return []
    return [f"- Real data (evaluation only): {', '.join(parts)}, every {stride}th, labelled with "
            "the same n and LabelSpec."]


def heldout_tables(scenario_summary: dict) -> list[tuple[str, dict]]:
    """(name, table) of each held-out dataset of a scenario (an older summary's single table too)."""
    real = scenario_summary.get("heldout")
    if not real:
        return []
    if "rows" in real:  # one table, from before several held-out sets
        return [(real.get("name", "riverside02"), real)]
    return list(real.items())


def coverage_line(table: dict) -> str:
    """Each method's 95 % coverage with its Wilson 95 % interval over the frames with inliers."""
    cells = []
    for name, row in table["rows"].items():
        lo, hi = row.get("coverage95_ci", [float("nan")] * 2)
        cells.append(f"{name} {row['coverage95']:.2f} [{lo:.2f}, {hi:.2f}]")
    return (f"In the 95% ellipsoid, with the Wilson 95% interval over the "
            f"{_inlier_frames(table)} frames with inliers: " + "; ".join(cells) + ".")


def heldout_lines(scenario: str, name: str, real: dict) -> list[str]:
    """One held-out dataset's subsection: its Table II, verdict and coverage intervals."""
    note = REAL_NOTES.get(name.split(" (")[0])
    what = f" ({note}; labelled like the training data, see Data)" if note else \
        " (labelled like the training data, see Data)"
    return [f"#### {scenario} on real data never trained on: {name} "
            f"({real['test_rows']} labelled scans)", "",
            f"Every labelled {name} scan{what}, the same preprocessing; baselines fitted on the "
            "simulated train split.", "", markdown_table(real), "", verdict(real), "",
            coverage_line(real), "", *world_p_lines(real)]


def scale_lines(summary: dict) -> list[str]:
    """The "Sim-to-real: Hessian scale" section (nothing for a summary without it)."""
    scen = {k: s["hessian_scale"] for k, s in summary["scenarios"].items() if s.get("hessian_scale")}
    if not scen:
        return []
    lo, hi = (10.0 ** b for b in calibrate.LOG_RANGE)
    lines = [
        "## Sim-to-real: Hessian scale",
        "",
        "A measurement, not a claim (issue 15): how much the post-ICP Censi covariance σ̂²H⁻¹",
        "(`hessian_covariance.npy`, at the reference pose) must be scaled to explain the ICP errors",
        "of each dataset, fitted on **that dataset's own frames**. s: the one s of s·C + Λ",
        "minimising the mean per-frame inlier NLL (the baselines' fit and Λ, inlier samples only);",
        "per frame: the same fit on one frame's inlier samples (frames with fewer than",
        f"{metrics.MIN_FRAME_INLIERS} skipped), median and 10th/90th percentiles over frames",
        f"(\"at the bound\": fits that reached the search limit {lo:g} or {hi:g}). The same for the",
        "scan-only s·P (where the dataset has `scan_prior_cholesky.npy`) and s·H_self⁻¹.",
        "",
    ]
    for scenario, sec in scen.items():
        lines += [f"### {scenario}", "", scale_markdown(sec), ""]
        lines += [" ".join(sec["sentences"]) if sec["sentences"] else
                  "No real (held-out) dataset was evaluated for this scenario, so there is no "
                  "real/sim ratio.", ""]
    return lines


def _inlier_frames(table: dict) -> int:
    return next(iter(table["rows"].values()))["inlier_frames"] if table["rows"] else 0


def optimiser_text(summary: dict) -> str:
    """Batch size, learning rate, gradient clip and (two-part) inlier weighting of the runs, from
    their configs (older records lack the last two: clip 10, weighting n/a)."""
    seen = []
    for s in summary["scenarios"].values():
        for tr in s["training"].values():
            c = tr["config"]
            clip = c.get("clip", 10.0)
            text = (f"batch {c.get('batch_size', 32)}, lr {c.get('lr', 1e-3):g}, gradient clip "
                    + (f"{clip:g}" if clip and clip > 0 else "none"))
            if c.get("loss") == "mixture":
                text += f", inlier weighting {c.get('inlier_weighting', 'sample')}"
            if text not in seen:
                seen.append(text)
    return "; ".join(seen) if seen else "batch 32, lr 1e-3, gradient clip 10"


def training_lines(summary: dict) -> list[str]:
    """What loss the runs used (from their configs)."""
    used = sorted({tr["config"].get("loss", "paper") for s in summary["scenarios"].values()
                   for tr in s["training"].values()})
    text = {
        "mixture": "mixture (default): the complete-data NLL of all of a frame's samples under the "
                   "two-part model, each sample's component given by its model-free inlier flag: "
                   "f·[ln(1 − p) + ln N(0, Σ)] + (1 − f)·[ln p + ln N(0, Σ_out)]; Σ = L Lᵀ + Λ, "
                   "start Σ₀ = O, p₀ = 0.05",
        "mixture-latent": "mixture-latent: the NLL of all of a frame's samples under the two-part "
                          "model (1 − p)·N(0, Σ) + p·N(0, Σ_out), the component latent; Σ = L Lᵀ + Λ, "
                          "start Σ₀ = O, p₀ = 0.05",
        "gaussian": "gaussian: the Gaussian NLL of the samples (forward KL), start Σ₀ = O",
        "paper": "paper: 0.01·KL(N(0,Ŷ) ‖ N(0,Ȳ_reg)) + 1.0·Σ Huber(upper triangle of Ŷ − Ȳ), "
                 "Huber δ = 1.0",
    }
    out = [f"- Loss {text.get(u, u)}; scaled units (m, deg)." for u in used]
    priors = sorted({tr["config"].get("prior", "none") for s in summary["scenarios"].values()
                     for tr in s["training"].values()})
    if "scan" in priors:
        out.append("- Input: these models take two inputs — the preprocessed scan `points` and the "
                   "**scan-only prior** `scan_prior_cholesky` (L_p, P = L_p L_pᵀ: the floored "
                   "pseudo-inverse of the scan's self-Hessian Σ JᵢᵀJᵢ from point-to-plane "
                   "normals, SI, unscaled), which the server computes from the same scan with the "
                   "same Rust code as `scancov export` (`scancov.prior` = "
                   "`scan_self_hessian_v1`). The network learns a correction T to it: L = "
                   "√s₀·S·L_p·T (S: m and deg), T lower-triangular from the pooled point feature "
                   "and the standardised log diag(S·L_p), started at T = I, i.e. at the baseline "
                   "s₀·P + Λ (s₀ fitted on train by inlier NLL; in the table below).")
    if "none" in priors:
        out.append("- Input" + (" (runs without the prior)" if "scan" in priors else "")
                   + ": the preprocessed scan `points` only.")
    out.append("- Kept epoch: the best val inlier NLL (val KL for the paper loss); then D = "
               "blockdiag(√s_t I₃, √s_r I₃) and the p logit offset fitted on val and folded into "
               "the graph (`scancov.calibration`).")
    return out


def reliability_lines(table: dict) -> list[str]:
    """The reliability table (deciles of p) of each two-part learned row."""
    out = []
    for name in ARCH_LABEL.values():
        row = table["rows"].get(name)
        if not row or len(row["reliability"]) <= 1:
            continue
        out += [f"Reliability of {name}'s p (Brier {row['brier']:.3g}, constant train rate "
                f"{row['brier_constant']:.3g}):", "", "| p bin | frames | mean p | observed |",
                "|---|---|---|---|"]
        out += [f"| {b['bin'][0]:.1f}–{b['bin'][1]:.1f} | {b['frames']} | {b['mean_p']:.3f} | "
                f"{b['observed']:.3f} |" for b in row["reliability"]]
        out.append("")
    return out


def verdict(table: dict) -> str:
    """One sentence per learned row: does it beat the constant mean, the post-ICP and the
    scan-only baselines on inlier NLL."""
    rows = table["rows"]
    refs = [(k, rows[k]["inlier_nll"]) for k in BASELINE_LABEL.values() if k in rows]
    out = []
    for name in ARCH_LABEL.values():
        if name not in rows:
            continue
        v = rows[name]["inlier_nll"]
        parts = [f"{'beats' if v < r else 'does NOT beat'} {k} ({r:.3g})" for k, r in refs]
        out.append(f"{name}: inlier NLL {v:.3g} — " + ", ".join(parts) + ".")
    return " ".join(out)


def calibration(table: dict) -> list[str]:
    """A warning paragraph when a learned row's 95% ellipsoid holds under half the inlier samples."""
    bad = [(n, table["rows"][n]) for n in ARCH_LABEL.values()
           if n in table["rows"] and table["rows"][n]["coverage95"] < 0.5]
    if not bad:
        return []
    held = ", ".join(f"{n} {r['coverage95']:.0%}" for n, r in bad)
    return [
        f"**Overconfident**: the 95% ellipsoid holds only part of the inlier samples ({held}) "
        "on this split, after calibration on val. Do not fuse these covariances without "
        "checking them against your own labels.",
        "",
    ]
