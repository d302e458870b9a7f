"""Replicate partner populations of the coin game, evaluated together.

``python train.py --env coins --populations P --out OUT`` trains P coin runs,
``OUT/p0`` ... ``OUT/p{P-1}``, the k-th with seed ``--seed`` + k: its own partners
(trained, or the repeated game's scripted ones with their own draws), inference
model and learners. ``OUT/populations.json`` lists them. ``python eval.py --run OUT``
evaluates every run (each its own report) and pools them here.

The unit is a learner: one seed of one population, its mean over its episodes with a
partner type (or all of them). TrustPOMDP and POMDP learners with the same population
and seed index form a pair (the same partners and inference data; their own
initialisation). Per partner type and pooled: each method's mean over the units with
a 95% t-interval, the paired difference with its t-interval, the paired t-test and the
Wilcoxon signed-rank test, each Holm-adjusted over the types and the pooled row, and
the paired t-test's minimum detectable effect at 80% power (stats.paired_mde). The
ego's objective (its Eq. 2 reward) and the team reward are both reported.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
from scipy import stats as sps

from jaxtrust.coins import evaluate
from jaxtrust.eval import stats
from jaxtrust.pipeline import provenance
from jaxtrust.pipeline.cli import UsageError, fail

INDEX = "populations.json"
PAIR = ("trustpomdp", "pomdp")


def is_replicate_set(run) -> bool:
    return (Path(run) / INDEX).is_file()


def write_index(out: Path, runs: list[Path], seeds: list[int]) -> None:
    """OUT/populations.json: the population runs (relative to OUT) and their seeds."""
    out.mkdir(parents=True, exist_ok=True)
    body = {"populations": [p.name for p in runs], "seeds": seeds}
    (out / INDEX).write_text(json.dumps(body, indent=2) + "\n")


def read_index(out: Path) -> list[Path]:
    try:
        body = json.loads((out / INDEX).read_text())
        runs = [out / name for name in body["populations"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"cannot read {out / INDEX}: {exc}") from None
    missing = [str(r) for r in runs if not evaluate.is_coin_run(r)]
    if missing:
        raise UsageError(f"{out / INDEX} lists runs that are not coin runs: {missing}")
    return runs


def unit_means(recs: dict, key: str) -> dict:
    """{method: [seeds, members]} of each learner's mean `key` per partner type."""
    return {m: np.asarray(r[key], np.float64).mean(-1) for m, r in recs.items()}


def paired_row(a: np.ndarray, b: np.ndarray) -> dict:
    """Means and 95% t-intervals of a, b and a - b over paired units; paired t-test
    and Wilcoxon p (1 where every difference is 0)."""
    d = a - b
    row = {"n": int(d.size)}
    for name, x in (("trustpomdp", a), ("pomdp", b), ("difference", d)):
        mean, lo, hi = stats.mean_ci(x)
        row[name] = {"mean": mean, "ci95": [lo, hi]}
    row["mde80"] = stats.paired_mde(
        float(d.std(ddof=1)) if d.size > 1 else np.nan, d.size
    )
    if np.all(d == 0):
        row["t_p"], row["wilcoxon_p"] = 1.0, 1.0
    elif np.ptp(d) == 0:  # one difference, not 0, in every pair: t is infinite
        row["t_p"], row["wilcoxon_p"] = 0.0, float(sps.wilcoxon(a, b).pvalue)
    else:
        row["t_p"] = float(sps.ttest_rel(a, b).pvalue)
        row["wilcoxon_p"] = float(sps.wilcoxon(a, b).pvalue)
    return row


def compare(units: dict, names: list[str]) -> dict:
    """Per partner type and pooled: paired_row over the units, Holm over the rows."""
    a, b = (np.concatenate(units[m], 0) for m in PAIR)  # [units, members]
    rows = {n: paired_row(a[:, k], b[:, k]) for k, n in enumerate(names)}
    rows["pooled"] = paired_row(a.mean(1), b.mean(1))
    for test in ("t_p", "wilcoxon_p"):
        adj = stats.holm([r[test] for r in rows.values()])
        for r, q in zip(rows.values(), adj, strict=True):
            r[test + "_holm"] = float(q)
    return rows


def table(rows: dict, labels: dict) -> str:
    def ci(c):
        return f"{c['mean']:.2f} [{c['ci95'][0]:.2f}, {c['ci95'][1]:.2f}]"

    out = [
        "| partner | A,B,I | n | trustpomdp | pomdp | difference | MDE (80%) "
        "| t p (Holm) | Wilcoxon p (Holm) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in rows.items():
        out.append(
            f"| {name} | {labels.get(name, '')} | {r['n']} | {ci(r['trustpomdp'])} | "
            f"{ci(r['pomdp'])} | {ci(r['difference'])} | {r['mde80']:.2f} | "
            f"{r['t_p']:.2g} ({r['t_p_holm']:.2g}) | "
            f"{r['wilcoxon_p']:.2g} ({r['wilcoxon_p_holm']:.2g}) |"
        )
    return "\n".join(out)


def round_means(per_run: list[dict], ms) -> str:
    """The round-by-round table pooled over the populations' learners."""
    recs = {
        m: {
            k: np.concatenate([r[m][k] for r in per_run], 0)
            for k in per_run[0][m]
            if k.startswith("rounds/")
        }
        for m in per_run[0]
    }
    return evaluate.round_table(recs, ms)


def main(out, episodes: int | None = None) -> int:
    """Evaluate every population run of OUT, write each one's report, and the pooled
    OUT/replicates.json, replicates.csv, report.md and figures; 0 on success."""
    out = Path(out)
    try:
        runs = read_index(out)
        played = [evaluate.play_run(r, episodes) for r in runs]
    except UsageError as exc:
        return fail(str(exc))
    cfgs = [p[0] for p in played]
    ms = played[0][1]
    if any([m.name for m in p[1]] != [m.name for m in ms] for p in played):
        return fail(f"the populations of {out} have different partner types")
    if any(set(PAIR) - set(p[3]) for p in played):
        return fail(f"every population of {out} needs both trustpomdp and pomdp")
    for run, (cfg, mems, blocks, recs) in zip(runs, played, strict=True):
        evaluate.write_run(run, cfg, mems, blocks, recs)
    names = [m.name for m in ms]
    labels = {m.name: ",".join(str(int(x)) for x in m.label) for m in ms}
    weights = list(cfgs[0].ego_weights)
    result = {"populations": [r.name for r in runs], "ego_reward_weights": weights}
    csv_rows = []
    for key in ("objective", "team"):
        units = {m: [unit_means(p[3], key)[m] for p in played] for m in PAIR}
        result[key] = compare(units, names)
        for pi, run in enumerate(runs):
            for method in PAIR:
                for s, row in enumerate(units[method][pi]):
                    for k, n in enumerate(names):
                        csv_rows.append([key, run.name, s, method, n, float(row[k])])
    expect, words = evaluate.expected_above(ms)
    obj = result["objective"]
    above = [
        n
        for n in names
        if obj[n]["difference"]["ci95"][0] > 0 and obj[n]["t_p_holm"] < 0.05
    ]
    below = [
        n
        for n in names
        if obj[n]["difference"]["ci95"][1] < 0 and obj[n]["t_p_holm"] < 0.05
    ]
    result["expectation"] = {
        "expected_above": expect,
        "above": above,
        "below": below,
        "holds": set(expect) <= set(above) and not below,
    }
    result[provenance.KEY] = {
        "evaluation": provenance.collect(),
        "runs": {r.name: provenance.of_run(r) for r in runs},
    }
    (out / "replicates.json").write_text(json.dumps(result, indent=2) + "\n")
    with open(out / "replicates.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["reward", "population", "seed", "method", "partner", "mean"])
        w.writerows(csv_rows)
    fig = _figure(obj, names, out / "figures" / "replicates_objective.png", weights)
    seeds = cfgs[0].seeds
    text = [
        f"# Coin game, {len(runs)} replicate populations x {seeds} seeds",
        "",
        f"Rounds {cfgs[0].coins.rounds}; the ego's reward weights {weights}; "
        f"units: {len(runs) * seeds} learners per method (population x seed), each "
        "its mean over its evaluation episodes; pairs: the same population and seed "
        "index. Holm over the partner types and the pooled row.",
        "",
        "## The ego's objective (what it was trained on)",
        "",
        table(obj, labels),
        "",
        f"![objective]({fig.relative_to(out)})",
        "",
        f"Expected: TrustPOMDP above POMDP beside {words}. Above (CI of the "
        f"difference above 0, Holm t p < 0.05): {', '.join(above) or 'none'}; below: "
        f"{', '.join(below) or 'none'}. The expectation "
        + ("holds." if result["expectation"]["holds"] else "does not hold."),
        "",
        "## Team reward",
        "",
        table(result["team"], labels),
        "",
    ]
    if cfgs[0].coins.rounds > 1:
        text += [
            "## Round by round (all populations)",
            "",
            round_means([p[3] for p in played], ms),
            "",
        ]
    text += [f"Population runs: {', '.join(r.name for r in runs)}.", ""]
    (out / "report.md").write_text("\n".join(text))
    print(f"replicates: {out / 'replicates.json'}; report: {out / 'report.md'}")
    return 0


def _figure(rows: dict, names: list[str], path: Path, weights) -> Path:
    """Each method's mean objective per partner type over the units, 95% CIs."""
    cells = {
        m: {n: {"mean": rows[n][m]["mean"], "ci95": rows[n][m]["ci95"]} for n in names}
        for m in PAIR
    }
    return evaluate.figure(
        cells,
        path,
        names,
        ylabel=f"ego's reward per episode (weights {weights[0]:g}, {weights[1]:g})",
    )
