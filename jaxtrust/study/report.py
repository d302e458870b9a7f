"""The study's files: study.json, study.md (Tables 4-6 in the paper's columns), the
figures (Figure 8 and 13: per-method means with 95% CIs) and the CSV export.

Every command writes its files into a fresh folder inside the output folder and moves
them into place only when all are written, so a failure leaves earlier results as they
were.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from pathlib import Path

from jaxtrust.eval.figures import team_reward_bars
from jaxtrust.study.design import METHOD_LABELS, METHODS
from jaxtrust.study.schema import TABLES, StudyDB, StudyError

COLUMNS = (
    "Model A",
    "Model B",
    "n",
    "Mean A",
    "Mean B",
    "Mean Diff",
    "Stat",
    "p",
    "Adjusted p",
    "Effect r",
    "r (z)",
)


def publish(out, write) -> list[Path]:
    """Runs write(folder) on a fresh folder inside out, then moves what it wrote into
    out; returns the files' new paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".partial-", dir=out))
    try:
        write(tmp)
        names = sorted(p.name for p in tmp.iterdir())
        for name in names:
            os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return [out / name for name in names]


def _pair(row) -> list[str]:
    return [
        METHOD_LABELS[row["a"]],
        METHOD_LABELS[row["b"]],
        str(row["n"]),
        f"{row['mean_a']:.2f}",
        f"{row['mean_b']:.2f}",
        f"{row['mean_diff']:.2f}",
        f"{row['W']:.2f}",
        f"{row['p']:.4f}",
        f"{row['p_holm']:.4f}",
        f"{row['r_paper']:.4f}",
        f"{row['r']:.4f}",
    ]


def _line(cells) -> str:
    return "| " + " | ".join(cells) + " |"


def _pairs_table(families, lead: str | None) -> list[str]:
    """The pairs of each (name, family), the name in a first column `lead` (if any)
    on the family's first row, as in Tables 5 and 6."""
    header = ([lead] if lead else []) + list(COLUMNS)
    lines = [_line(header), _line(["---"] * len(header))]
    for name, fam in families:
        for i, row in enumerate(fam["pairs"]):
            first = [name if i == 0 else ""] if lead else []
            lines.append(_line(first + _pair(row)))
    return lines


def _friedman_lines(families) -> list[str]:
    lines = []
    for name, fam in families:
        f = fam["friedman"]
        lines.append(
            f"- {name}: Friedman chi2({f['df']}) = {f['chi2']:.2f}, p = {f['p']:.4f}, "
            f"Kendall's W = {f['kendall_w']:.3f} (n = {f['n']})"
        )
    return lines


def _means_table(families) -> list[str]:
    lines = [_line(["", *(METHOD_LABELS[m] for m in METHODS)]), _line(["---"] * 5)]
    for name, fam in families:
        cells = fam["methods"]
        lines.append(
            _line(
                [name]
                + [
                    f"{cells[m]['mean']:.2f} [{cells[m]['ci95'][0]:.2f}, "
                    f"{cells[m]['ci95'][1]:.2f}]"
                    for m in METHODS
                ]
            )
        )
    return lines


def markdown(results: dict) -> str:
    """study.md: participants, means with 95% CIs, then Tables 4, 5 and 6."""
    people = results["participants"]
    reward = results["team_reward"]
    layouts = [
        (lay.replace("_", " "), fam)
        for lay, fam in reward["layouts"].items()
        if "pairs" in fam
    ]
    skipped = [lay for lay, fam in reward["layouts"].items() if "pairs" not in fam]
    items = [(fam["label"], fam) for fam in results["questionnaire"].values()]
    overall = [("all layouts", reward["overall"])]
    excluded = people["excluded"]
    lines = [
        "# Human study",
        "",
        f"Participants: {people['included']} included of {people['recorded']} "
        f"recorded (per layout: "
        + ", ".join(f"{lay} {n}" for lay, n in people["by_layout"].items())
        + ").",
    ]
    for why, e in excluded.items():
        codes = ", ".join(e["codes"]) or "none"
        lines.append(f"- excluded, {why.replace('_', ' ')}: {e['count']} ({codes})")
    lines += [
        "",
        "Value: a participant's mean team reward over a task's rounds, or its rating "
        "(1-7). Stat: Wilcoxon W (smaller rank sum); Adjusted p: Holm within each "
        "table; Effect r: the paper's |Z|/sqrt(n) with Z from W over all n pairs; "
        "r (z): |z|/sqrt(n') from the test's own z over its n' non-zero differences.",
        "",
        "## Means with 95% CIs",
        "",
        *_means_table(overall + layouts + items),
        "",
        "## Table 4: team reward, all layouts",
        "",
        *_friedman_lines(overall),
        "",
        *_pairs_table(overall, None),
        "",
        "## Table 5: team reward per layout",
        "",
        *_friedman_lines(layouts),
        *[f"- {lay}: skipped, fewer than 2 participants" for lay in skipped],
        "",
        *_pairs_table(layouts, "Layout"),
        "",
        "## Table 6: questionnaire",
        "",
        *_friedman_lines(items),
        "",
        *_pairs_table(items, "Question"),
        "",
    ]
    return "\n".join(lines)


def _figures(results: dict, folder: Path):
    reward = results["team_reward"]
    panels = {lay: fam for lay, fam in reward["layouts"].items() if "methods" in fam}
    team_reward_bars(
        {"layouts": panels, "pooled": reward["overall"]},
        folder / "team_reward.png",
        methods=METHODS,
        ylabel="team reward per round",
    )
    items = {fam["label"]: fam for fam in results["questionnaire"].values()}
    team_reward_bars(
        {"layouts": items},
        folder / "ratings.png",
        methods=METHODS,
        pooled=False,
        ylabel="rating (1-7)",
    )


def write_analysis(results: dict, out) -> list[Path]:
    """study.json, study.md, team_reward.png and ratings.png into out."""

    def write(folder: Path):
        text = json.dumps(results, indent=2, allow_nan=False)
        (folder / "study.json").write_text(text + "\n")
        (folder / "study.md").write_text(markdown(results))
        _figures(results, folder)

    return publish(out, write)


def export(db: StudyDB, out) -> list[Path]:
    """One CSV per table (TABLE.csv, a header row, rows in key order) into out."""
    if db.count("participants") == 0:
        raise StudyError(f"{db.path} holds no participants: nothing to export")

    def write(folder: Path):
        for table in TABLES:
            columns, rows = db.rows(table)
            with open(folder / f"{table}.csv", "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(columns)
                w.writerows(rows)

    return publish(out, write)
