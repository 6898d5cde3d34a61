"""`python -m scancov_train <command>`: train | evaluate | card | render-card | ablation | hessian-scale |
kl-fixture (see --help of each)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .losses import LOSSES
from .models import ARCHS, PRIORS


def _train(args):
    from .train import TrainConfig, train

    cfg = TrainConfig(
        data=str(args.data), arch=args.arch, out=str(args.out), epochs=args.epochs,
        batch_size=args.batch_size, lr=args.lr, seed=args.seed, device=args.device,
        max_steps=args.max_steps, augment=not args.no_augment, weighted=not args.no_weighting,
        weight_power=args.weight_power,
        sensor=args.sensor, trained_on=args.trained_on, threads=args.threads,
        loss=args.loss, calibrate=not args.no_calibrate,
        inlier_weighting=args.inlier_weighting, clip=args.clip,
        feature_norm=not args.no_feature_norm, prior=args.prior,
    )
    train(cfg, resume=args.resume)


def _evaluate(args):
    from .card import markdown_table, scenario_table

    runs = {}
    for spec in args.model:
        name, _, path = spec.partition("=")
        runs[name] = Path(path).parent if path.endswith(".onnx") else Path(path)
    table = scenario_table(args.data, runs)
    print(json.dumps(table, indent=2) if args.json else markdown_table(table))


def _named(specs, option: str) -> list[tuple[str, Path]]:
    """NAME=PATH option values as (name, path) pairs."""
    pairs = []
    for spec in specs or []:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"{option} wants NAME=PATH, got {spec!r}")
        pairs.append((name, Path(path)))
    return pairs


def _scenarios_and_heldout(args) -> tuple[dict[str, Path], dict[str, list[Path]]]:
    heldout = {}
    for name, path in _named(args.heldout, "--heldout"):
        heldout.setdefault(name, []).append(path)
    return dict(_named(args.scenario, "--scenario")), heldout


def _card(args):
    from .card import card

    scenarios, heldout = _scenarios_and_heldout(args)
    card(Path(args.runs), scenarios, args.ship, Path(args.models), Path(args.times),
         json.loads(args.recipe), heldout, args.model_version)


def _render_card(args):
    from .card import render_card

    print(render_card(Path(args.models)))


def _ablation(args):
    from . import ablation

    scenarios, heldout = _scenarios_and_heldout(args)
    summary = ablation.ablation(Path(args.runs), scenarios, heldout, Path(args.times),
                                json.loads(args.recipe))
    ablation.write(summary, Path(args.models))


def _kl_fixture(args):
    from .covariance import kl_agreement_cases

    Path(args.out).write_text(json.dumps(kl_agreement_cases(), indent=1) + "\n")


def _hessian_scale(args):
    from . import metrics
    from .dataset import load

    rows = {}
    for spec in args.data:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--data wants NAME=DATASET_DIR, got {spec!r}")
        rows[name] = metrics.hessian_scale(load(path))
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print("| dataset | frames | s of s·σ̂²H⁻¹ | per frame: median [p10, p90] | s of s·H_self⁻¹ "
          "| per frame: median [p10, p90] |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        cells = []
        for shape in ("scaled hessian", "scaled self-hessian"):
            e = r["estimates"][shape]
            cells += [f"{e['s']:.3g}", f"{e['median']:.3g} [{e['p10']:.3g}, {e['p90']:.3g}]"]
        print(f"| {name} | {r['frames']} | " + " | ".join(cells) + " |")


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m scancov_train",
                                description="Train, evaluate and ship scancov covariance models.")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a model on a `scancov export` dataset and export ONNX",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    t.add_argument("--data", required=True, type=Path, help="dataset directory (scancov export)")
    t.add_argument("--arch", required=True, choices=ARCHS)
    t.add_argument("--out", required=True, type=Path,
                   help="run directory: checkpoints, training.json, model.onnx (e.g. "
                        "models/<name>/<version>/ to serve it directly)")
    t.add_argument("--epochs", type=int, default=100)
    t.add_argument("--batch-size", type=int, default=None,
                   help="default: 16 for the likelihood losses, 32 for --loss paper")
    t.add_argument("--lr", type=float, default=None,
                   help="default: 3e-3 for the likelihood losses, 1e-3 for --loss paper")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    t.add_argument("--max-steps", type=int, default=None, help="stop after this many steps")
    t.add_argument("--no-augment", action="store_true", help="no random yaw augmentation")
    t.add_argument("--no-weighting", action="store_true", help="uniform instead of weighted sampling")
    t.add_argument("--weight-power", type=float, default=None,
                   help="sampling weight = (largest |label entry|, scaled units) ** POWER; 1 is "
                        "the paper's, smaller evens out heavy-tailed labels (default: 1 for "
                        "--loss paper, 0 = uniform for mixture and gaussian)")
    t.add_argument("--loss", choices=LOSSES, default="mixture",
                   help="mixture: two-part complete-data NLL of the samples (Σ and outlier "
                        "probability p), each sample's component given by its model-free inlier "
                        "flag (departs from DESIGN §4's latent mixture, which traded Σ against p "
                        "on out/trial); mixture-latent: the two-part NLL with the component "
                        "latent; "
                        "gaussian: Gaussian NLL of the samples (forward KL); paper: the paper's "
                        "reverse KL + Huber (DESIGN §4)")
    t.add_argument("--inlier-weighting", choices=["sample", "frame"], default="sample",
                   help="--loss mixture: the Σ term per sample (the plain likelihood: a frame's Σ "
                        "term weighs by its inlier fraction) or per frame (mean over its inlier "
                        "samples, the evaluation's inlier NLL)")
    t.add_argument("--clip", type=float, default=None,
                   help="gradient-norm clip, 0: none (default: none for the likelihood losses, "
                        "10 for --loss paper)")
    t.add_argument("--no-feature-norm", action="store_true",
                   help="no BatchNorm on the pooled global feature before the head (v2's net)")
    t.add_argument("--no-calibrate", action="store_true",
                   help="skip the post-training calibration on val (D = I, logit offset 0)")
    t.add_argument("--prior", choices=PRIORS, default="none",
                   help="scan: the model also takes the scan-only prior (the dataset's "
                        "scan_prior_cholesky.npy, which the server computes from the scan) as a "
                        "second input `scan_prior_cholesky` and learns a correction T to it, "
                        "L = √s₀·S·L_p·T, starting at the baseline s₀·P (s₀ fitted on train); "
                        "none: points only")
    t.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    t.add_argument("--sensor", default="unknown", help="scancov.sensor metadata")
    t.add_argument("--trained-on", default="", help="scancov.trained_on metadata (default: DATA)")
    t.set_defaults(func=_train)

    e = sub.add_parser("evaluate", help="Table II of exported models on a dataset's test split")
    e.add_argument("--data", required=True, type=Path)
    e.add_argument("--model", action="append", required=True, metavar="ARCH=RUN_DIR|MODEL.onnx")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=_evaluate)

    c = sub.add_parser("card", help="evaluate runs, ship one per scenario, write models/README.md")
    c.add_argument("--runs", required=True, help="directory of <scenario>-<arch>/ run dirs")
    c.add_argument("--scenario", action="append", required=True, metavar="NAME=DATASET_DIR")
    c.add_argument("--ship", default="best",
                   help="best (lowest best-epoch validation score: inlier NLL, or KL for the "
                        "paper loss) or an arch")
    c.add_argument("--heldout", action="append", metavar="NAME=DATASET_DIR",
                   help="also evaluate on every row of this dataset (real data, never trained on); "
                        "repeat for several per scenario, each shown separately under its "
                        "sequence name")
    c.add_argument("--models", default="models")
    c.add_argument("--model-version", type=int, default=2,
                   help="ship as models/<scenario>/<version>/ (default 2: the v2 models)")
    c.add_argument("--times", required=True, help="directory of per-stage seconds files")
    c.add_argument("--recipe", required=True, help="JSON object describing the recipe")
    c.set_defaults(func=_card)

    r = sub.add_parser("render-card",
                       help="re-render models/README.md from models/metrics.json, its Targets "
                            "section with models/TABLE3.json and models/ablation.json when present")
    r.add_argument("--models", default="models")
    r.set_defaults(func=_render_card)

    a = sub.add_parser("ablation",
                       help="score one run per loss (make model-report) beside the baselines; "
                            "write models/ABLATION.md and models/ablation.json")
    a.add_argument("--runs", required=True,
                   help="directory of <loss>/<scenario>-<arch>/ run dirs (the loss is read from "
                        "each run's training.json)")
    a.add_argument("--scenario", action="append", required=True, metavar="NAME=DATASET_DIR")
    a.add_argument("--heldout", action="append", metavar="NAME=DATASET_DIR",
                   help="also score on every row of this dataset (real data, never trained on); "
                        "repeat for several per scenario")
    a.add_argument("--models", default="models", help="where ABLATION.md and ablation.json go")
    a.add_argument("--times", required=True, help="directory of per-stage seconds files")
    a.add_argument("--recipe", required=True, help="JSON object describing the recipe")
    a.set_defaults(func=_ablation)

    h = sub.add_parser("hessian-scale",
                       help="the sim-to-real measurement of the model card on exported datasets: "
                            "the scale of s·σ̂²H⁻¹ (and s·H_self⁻¹, s·P) their inlier samples need")
    h.add_argument("--data", action="append", required=True, metavar="NAME=DATASET_DIR",
                   help="a `scancov export` dataset, all its rows; repeat to compare several")
    h.add_argument("--json", action="store_true", help="print metrics.hessian_scale's JSON")
    h.set_defaults(func=_hessian_scale)

    k = sub.add_parser("kl-fixture", help="write the KL cases the Rust metrics are checked against")
    k.add_argument("--out", default="tests/fixtures/kl_agreement.json")
    k.set_defaults(func=_kl_fixture)

    args = p.parse_args(argv)
    from .dataset import DatasetError
    from .export import ExportError

    try:
        args.func(args)
    except (DatasetError, ExportError, ValueError, FileNotFoundError) as e:
        # Bad input (a dataset that is not an export, N too small for the arch, a failed
        # export check): one line, no traceback, nothing written where the server looks.
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
