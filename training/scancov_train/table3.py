"""Table III (paper §IV-D, DESIGN §4 "Evaluation") from `scancov evaluate --out` result files.

`python -m scancov_train table3 --result NAME=RESULT.json ... --out REPORT.md` writes one row per
sequence and filter run: mean window APE / RPE (m), mean NIS, gated frames (of them for p),
measurement NEES with its two-sided 95 % χ² bounds, and the improvement over the fixed baseline —
the numbers `scancov evaluate` computed, nothing re-derived here except the % of rows that the
result does not carry (per_frame_hessian over fixed, learned over per_frame_hessian), which use
the result's own improvement definition, 100·(baseline − ours)/baseline on the mean window RMSEs.
"""

from __future__ import annotations

import json
from pathlib import Path

#: The rows in the order DESIGN §4 lists them (those a result lacks are left out).
RUNS = ("odometry", "fixed", "per_frame", "per_frame_p_gated", "per_frame_hessian")


def improvement(baseline: float, ours: float) -> float:
    """100·(baseline − ours)/baseline (positive: ours is better), as the evaluation defines it."""
    return 100.0 * (baseline - ours) / baseline if baseline > 0 else float("nan")


def rows(name: str, result: dict) -> list[dict]:
    runs = {r["name"]: r for r in result["runs"]}
    fixed = runs.get("fixed")
    hessian = runs.get("per_frame_hessian")
    out = []
    for run_name in RUNS:
        r = runs.get(run_name)
        if r is None:
            continue
        w = r["windows"]
        ape, rpe = w["mean_ape_translation_rmse"], w["mean_rpe_translation_rmse"]
        nees = r.get("measurement_nees")
        row = {
            "sequence": name,
            "frames": result["frames"],
            "window": result["window"],
            "run": run_name,
            "ape": ape,
            "rpe": rpe,
            "mean_nis": r.get("mean_nis"),
            "gated": r.get("gated_frames"),
            "outlier_gated": r.get("outlier_gated_frames"),
            "nees": nees,
        }
        if fixed is not None and run_name not in ("odometry", "fixed"):
            fw = fixed["windows"]
            row["vs_fixed"] = (
                improvement(fw["mean_ape_translation_rmse"], ape),
                improvement(fw["mean_rpe_translation_rmse"], rpe),
            )
        if hessian is not None and run_name in ("per_frame", "per_frame_p_gated"):
            hw = hessian["windows"]
            row["vs_hessian"] = (
                improvement(hw["mean_ape_translation_rmse"], ape),
                improvement(hw["mean_rpe_translation_rmse"], rpe),
            )
        out.append(row)
    return out


def _pct(pair) -> str:
    return "—" if pair is None else f"{pair[0]:+.2f} % / {pair[1]:+.2f} %"


def _nees(n) -> str:
    if not n:
        return "—"
    inside = n["lower"] <= n["mean"] <= n["upper"]
    return f"{n['mean']:.3g} [{n['lower']:.2f}, {n['upper']:.2f}]{'' if inside else ' ✗'}"


def markdown(all_rows: list[dict], header: str) -> str:
    lines = [
        header,
        "",
        "| sequence | frames, window | run | APE / RPE (m) | vs fixed (APE / RPE) | vs per-frame "
        "Hessian (APE / RPE) | mean NIS | gated (for p) | measurement NEES [95 % bounds] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in all_rows:
        gated = "—" if r["gated"] is None else str(r["gated"])
        if r["outlier_gated"] is not None:
            gated += f" ({r['outlier_gated']})"
        nis = "—" if r["mean_nis"] is None else f"{r['mean_nis']:.3g}"
        lines.append(
            f"| {r['sequence']} | {r['frames']}, {r['window']} | `{r['run']}` | "
            f"{r['ape']:.4f} / {r['rpe']:.4f} | {_pct(r.get('vs_fixed'))} | "
            f"{_pct(r.get('vs_hessian'))} | {nis} | {gated} | {_nees(r['nees'])} |"
        )
    lines.append("")
    lines.append(
        "✗: the mean measurement NEES is outside its two-sided 95 % χ² bounds (6 is consistent). "
        "Improvements are 100·(baseline − ours)/baseline of the mean window RMSE; positive is "
        "better."
    )
    return "\n".join(lines) + "\n"


def model_line(results: list[dict]) -> str | None:
    """Which model file(s) the results predicted with: name, version and the start of the
    sha256 (results from before the evaluation recorded its model give none)."""
    seen = dict.fromkeys(
        f"`{m['name']}` version {m['version']} (sha256 {m['sha256'][:12]}…)"
        for m in (r.get("model") for r in results) if m and "version" in m and "sha256" in m)
    return f"Model: {', '.join(seen)}." if seen else None


def write(results: dict[str, Path], out: Path, header: str) -> list[dict]:
    """Writes the markdown to `out` and its rows, with the models the results predicted with, to
    `out` with the suffix .json (the model card's Targets section reads models/TABLE3.json)."""
    from .train import json_safe

    all_rows, loaded = [], []
    for name, path in results.items():
        result = json.loads(Path(path).read_text())
        loaded.append(result)
        all_rows.extend(rows(name, result))
    line = model_line(loaded)
    models = list({m["sha256"]: m for m in (r.get("model") for r in loaded)
                   if m and "sha256" in m}.values())
    out.parent.mkdir(parents=True, exist_ok=True)
    for path, text in ((out.with_suffix(".json"),
                        json.dumps(json_safe({"header": header, "models": models, "rows": all_rows}),
                                   indent=2, allow_nan=False) + "\n"),
                       (out, markdown(all_rows, header + (f"\n\n{line}" if line else "")))):
        tmp = path.with_suffix(path.suffix + ".partial")
        tmp.write_text(text)
        tmp.replace(path)
    return all_rows


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m scancov_train.table3",
        description="Table III (markdown) from `scancov evaluate --out` result files.",
    )
    parser.add_argument("--result", action="append", required=True, metavar="NAME=RESULT.json")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--header", default="## Table III")
    args = parser.parse_args(argv)
    results = {}
    for spec in args.result:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            parser.error(f"--result {spec!r}: expected NAME=RESULT.json")
        results[name] = Path(path)
    for r in write(results, args.out, args.header):
        print(f"{r['sequence']:<28} {r['run']:<18} APE {r['ape']:.4f} RPE {r['rpe']:.4f} "
              f"vs fixed {_pct(r.get('vs_fixed'))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
