"""The analysis of the human study (section 6.2, Tables 4-6), from a study database.

Participants: those who finished, played every round of every task to the end and
answered every questionnaire count, if they passed every attention check; the others
are reported as excluded (counts and codes). The introduction (its own tables) is
read by nothing here. A participant's value for a method is the mean team reward of
that task's rounds (a sum would scale every value alike and leave every test
unchanged) or a questionnaire item's rating.

A family is one table: the overall reward (Table 4), one layout's reward (Table 5), or
one questionnaire item (Table 6). Per family: the mean and 95% t-interval per method
(``eval.stats.mean_ci``); a Friedman test over the four methods
(``scipy.stats.friedmanchisquare``, tie-corrected chi-square, df = k - 1) with
Kendall's W = chi2 / (n (k - 1)); then the six Wilcoxon signed-rank pairs
(``eval.stats.paired_tests``: scipy's default two-sided test, zero differences
dropped, W the smaller rank sum), Holm-adjusted within the family. Two effect sizes:
- ``r``: |z| / sqrt(n'), z from scipy's normal approximation of the same test
  (``wilcoxon(method="approx")``: zero differences dropped, tie-corrected variance,
  no continuity correction), n' the number of non-zero differences;
- ``r_paper``: the paper's, |Z| / sqrt(n) with Z = (W - n(n+1)/4) /
  sqrt(n(n+1)(2n+1)/24) over all n pairs; it reproduces every r of Tables 4-6 from
  their W and n, but it counts the zero differences in n and not in W, so with many
  ties (the 1..7 ratings) it is large even where p is (Table 6: r = 0.54 at p = 0.51).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy import stats as sps

from jaxtrust.eval import stats
from jaxtrust.kitchen.layout import PAPER_LAYOUTS
from jaxtrust.study.design import METHODS
from jaxtrust.study.schema import ITEMS, SCHEMA_VERSION, StudyDB, StudyError

MIN_PARTICIPANTS = 2  # a confidence interval and a rank test need two


def paper_r(w: float, n: int) -> float:
    """The paper's effect size: |Z| / sqrt(n), Z the signed-rank W's normal score."""
    mean = n * (n + 1) / 4
    sd = math.sqrt(n * (n + 1) * (2 * n + 1) / 24)
    return abs((w - mean) / sd) / math.sqrt(n)


def friedman(values) -> dict:
    """Friedman test over the columns (methods) of values [n, k] with Kendall's W."""
    values = np.asarray(values, np.float64)
    n, k = values.shape
    if np.all(values == values[:, :1]):  # every participant rated all alike: no ranks
        chi2, p = 0.0, 1.0
    else:
        res = sps.friedmanchisquare(*values.T)
        chi2, p = float(res.statistic), float(res.pvalue)
    return {
        "n": n,
        "df": k - 1,
        "chi2": chi2,
        "p": p,
        "kendall_w": chi2 / (n * (k - 1)),
    }


def signed_rank_z(x, y) -> float:
    """z of the signed-rank test of x against y (scipy's normal approximation, <= 0);
    0 when no difference is non-zero."""
    if np.all(np.asarray(x) == np.asarray(y)):
        return 0.0
    return float(sps.wilcoxon(x, y, method="approx").zstatistic)


def family(values: dict) -> dict:
    """One table: values {method: array [n]} over the same participants, in order."""
    n = len(values[METHODS[0]])
    cells = {}
    for m in METHODS:
        mean, lo, hi = stats.mean_ci(values[m])
        cells[m] = {"mean": mean, "ci95": [lo, hi]}
    matched = {m: dict(enumerate(np.asarray(v, np.float64))) for m, v in values.items()}
    pairs = stats.paired_tests(matched, order=METHODS)
    for row, (a, b) in zip(pairs, itertools.combinations(METHODS, 2), strict=True):
        x, y = np.asarray(values[a], np.float64), np.asarray(values[b], np.float64)
        nonzero = int(np.count_nonzero(x != y))
        z = signed_rank_z(x, y)
        row.update(
            mean_a=cells[a]["mean"],
            mean_b=cells[b]["mean"],
            n_nonzero=nonzero,
            z=z,
            r=abs(z) / math.sqrt(nonzero) if nonzero else 0.0,
            r_paper=paper_r(row["W"], n),
        )
    table = np.stack([np.asarray(values[m], np.float64) for m in METHODS], axis=1)
    return {"n": n, "methods": cells, "friedman": friedman(table), "pairs": pairs}


def participants(db: StudyDB) -> tuple[list[dict], dict, int]:
    """(included participants, exclusions, number recorded).

    An included participant is {"code", "layout", "reward": {method: mean},
    "ratings": {method: 7 ints}}; exclusions {"incomplete": codes,
    "failed_attention": codes} (a participant is listed under its first reason)."""
    per_task = db.settings()["rounds_per_task"]
    people = db.conn.execute(
        "SELECT id, code, layout, finished_at FROM participants ORDER BY id"
    ).fetchall()
    rounds, answers = {}, {}
    for pid, task, method, complete, reward in db.conn.execute(
        "SELECT participant_id, task_index, method, complete, team_reward "
        "FROM rounds WHERE practice = 0"
    ):
        rounds.setdefault((pid, task), []).append((method, complete, reward))
    q = ", ".join(f"q{j}" for j in range(1, len(ITEMS) + 1))
    for pid, task, method, *rest in db.conn.execute(
        f"SELECT participant_id, task_index, method, {q}, attention_passed FROM answers"
    ):
        answers[(pid, task)] = (method, tuple(rest[:-1]), bool(rest[-1]))
    included, excluded = [], {"incomplete": [], "failed_attention": []}
    for pid, code, layout, finished in people:
        tasks = range(len(METHODS))
        played = [rounds.get((pid, t), []) for t in tasks]
        whole = finished is not None and all(
            len(r) == per_task and all(c == 1 for _, c, _ in r) for r in played
        )
        if not whole or any((pid, t) not in answers for t in tasks):
            excluded["incomplete"].append(code)
        elif not all(answers[(pid, t)][2] for t in tasks):
            excluded["failed_attention"].append(code)
        else:
            reward = {r[0][0]: float(np.mean([x for _, _, x in r])) for r in played}
            ratings = {answers[(pid, t)][0]: answers[(pid, t)][1] for t in tasks}
            included.append(
                {"code": code, "layout": layout, "reward": reward, "ratings": ratings}
            )
    return included, excluded, len(people)


def _layouts(included) -> list[str]:
    present = {p["layout"] for p in included}
    return [x for x in PAPER_LAYOUTS if x in present] + sorted(
        present - set(PAPER_LAYOUTS)
    )


def analyze(db: StudyDB) -> dict:
    """The whole analysis as the dict written to study.json (docs/STUDY.md)."""
    included, excluded, total = participants(db)
    if total == 0:
        raise StudyError(f"{db.path} holds no participants: nothing to analyse")
    if len(included) < MIN_PARTICIPANTS:
        raise StudyError(
            f"{len(included)} of {total} participants pass the checks "
            f"({len(excluded['incomplete'])} incomplete, "
            f"{len(excluded['failed_attention'])} failed the attention check); "
            f"the analysis needs at least {MIN_PARTICIPANTS}"
        )

    def reward(group):
        return {m: [p["reward"][m] for p in group] for m in METHODS}

    layouts = {}
    for lay in _layouts(included):
        group = [p for p in included if p["layout"] == lay]
        if len(group) < MIN_PARTICIPANTS:
            layouts[lay] = {"n": len(group), "skipped": "fewer than 2 participants"}
        else:
            layouts[lay] = family(reward(group))
    items = {}
    for j, (key, label) in enumerate(ITEMS):
        values = {m: [p["ratings"][m][j] for p in included] for m in METHODS}
        items[key] = {"label": label, **family(values)}
    return {
        "meta": {
            "db": str(db.path),
            "schema_version": SCHEMA_VERSION,
            **{k: v for k, v in db.settings().items() if k != "id"},
            "methods": list(METHODS),
            "value": "a participant's mean team reward over a task's rounds",
        },
        "participants": {
            "recorded": total,
            "included": len(included),
            "by_layout": {lay: t["n"] for lay, t in layouts.items()},
            "excluded": {
                why: {"count": len(codes), "codes": codes}
                for why, codes in excluded.items()
            },
        },
        "team_reward": {"overall": family(reward(included)), "layouts": layouts},
        "questionnaire": items,
    }
