"""Evaluation results: the results.json table (its schema: schema.py), episodes.csv and
pooling.

``summarise(episodes)`` turns per-episode records into the results dict:

    {"layouts": {LAYOUT: {"methods": {METHOD: CELL}, "tests": [TEST, ...]}},
     "pooled": {"methods": {METHOD: CELL}, "tests": [TEST, ...], "layouts": [LAYOUT]}}
    CELL = {"mean", "ci95": [lo, hi], "n_episodes", "n_seeds",
            "per_partner": {PARTNER: mean}, "per_seed": {SEED: mean}}
    TEST = {"a", "b", "U", "p", "p_holm", "r"}

``paired_tests`` (per table: Wilcoxon signed-rank over the partners, {"a", "b", "n",
"W", "p", "p_holm", "mean_diff"}), ``per_seed``, ``n_units``, ``pooled["layouts"]`` and
``meta`` (the CI method, test, adjustment, alpha, statistical unit and the share of
cells whose episodes were all the same) go beyond the issue's minimum, as do the
``per_partner_wait`` and ``per_partner_belief`` that eval.py adds to each layout's
cells (evaluation.behaviour_summary); ``validate`` checks the required keys and lets
extra ones through, so the schema can grow.

The statistical unit (``unit``): "cell" (default) is the mean over the episodes of one
(layout, seed, partner): the mean, the CI and the tests are over those cells, so that
episodes which repeat one outcome (greedy learners beside scripted partners in a
deterministic kitchen play the same episode every time) are not counted as independent
samples, and a partner listed twice in the evaluation set counts once. "episode" treats
every episode as a sample (the paper's "10 simulations" per combination), which is only
right when the episodes differ. Host-only.
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from jaxtrust.eval import stats
from jaxtrust.eval.schema import METHODS, validate
from jaxtrust.kitchen.layout import PAPER_LAYOUTS
from jaxtrust.kitchen.partners import EVAL_PARTNERS

FIELDS = ("layout", "method", "seed", "partner", "episode", "team_reward")
UNITS = ("cell", "episode")
ALPHA = 0.05


# ---- records -> results --------------------------------------------------------------


def _columns(episodes) -> dict[str, np.ndarray]:
    """Records as columns: a dict of arrays, a list of dicts, or a list of tuples in
    FIELDS order."""
    if isinstance(episodes, Mapping):
        cols = {k: np.asarray(episodes[k]) for k in FIELDS}
    else:
        rows = list(episodes)
        if not rows:
            raise ValueError("no episodes to summarise")
        if isinstance(rows[0], Mapping):
            cols = {k: np.asarray([r[k] for r in rows]) for k in FIELDS}
        else:
            if any(len(r) != len(FIELDS) for r in rows):
                raise ValueError(
                    f"each record needs {len(FIELDS)} fields: {', '.join(FIELDS)}"
                )
            cols = {k: np.asarray([r[i] for r in rows]) for i, k in enumerate(FIELDS)}
    n = {len(v) for v in cols.values()}
    if len(n) != 1 or n == {0}:
        raise ValueError(
            f"columns must be non-empty and of one length, got {sorted(n)}"
        )
    cols["team_reward"] = cols["team_reward"].astype(np.float64)
    for k in ("layout", "method", "partner"):
        cols[k] = cols[k].astype(str)
    return cols


def _ordered(values, first=()) -> list[str]:
    seen = list(dict.fromkeys(values.tolist()))
    return [v for v in first if v in seen] + [v for v in seen if v not in first]


def _group(reward, *keys) -> dict:
    """{key tuple: [rewards]} of the records, in order of first appearance."""
    groups: dict = {}
    rows = zip(*(np.asarray(c).tolist() for c in keys), strict=True)
    for k, r in zip(rows, reward.tolist(), strict=True):
        groups.setdefault(k, []).append(r)
    return groups


def _cell(reward, seed, partner, ci_method, samples) -> dict:
    """A method's CELL: mean and CI over `samples` (the statistical units), counts and
    the per-partner and per-seed means over the episodes `reward`."""
    mean, lo, hi = stats.mean_ci(samples, method=ci_method)
    return {
        "mean": mean,
        "ci95": [lo, hi],
        "n_units": int(samples.size),
        "n_episodes": int(reward.size),
        "n_seeds": int(len(np.unique(seed))),
        "per_partner": {
            p: float(reward[partner == p].mean())
            for p in _ordered(partner, _partner_order())
        },
        "per_seed": {str(s): float(reward[seed == s].mean()) for s in np.unique(seed)},
    }


def _partner_order():
    return tuple(dict.fromkeys(EVAL_PARTNERS))


def _table(cols, mask, methods, ci_method, unit) -> tuple[dict, int, int]:
    """(table, cells whose episodes all had one value, cells) of the selected records.
    Cells are (layout, seed, partner); the paired tests match each method's mean per
    (layout, partner)."""
    out, samples, items, same, n_cells = {}, {}, {}, 0, 0
    for m in methods:
        sel = mask & (cols["method"] == m)
        r = cols["team_reward"][sel]
        lay, seed, partner = (
            cols["layout"][sel],
            cols["seed"][sel],
            cols["partner"][sel],
        )
        cells = _group(r, lay, seed, partner).values()
        same += sum(len(v) > 1 and min(v) == max(v) for v in cells)
        n_cells += len(cells)
        x = (
            r
            if unit == "episode"
            else np.array([np.mean(v) for v in cells], np.float64)
        )
        out[m] = _cell(r, seed, partner, ci_method, x)
        samples[m] = x
        items[m] = {k: float(np.mean(v)) for k, v in _group(r, lay, partner).items()}
    table = {
        "methods": out,
        "tests": stats.pairwise_tests(samples, order=methods),
        "paired_tests": stats.paired_tests(items, order=methods),
    }
    return table, same, n_cells


def summarise(
    episodes, ci_method: str = "t", methods=METHODS, unit: str = "cell"
) -> dict:
    """Per-episode records (FIELDS) -> the results dict (module doc), validated.

    Each method is summarised over its units (`unit`: "cell", the mean of each layout,
    seed and partner; or "episode") of all seeds and partners; tests are Holm-adjusted
    within each layout's table and within the pooled one. Pooled are the layouts' units
    together, for the methods present on every layout.
    """
    if unit not in UNITS:
        raise ValueError(f"unknown statistical unit {unit!r}: use {' or '.join(UNITS)}")
    cols = _columns(episodes)
    unknown = sorted(set(cols["method"].tolist()) - set(methods))
    if unknown:
        raise ValueError(
            f"unknown method(s) {', '.join(unknown)}; known: {', '.join(methods)}"
        )

    layouts = _ordered(cols["layout"], PAPER_LAYOUTS)
    results = {"layouts": {}}
    present, same, cells = None, 0, 0
    for lay in layouts:
        mask = cols["layout"] == lay
        ms = _ordered(cols["method"][mask], methods)
        present = set(ms) if present is None else present & set(ms)
        results["layouts"][lay], k, n = _table(cols, mask, ms, ci_method, unit)
        same, cells = same + k, cells + n
    pooled = [m for m in methods if m in present]
    everything = np.ones(len(cols["method"]), bool)
    results["pooled"] = _table(cols, everything, pooled, ci_method, unit)[0]
    results["pooled"]["layouts"] = layouts
    results["meta"] = {
        "ci": ci_method,
        "ci_level": stats.CI_LEVEL,
        "test": "Mann-Whitney U, two-sided",
        "adjust": "Holm",
        "alpha": ALPHA,
        "unit": unit,
        "cells_with_identical_episodes": round(same / max(cells, 1), 4),
    }
    validate(results, methods)
    return results


# ---- schema ------------------------------------------------------------------------


def _write_atomically(path: Path, write) -> Path:
    """write(text file) into a temporary file beside `path`, then replace `path` with
    it: a reader never sees half a file, and a failed write leaves the old one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    try:
        with os.fdopen(fd, "w", newline="") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_results(run_dir, results, methods=METHODS) -> Path:
    """Validate and write RUN/results.json atomically; return its path."""
    validate(results, methods)
    return _write_atomically(
        Path(run_dir) / "results.json", lambda f: json.dump(results, f, indent=2)
    )


def load_results(path, methods=METHODS) -> dict:
    """Read and validate a results.json."""
    results = json.loads(Path(path).read_text())
    validate(results, methods)
    return results


EPISODES = "episodes.csv"


def write_episodes(run_dir, episodes) -> Path:
    """Write the per-episode records behind a results.json (FIELDS columns, one row an
    episode) to RUN/episodes.csv atomically; return its path. With them, results from
    several runs can be pooled later without their models (``pool_sources``)."""
    cols = _columns(episodes)

    def write(f):
        w = csv.writer(f)
        w.writerow(FIELDS)
        w.writerows(zip(*(cols[k].tolist() for k in FIELDS), strict=True))

    return _write_atomically(Path(run_dir) / EPISODES, write)


def read_episodes(path) -> dict[str, np.ndarray]:
    """The columns of an episodes.csv (write_episodes); ValueError naming the file and
    line on a wrong header or a value that does not parse."""
    path = Path(path)
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows or tuple(rows[0]) != FIELDS:
        raise ValueError(f"{path}: the header must be {','.join(FIELDS)}")
    if len(rows) < 2:
        raise ValueError(f"{path}: no episodes")
    out = {k: [] for k in FIELDS}
    for n, row in enumerate(rows[1:], start=2):
        try:
            if len(row) != len(FIELDS):
                raise ValueError(f"{len(row)} fields")
            rec = dict(zip(FIELDS, row, strict=True))
            for k in ("seed", "episode"):
                rec[k] = int(rec[k])
            rec["team_reward"] = float(rec["team_reward"])
            if not math.isfinite(rec["team_reward"]):
                raise ValueError("a team reward that is not finite")
        except ValueError as exc:
            raise ValueError(f"{path}, line {n}: {exc}") from None
        for k in FIELDS:
            out[k].append(rec[k])
    return _columns(out)


BEHAVIOUR_KEYS = ("per_partner_wait", "per_partner_belief")


def pool_sources(sources, unit: str = "cell", methods=METHODS) -> tuple[dict, dict]:
    """Pool evaluations made apart: `sources` are directories, each with an episodes.csv
    and the results.json written beside it (eval.py). Returns (the columns of all
    their episodes, the results dict over them: every layout's table and the tests
    pooled over the layouts, as one evaluation of all of them would give, with the
    sources' per-partner behaviour kept in the layout cells and ``meta["sources"]``).
    ValueError if a (layout, method) is in two sources, or the sources were evaluated
    differently (greedy against sampled learners, inferred against labelled beliefs)."""
    if not sources:
        raise ValueError("no sources to pool")
    parts, owner, metas = [], {}, {}
    for src in map(Path, sources):
        if not (src / EPISODES).is_file():
            raise ValueError(
                f"{src} has no {EPISODES} (evaluate it with eval.py --run "
                f"{src}; evaluations before episodes.csv existed lack it)"
            )
        cols = read_episodes(src / EPISODES)
        res = (
            load_results(src / "results.json", methods)
            if (src / "results.json").is_file()
            else {}
        )
        for lay, m in dict.fromkeys(
            zip(cols["layout"].tolist(), cols["method"].tolist(), strict=True)
        ):
            if (lay, m) in owner:
                raise ValueError(f"{lay} {m} is in both {owner[lay, m]} and {src}")
            owner[lay, m] = src
        metas[src] = res.get("meta", {})
        parts.append((src, cols, res))
    for key in ("greedy_learner", "belief"):
        seen = {str(m.get(key)) for m in metas.values() if key in m}
        if len(seen) > 1:
            raise ValueError(
                f"the sources differ in {key} ({', '.join(sorted(seen))}); "
                "pool evaluations made the same way"
            )
    cols = {k: np.concatenate([c[k] for _, c, _ in parts]) for k in FIELDS}
    results = summarise(cols, unit=unit, methods=methods)
    for src, _, res in parts:  # the behaviour eval.py measured beside each cell
        for lay, table in res.get("layouts", {}).items():
            for m, cell in table["methods"].items():
                if owner.get((lay, m)) == src and lay in results["layouts"]:
                    results["layouts"][lay]["methods"][m].update(
                        {k: cell[k] for k in BEHAVIOUR_KEYS if k in cell}
                    )
    first = next(iter(metas.values()))
    results["meta"].update(
        {k: first[k] for k in ("greedy_learner", "belief", "partners") if k in first}
    )
    results["meta"]["sources"] = [
        {
            "path": str(src),
            "layouts": list(dict.fromkeys(c["layout"].tolist())),
            "methods": list(dict.fromkeys(c["method"].tolist())),
            "episodes_per_partner": metas[src].get("episodes_per_partner"),
        }
        for src, c, _ in parts
    ]
    return cols, results


# ---- report.md ---------------------------------------------------------------------
