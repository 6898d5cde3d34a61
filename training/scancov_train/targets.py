"""Issue 15's targets, each checked against what was measured: the model card's figures
(`models/metrics.json`, written by `make default-models`), Table III (`models/TABLE3.json`,
`make table3`) and the loss ablation (`models/ablation.json`, `make model-report`).

`check(summary, table3)` returns one record per target, model, set and run —
{"target", "model", "set", "measured", "goal", "met", "margin"} with `met` None where the figure
is missing — and `lines(...)` the card's "Targets" section: one table, met or missed and by how
much, never a silent pass. Nothing is re-derived here except margins and maxima of the recorded
figures; the thresholds are the issue's.
"""

from __future__ import annotations

import math

from . import card as cd

#: 95 % coverage of inlier samples over frames: the simulated test split's band, the real floor.
COVERAGE_SIM = (0.85, 0.99)
COVERAGE_REAL = 0.80
#: Table III: per-frame learned over EKF fixed on mean window APE and RPE (held-out simulated
#: sequences), and the bound on the urban-containing route.
TABLE3_GAIN = 3.0
TABLE3_URBAN = -1.0
#: Reliability (each populated decile) and per-world mean p against the observed fraction.
P_TOLERANCE = 0.1

LEARNED_RUNS = ("per_frame", "per_frame_p_gated")


def _g(v) -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.3g}"


def is_real(sequence: str) -> bool:
    return any(sequence.startswith(k) for k in cd.REAL_NOTES)


def _record(target, model, where, measured, goal, met, margin=None) -> dict:
    return {"target": target, "model": model, "set": where, "measured": measured, "goal": goal,
            "met": met, "margin": margin}


def _sets(s: dict) -> list[tuple[str, dict, bool]]:
    """(name, table, real) of a scenario's test split and each held-out set."""
    return [("simulated test split", s["table"], False)] + [
        (name, t, True) for name, t in cd.heldout_tables(s)]


def _learned(table: dict) -> list[str]:
    return [n for n in cd.ARCH_LABEL.values() if n in table["rows"]]


def _baselines(table: dict) -> list[str]:
    return [n for n in cd.BASELINE_LABEL.values() if n in table["rows"]]


def covariance_targets(summary: dict) -> list[dict]:
    """Inlier NLL and mixture NLL against every baseline, 95 % coverage, Brier, reliability and
    per-world p, for every scenario, learned row and evaluated set of the card's summary."""
    out = []
    for scenario, s in summary["scenarios"].items():
        for where, table, real in _sets(s):
            rows = table["rows"]
            bases = _baselines(table)
            for name in _learned(table):
                row = rows[name]
                model = scenario if len(_learned(table)) == 1 else f"{scenario} ({name})"
                for key, what in (("inlier_nll", "inlier NLL beats every baseline"),
                                  ("mixture_nll", "mixture NLL beats every two-part baseline")):
                    best = min(bases, key=lambda b: rows[b][key])
                    margin = rows[best][key] - row[key]
                    out.append(_record(what, model, where, _g(row[key]),
                                       f"< {_g(rows[best][key])} ({best})", margin > 0, margin))
                c, (lo, hi) = row["coverage95"], row.get("coverage95_ci", (math.nan, math.nan))
                measured = f"{c:.2f} [{lo:.2f}, {hi:.2f}], {row['inlier_frames']} frames"
                if real:
                    margin = c - COVERAGE_REAL
                    out.append(_record("95 % coverage of inlier samples", model, where, measured,
                                       f"≥ {COVERAGE_REAL:.2f}", margin >= 0, margin))
                else:
                    low, high = COVERAGE_SIM
                    margin = min(c - low, high - c)
                    out.append(_record("95 % coverage of inlier samples", model, where, measured,
                                       f"{low:.2f}–{high:.2f}", margin >= 0, margin))
                brier, const = row.get("brier"), row.get("brier_constant")
                if brier is not None and const is not None:
                    out.append(_record("p: Brier below the constant train rate", model, where,
                                       _g(brier), f"< {_g(const)}", brier < const, const - brier))
                bins = [b for b in row.get("reliability") or [] if b["frames"] > 0]
                if bins:
                    worst = max(abs(b["mean_p"] - b["observed"]) for b in bins)
                    out.append(_record(
                        "p: reliability in every populated decile", model, where,
                        f"largest gap between mean p and observed {worst:.3f} over {len(bins)} populated "
                        f"decile{'s' if len(bins) > 1 else ''}", f"≤ {P_TOLERANCE:g}",
                        worst <= P_TOLERANCE, P_TOLERANCE - worst))
                worlds = {w: v for w, v in (table.get("by_world") or {}).items()
                          if name in v["mean_p"]}
                if worlds:
                    dev = {w: abs(v["mean_p"][name] - v["observed"]) for w, v in worlds.items()}
                    w = max(dev, key=dev.get)
                    out.append(_record(
                        "p: mean p per world within 0.1 of the observed outlier fraction", model,
                        where, f"max deviation {dev[w]:.3f} ({w}: p {worlds[w]['mean_p'][name]:.3f}"
                        f" vs {worlds[w]['observed']:.3f}) over {len(worlds)} world"
                        f"{'s' if len(worlds) > 1 else ''}", f"≤ {P_TOLERANCE:g}",
                        dev[w] <= P_TOLERANCE, P_TOLERANCE - dev[w]))
    return out


def _pair(p) -> str:
    return "—" if p is None else f"{p[0]:+.2f} % / {p[1]:+.2f} %"


def table3_targets(table3: dict) -> list[dict]:
    """Table III's targets per sequence for the per-frame learned rows (with and without
    p-gating): ≥ TABLE3_GAIN % over fixed on APE and RPE (held-out simulated sequences), no worse
    than TABLE3_URBAN % on the route through urban (mixed), better than the per-frame scaled
    Hessian, and the mean measurement NEES inside its χ² bounds."""
    out = []
    for r in table3["rows"]:
        if r["run"] not in LEARNED_RUNS:
            continue
        seq, model = r["sequence"], f"Table III `{r['run']}`"
        vs = r.get("vs_fixed")
        if vs is not None and all(v is not None for v in vs):
            if not is_real(seq):
                margin = min(vs) - TABLE3_GAIN
                out.append(_record(f"beats EKF fixed by ≥ {TABLE3_GAIN:g} % on APE and RPE",
                                   model, seq, _pair(vs), f"≥ +{TABLE3_GAIN:g} % / +{TABLE3_GAIN:g} %",
                                   margin >= 0, margin))
            if seq.startswith("mixed"):
                margin = min(vs) - TABLE3_URBAN
                out.append(_record("no worse than −1 % on urban (the mixed route starts in urban)",
                                   model, seq, _pair(vs), f"≥ {TABLE3_URBAN:g} % on both",
                                   margin >= 0, margin))
        vh = r.get("vs_hessian")
        if vh is not None and all(v is not None for v in vh):
            margin = min(vh)
            out.append(_record("beats EKF per-frame scaled Hessian (APE and RPE)", model, seq,
                               _pair(vh), "> 0 % / > 0 %", margin > 0, margin))
        n = r.get("nees")
        if n:
            inside = n["lower"] <= n["mean"] <= n["upper"]
            margin = min(n["mean"] - n["lower"], n["upper"] - n["mean"])
            out.append(_record("mean measurement NEES inside its χ² bounds", model, seq,
                               f"{n['mean']:.3g}", f"[{n['lower']:.2f}, {n['upper']:.2f}]", inside,
                               margin))
    return out


def _verdict(rec: dict) -> str:
    if rec["met"] is None:
        return "not measured"
    m = rec["margin"]
    by = "" if m is None else f" by {abs(m):.3g}"
    return f"met{by}" if rec["met"] else f"**missed{by}**"


def model_mismatch(summary: dict, table3: dict) -> str | None:
    """A sentence when Table III predicted with a model the card does not ship."""
    shipped = {s["sha256"] for s in summary["scenarios"].values()}
    used = [m for m in table3.get("models") or [] if m.get("sha256")]
    if not used:
        return "Table III does not record the model it predicted with."
    other = [m for m in used if m["sha256"] not in shipped]
    if not other:
        return None
    names = ", ".join(f"`{m['name']}` version {m.get('version')} (sha256 {m['sha256'][:12]}…)"
                      for m in other)
    return (f"**Table III was measured with {names}, not a model this card ships**: rerun "
            "`make table3`.")


def ablation_lines(ablation: dict, shipped_loss: str | None = None) -> list[str]:
    """What the loss ablation showed: the loss chosen on val, and per set the loss with the
    lowest inlier NLL and each loss's 95 % coverage; a scenario whose val choice is not
    `shipped_loss` (the card's recipe) is flagged."""
    out = []
    for scenario, s in ablation["scenarios"].items():
        parts = []
        for where, t in s["tables"].items():
            rows = t["rows"]
            best = t["verdict"]["best_learned"]
            cov = ", ".join(f"{n.split(', ')[-1]} {rows[n]['coverage95']:.2f}"
                            for n in s["val_inlier_nll"] if n in rows)
            parts.append(f"{where}: lowest inlier NLL {best} ({_g(rows[best]['inlier_nll'])}; "
                         f"95 % coverage {cov})")
        chosen = s["chosen_on_val"]
        flag = ""
        if shipped_loss and chosen.split(", ")[-1] != shipped_loss:
            flag = (f" (**not the shipped loss, {shipped_loss}**: a departure from choosing on "
                    "val, the README says why)")
        out.append(f"- {scenario}: chosen on val **{chosen}**{flag}; " + "; ".join(parts) + ".")
    return out


def check(summary: dict, table3: dict | None = None) -> list[dict]:
    recs = covariance_targets(summary)
    if table3:
        recs += table3_targets(table3)
    return recs


def lines(summary: dict, table3: dict | None = None, ablation: dict | None = None) -> list[str]:
    """The card's "Targets (issue 15)" section."""
    recs = check(summary, table3)
    missed = [r for r in recs if r["met"] is False]
    out = ["## Targets (issue 15), as measured", "",
           "Each target of issue 15 against the figures below (and Table III, the loss ablation, "
           "when `make table3` / `make model-report` wrote `models/TABLE3.json` / "
           "`models/ablation.json`); margins in the measured unit (NLL per frame, coverage "
           "fraction, Brier, percentage points, NEES). "
           f"**{len(recs) - len(missed)} of {len(recs)} met, {len(missed)} missed.**", "",
           "| target | model / run | set | measured | target value | result |",
           "|---|---|---|---|---|---|"]
    out += [f"| {r['target']} | {r['model']} | {r['set']} | {r['measured']} | {r['goal']} | "
            f"{_verdict(r)} |" for r in recs]
    out.append("")
    if table3 is None:
        out += ["Table III is not in this card: `make table3` writes `models/TABLE3.json` and "
                "re-renders it.", ""]
    else:
        warn = model_mismatch(summary, table3)
        if warn:
            out += [warn, ""]
        out += ["Table III: `models/TABLE3.md` (written by `make table3`; the odometry fused as "
                "poses, DESIGN §4). No urban-only sequence is in it: the urban bound is checked on "
                "the mixed route, which starts in urban.", ""]
    if ablation is None:
        out += ["The loss ablation is not in this card: `make model-report` writes "
                "`models/ablation.json` and re-renders it.", ""]
    else:
        t = ablation.get("times_s") or {}
        took = f" in {sum(t.values()) / 60:.0f} min" if t else ""
        out += [f"What the loss ablation showed (`models/ABLATION.md`, written by "
                f"`make model-report`{took}; the same recipe trained once per loss, so its "
                "mixture rows are retrained copies of the shipped models):", "",
                *ablation_lines(ablation, (summary.get("recipe") or {}).get("loss")), ""]
    return out
