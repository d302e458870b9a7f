"""The evaluation of a sweep (``eval.py --run SWEEP``): every grid point's learners
against the rule-based partners, one vmapped rollout per method over all points and
seeds, and per point the mean and 95% CI over replicates, its rank and a paired test
against a reference point.

The statistical unit is the replicate: one seed's learner, its value the mean team
reward over the partners (the C.2 list, as a method's mean) and episodes. With
`population` swept (``--populations P``), a setting is the points that differ only in
the population, and its replicates are population x seed. Settings are compared with
the reference by a paired t-test over the (population, seed) replicates they share
(``scipy.stats.ttest_rel``; with 4 replicates a Wilcoxon signed-rank test cannot go
below p = 0.125), Holm-adjusted over the settings of a method. Points whose learners
differ in their network, their kitchen (``kitchen``) or their belief model (another
population's) roll out apart; the rest share one rollout. Writes SWEEP/results.json
(a ``grid`` section), SWEEP/sweep.md, SWEEP/sweep_episodes.csv and PNG figures in
SWEEP/figures/ (a line plot per swept field; with two or more fields, a heatmap per
pair, averaged over the others).
"""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import jax
import numpy as np
from scipy import stats as sps

from jaxtrust.eval import evaluation, figures, stats
from jaxtrust.kitchen import partners
from jaxtrust.pipeline import provenance
from jaxtrust.pipeline.cli import UsageError, load_run
from jaxtrust.pipeline.sweep import SWEEP_FILE

# the PPOConfig fields that make the network (ppo.network_of)
NETWORK_FIELDS = (
    "network",
    "hidden",
    "activation",
    "backbone",
    "gate_prior",
    "gate_init",
    "gate_shared",
    "gate_impl",
)
UNIT = "replicate: one seed's learner, the mean over partners and episodes"
# fields whose points are replicates of one setting, not settings of their own
REPLICATE_FIELDS = ("population", "layout")
UNIT_LAYOUTS = (
    "replicate: one seed's learner of one population on one layout (layout x "
    "population x seed), the mean over partners and episodes"
)
UNIT_POPULATIONS = (
    "replicate: one population's seed's learner (population x seed), the mean over "
    "partners and episodes"
)


def _matches(value, given: str) -> bool:
    """Whether a point's value of a field is the --reference value `given`."""
    if _is_number(value):
        try:
            return bool(np.isclose(float(value), float(given)))
        except ValueError:
            return False
    return str(value).lower() == given.lower()


def is_sweep(run: Path) -> bool:
    return (Path(run) / SWEEP_FILE).is_file()


def reference_of(record: dict, spec: str | None) -> str:
    """The point named by --reference FIELD=V,... (every field given must match; the
    default: g0), UsageError for an unknown field or no or several matches."""
    pts = record["points"]
    if not spec:
        return pts[0]["name"]
    want = {}
    for part in spec.split(","):
        field, eq, value = part.partition("=")
        if not eq or field.strip() not in record["grid"]:
            raise UsageError(
                f"--reference {part!r}: give FIELD=VALUE with FIELD one of "
                f"{', '.join(record['fields'])}"
            )
        want[field.strip()] = value.strip()
    hits = [p for p in pts if all(_matches(p["values"][f], v) for f, v in want.items())]
    if not set(REPLICATE_FIELDS) & set(want):  # a setting: a point per replicate set
        hits = [p for p in hits if _setting(record, p) == _setting(record, hits[0])]
        hits = hits[:1]
    if len(hits) != 1:
        raise UsageError(
            f"--reference {spec}: matches {len(hits)} points, not one (give a value "
            "for every swept field)"
        )
    return hits[0]["name"]


def _setting(record: dict, point: dict) -> tuple:
    """A point's values of the swept fields other than the population."""
    return tuple(
        json.dumps(point["values"][f])
        for f in record["fields"]
        if f not in REPLICATE_FIELDS
    )


def _replicate(point: dict) -> tuple:
    """(layout, population) of a point: what its seeds replicate beside."""
    v = point["values"]
    return (v.get("layout", ""), v.get("population", 0))


def _replicate_name(point: dict) -> str:
    layout, pop = _replicate(point)
    return f"{layout}:{pop}" if layout else str(pop)


def rollout_key(cfg, run: Path, method: str) -> tuple:
    """What a point's learners are played with beside the rule-based partners: their
    network, their kitchen and, for a belief method, its settings and model digest.
    Points with one key share a rollout."""
    ppo = evaluation.method_ppo(cfg, method)
    key = (tuple(getattr(ppo, f) for f in NETWORK_FIELDS), cfg.kitchen)
    if evaluation.uses_belief(method):
        stages = json.loads((run / "summary.json").read_text())["stages"]
        key += (cfg.inference, stages["inference"]["digest"])
    return key


def evaluate(sweep: Path, episodes: int, seed: int = 0) -> dict:
    """{method: rewards [points, seeds, partners, episodes]} of every method all points
    trained, the points' agents stacked into one rollout per method."""
    record = json.loads((sweep / SWEEP_FILE).read_text())
    runs = [sweep / "points" / p["name"] for p in record["points"]]
    cfgs = [load_run(r) for r in runs]
    methods = [
        m
        for m in evaluation.trained_methods(runs[0])
        if all(m in evaluation.trained_methods(r) for r in runs)
    ]
    if not methods:
        raise UsageError(f"{sweep}: no method is trained in every point")
    out = {}
    for m in methods:
        agents = [
            evaluation.load_agents(c, r, m)[1] for c, r in zip(cfgs, runs, strict=True)
        ]
        # points with one network (a grid over gate_shared or gate_prior has
        # several), one kitchen and one belief model share a rollout
        shared: dict = {}
        for k, (c, r) in enumerate(zip(cfgs, runs, strict=True)):
            shared.setdefault(rollout_key(c, r, m), []).append(k)
        rew = [None] * len(runs)
        for ks in shared.values():
            mine = [agents[k] for k in ks]
            stacked = jax.tree.map(lambda *xs: np.concatenate(xs), *mine)
            r = evaluation.evaluate_method(
                cfgs[ks[0]], runs[ks[0]], m, episodes, seed=seed, agents=stacked
            )
            r = r.reshape((len(ks), cfgs[0].seeds) + r.shape[1:])
            for j, k in enumerate(ks):
                rew[k] = r[j]
        out[m] = np.stack(rew)
    return out


def settings_of(record: dict) -> list[list[int]]:
    """The point indices of each setting (the points that differ only in the
    population, in population order), in order of first appearance."""
    groups: dict = {}
    for k, p in enumerate(record["points"]):
        groups.setdefault(_setting(record, p), []).append(k)
    rep = lambda k: _replicate(record["points"][k])  # noqa: E731
    return [sorted(ks, key=rep) for ks in groups.values()]


def summarise(record: dict, rewards: dict, reference: str) -> dict:
    """The results.json ``grid`` section (module docstring)."""
    pts = record["points"]
    fields = [f for f in record["fields"] if f not in REPLICATE_FIELDS]
    sets = settings_of(record)
    ref = next(
        i for i, ks in enumerate(sets) if reference in [pts[k]["name"] for k in ks]
    )

    def ids(ks, seeds):  # each replicate's (population, seed)
        return [(*_replicate(pts[k]), s) for k in ks for s in range(seeds)]

    methods = {}
    for m, rew in rewards.items():
        per_point = rew.mean(axis=(2, 3))  # [points, seeds]
        seeds = per_point.shape[1]
        reps = [np.concatenate([per_point[k] for k in ks]) for ks in sets]
        means = np.array([r.mean() for r in reps])
        rank = np.argsort(np.argsort(-means, kind="stable"), kind="stable") + 1
        rows, ps = [], []
        ref_ids = dict(zip(ids(sets[ref], seeds), reps[ref], strict=True))
        for i, ks in enumerate(sets):
            row = {
                "point": ",".join(pts[k]["name"] for k in ks),
                "values": {f: pts[ks[0]]["values"][f] for f in fields},
                "mean": round(float(means[i]), 3),
                "per_replicate": [round(float(x), 3) for x in reps[i]],
                "rank": int(rank[i]),
            }
            if len(ks) > 1 or set(REPLICATE_FIELDS) & set(record["fields"]):
                row["per_population"] = {
                    _replicate_name(pts[k]): round(float(per_point[k].mean()), 3)
                    for k in ks
                }
            if len(reps[i]) >= 2:
                _, lo, hi = stats.mean_ci(reps[i])
                row.update(ci_low=round(lo, 3), ci_high=round(hi, 3))
            if i != ref:
                mine = dict(zip(ids(ks, seeds), reps[i], strict=True))
                both = [r for r in mine if r in ref_ids]
                a = np.array([mine[r] for r in both])
                b = np.array([ref_ids[r] for r in both])
                d = a - b
                if len(d) >= 2 and np.any(d != d[0]):
                    t = sps.ttest_rel(a, b)
                    tv, pv = float(t.statistic), float(t.pvalue)
                else:  # no spread of the differences: no test
                    tv, pv = 0.0, 1.0
                row["vs_reference"] = {
                    "paired": len(d),
                    "mean_diff": round(float(d.mean()), 3),
                    "t": round(tv, 4),
                    "p": pv,
                }
                ps.append((len(rows), pv))
            rows.append(row)
        if ps:
            for (i, _), q in zip(ps, stats.holm([p for _, p in ps]), strict=True):
                rows[i]["vs_reference"]["p_holm"] = float(q)
        methods[m] = rows
    populations = sorted({p["values"].get("population", 0) for p in pts})
    return {
        "fields": fields,
        "values": {
            f: v for f, v in record["grid"].items() if f not in REPLICATE_FIELDS
        },
        "populations": populations,
        "reference": rows[ref]["point"] if methods else reference,
        "unit": UNIT_LAYOUTS
        if "layout" in record["fields"]
        else UNIT_POPULATIONS
        if "population" in record["fields"]
        else UNIT,
        "test": "paired t-test over replicates against the reference, Holm over "
        "settings",
        "methods": methods,
    }


def _paired(a, b) -> tuple[float, float]:
    """(paired t-test p, Wilcoxon signed-rank p) of a against b; 1 without spread."""
    d = a - b
    if len(d) < 2 or np.all(d == d[0]):
        return 1.0, 1.0
    return float(sps.ttest_rel(a, b).pvalue), float(sps.wilcoxon(a, b).pvalue)


def _cells(record: dict, ks, rew) -> np.ndarray:
    """The (layout, partner) cells of a setting's rewards [points, seeds, partners,
    episodes]: per layout and partner, the mean over its replicates and episodes."""
    layouts = [_replicate(record["points"][k])[0] for k in ks]
    return np.concatenate(
        [
            rew[[i for i, x in enumerate(layouts) if x == lay]].mean(axis=(0, 1, 3))
            for lay in dict.fromkeys(layouts)
        ]
    )


def compare_methods(record: dict, rewards: dict, reference: str = "trustpomdp"):
    """Per setting, every other method against `reference` (the verdict's question):
    paired over the (population, seed) replicates, the mean difference and its 95%
    t-interval, the paired t-test and Wilcoxon p, and the minimum detectable
    difference at 80% power; paired over the partners (each a cell: the mean over
    replicates and episodes), Wilcoxon's p; and the paper's statistic, Mann-Whitney
    over episodes. Holm over the methods compared, per statistic. [] when `reference`
    is not trained."""
    if reference not in rewards:
        return []
    pts, out = record["points"], []
    fields = [f for f in record["fields"] if f not in REPLICATE_FIELDS]
    for ks in settings_of(record):
        base = rewards[reference][ks]  # [points, seeds, partners, episodes]
        rows = []
        for m, rew in rewards.items():
            if m == reference:
                continue
            mine = rew[ks]
            a, b = mine.mean(axis=(2, 3)).ravel(), base.mean(axis=(2, 3)).ravel()
            d = a - b
            t_p, w_p = _paired(a, b)
            cells = _paired(_cells(record, ks, mine), _cells(record, ks, base))[1]
            row = {
                "method": m,
                "mean": round(float(a.mean()), 3),
                "reference_mean": round(float(b.mean()), 3),
                "mean_diff": round(float(d.mean()), 3),
                "replicates": len(d),
                "t_p": t_p,
                "wilcoxon_p": w_p,
                "partner_cells_wilcoxon_p": cells,
                "mde": round(stats.paired_mde(float(np.std(d, ddof=1)), len(d)), 3)
                if len(d) >= 2
                else None,
                "episodes_mann_whitney_p": stats.mann_whitney(mine, base)["p"],
            }
            if len(d) >= 2:
                _, lo, hi = stats.mean_ci(d)
                row.update(diff_ci_low=round(lo, 3), diff_ci_high=round(hi, 3))
            rows.append(row)
        for key in (
            "t_p",
            "wilcoxon_p",
            "partner_cells_wilcoxon_p",
            "episodes_mann_whitney_p",
        ):
            for r, q in zip(rows, stats.holm([r[key] for r in rows]), strict=True):
                r[key + "_holm"] = float(q)
        out.append(
            {
                "setting": ",".join(pts[k]["name"] for k in ks),
                "values": {f: pts[ks[0]]["values"][f] for f in fields},
                "reference": reference,
                "methods": rows,
            }
        )
    return out


def methods_markdown(compared: list) -> list[str]:
    """The method comparison's tables (compare_methods), one per setting."""
    lines = []
    for c in compared:
        vals = ", ".join(f"{f}={_fmt(v)}" for f, v in c["values"].items())
        lines += [
            f"## Methods against {c['reference']}, {c['setting']}"
            + (f" ({vals})" if vals else ""),
            "",
            "Paired over replicates (population x seed): the difference, its 95% CI, "
            "the paired t-test and Wilcoxon p (Holm over the methods) and the minimum "
            "detectable difference at 80% power; Wilcoxon over the partner cells; the "
            "paper's statistic, Mann-Whitney over episodes (a greedy learner's "
            "episodes beside one partner repeat: not independent).",
            "",
            "| method | mean | diff | 95% CI | t p (Holm) | Wilcoxon p (Holm) | MDE "
            "| partner cells p (Holm) | episodes p (Holm) |",
            "|---|---:|---:|---|---:|---:|---:|---:|---:|",
        ]
        for r in c["methods"]:
            ci = (
                f"{r['diff_ci_low']:+.1f} to {r['diff_ci_high']:+.1f}"
                if "diff_ci_low" in r
                else "-"
            )
            mde = f"{r['mde']:.1f}" if r["mde"] is not None else "-"
            lines.append(
                f"| {r['method']} | {r['mean']:.1f} | {r['mean_diff']:+.1f} | {ci} "
                f"| {r['t_p_holm']:.3g} | {r['wilcoxon_p_holm']:.3g} | {mde} "
                f"| {r['partner_cells_wilcoxon_p_holm']:.3g} "
                f"| {r['episodes_mann_whitney_p_holm']:.3g} |"
            )
        lines.append("")
    return lines


def markdown(grid: dict, episodes: int) -> str:
    lines = [
        "# Sweep evaluation",
        "",
        f"Against the rule-based partners ({len(partners.EVAL_PARTNERS)} entries, "
        f"{episodes} episodes each). Unit: {grid['unit']}. Test: {grid['test']}; "
        f"reference {grid['reference']}."
        + (
            f" Populations {', '.join(map(str, grid['populations']))}, pooled per "
            "setting."
            if len(grid.get("populations", [])) > 1
            else ""
        ),
        "",
    ]
    for m, rows in grid["methods"].items():
        lines += [
            f"## {m}",
            "",
            "| point | " + " | ".join(grid["fields"]) + " | mean | 95% CI | rank "
            "| diff to reference | p (Holm) |",
            "|---|" + "---|" * len(grid["fields"]) + "---:|---|---:|---:|---:|",
        ]
        for r in rows:
            ci = f"{r['ci_low']:.1f} to {r['ci_high']:.1f}" if "ci_low" in r else "-"
            vs = r.get("vs_reference")
            diff = f"{vs['mean_diff']:+.1f}" if vs else "(reference)"
            p = f"{vs['p_holm']:.3g}" if vs else "-"
            vals = " | ".join(_fmt(r["values"][f]) for f in grid["fields"])
            lines.append(
                f"| {r['point']} | {vals} | {r['mean']:.1f} | {ci} | {r['rank']} "
                f"| {diff} | {p} |"
            )
        lines.append("")
    lines += methods_markdown(grid.get("methods_compared", []))
    return "\n".join(lines)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _fmt(v) -> str:
    """A swept value as the tables and figures show it (numbers in %g)."""
    return f"{v:g}" if _is_number(v) else str(v)


def _levels(rows, field: str) -> list:
    """The distinct values of a swept field in the rows, numbers in order, others
    (a gate option's names, booleans) as the grid gave them."""
    vals = list(dict.fromkeys(r["values"][field] for r in rows))
    return sorted(vals) if all(_is_number(v) for v in vals) else vals


def draw(grid: dict, out: Path) -> list[Path]:
    """A line plot (mean and CI against the value) per field and method set, and for
    two or more fields a heatmap of each pair per method (mean over the other
    fields)."""
    out.mkdir(parents=True, exist_ok=True)
    fields = grid["fields"]
    paths = []
    for f in fields:
        fig = figures._figure((640, 400))
        ax = fig.add_subplot()
        for m, rows in grid["methods"].items():
            xs = _levels(rows, f)
            mean = [
                np.mean([r["mean"] for r in rows if r["values"][f] == x]) for x in xs
            ]
            numeric = all(_is_number(x) for x in xs)
            ax.plot(xs if numeric else range(len(xs)), mean, marker="o", label=m)
        if numeric and all(x > 0 for x in xs) and max(xs) / min(xs) >= 10:
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(range(len(xs)), [_fmt(x) for x in xs])
        ax.set_xlabel(f)
        ax.set_ylabel("team reward per episode (mean over replicates)")
        ax.legend()
        paths.append(figures._save(fig, out / f"sweep_{f}.png"))
    for a, b in itertools.combinations(fields, 2):
        for m, rows in grid["methods"].items():
            xa, xb = _levels(rows, a), _levels(rows, b)
            z = np.array(
                [
                    [
                        np.mean(
                            [
                                r["mean"]
                                for r in rows
                                if r["values"][a] == u and r["values"][b] == v
                            ]
                        )
                        for u in xa
                    ]
                    for v in xb
                ]
            )
            fig = figures._figure((640, 480))
            ax = fig.add_subplot()
            im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(xa)), [_fmt(u) for u in xa])
            ax.set_yticks(range(len(xb)), [_fmt(v) for v in xb])
            ax.set_xlabel(a)
            ax.set_ylabel(b)
            ax.set_title(m)
            fig.colorbar(im, ax=ax, label="team reward per episode")
            paths.append(figures._save(fig, out / f"sweep_{m}_{a}_{b}.png"))
    return paths


def main(sweep: Path, episodes: int, reference: str | None) -> int:
    """eval.py --run SWEEP: evaluate, write the files, print the table."""
    record = json.loads((sweep / SWEEP_FILE).read_text())
    ref = reference_of(record, reference)
    rewards = evaluate(sweep, episodes)
    grid = summarise(record, rewards, ref)
    grid["methods_compared"] = compare_methods(record, rewards)
    results = {"grid": grid, "meta": {"episodes": episodes, **provenance.collect()}}
    (sweep / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    text = markdown(grid, episodes)
    (sweep / "sweep.md").write_text(text + "\n")
    draw(grid, sweep / "figures")
    names = [p["name"] for p in record["points"]]
    with open(sweep / "sweep_episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["point", "method", "seed", "partner", "partner_index", "episode"]
            + ["team_reward"]
        )
        for m, rew in rewards.items():
            for (k, s, q, e), x in np.ndenumerate(rew):
                name = partners.EVAL_PARTNERS[q]
                w.writerow([names[k], m, s, name, q, e, float(x)])
    print(text)
    return 0


def read_rewards(sweep: Path, record: dict) -> dict:
    """{method: rewards [points, seeds, partners, episodes]} from an evaluated
    sweep's sweep_episodes.csv (UsageError when it is missing or incomplete)."""
    path = Path(sweep) / "sweep_episodes.csv"
    if not path.is_file():
        raise UsageError(f"{sweep} is not evaluated (no sweep_episodes.csv)")
    index = {p["name"]: k for k, p in enumerate(record["points"])}
    cells: dict = {}
    # the C.2 list names some partners twice (other settings): without the
    # partner_index column, the j-th row of a name is its j-th entry
    seen: dict = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            if r.get("partner_index") not in (None, ""):
                q = int(r["partner_index"])
            else:
                at = (r["point"], r["method"], r["seed"], r["episode"], r["partner"])
                j = seen[at] = seen.get(at, -1) + 1
                entries = [
                    i for i, n in enumerate(partners.EVAL_PARTNERS) if n == r["partner"]
                ]
                q = entries[j]
            key = (index[r["point"]], int(r["seed"]), q, int(r["episode"]))
            cells.setdefault(r["method"], {})[key] = float(r["team_reward"])
    out = {}
    for m, got in cells.items():
        shape = tuple(max(k[i] for k in got) + 1 for i in range(4))
        if shape[0] != len(index) or len(got) != int(np.prod(shape)):
            raise UsageError(f"{path}: {m}'s episodes do not fill every point")
        rew = np.zeros(shape)
        for k, x in got.items():
            rew[k] = x
        out[m] = rew
    return out


def pool(sources, out: Path) -> int:
    """eval.py --pool SWEEP_A SWEEP_B ... --out DIR: evaluated sweeps of one grid on
    other layouts as one, each layout's points replicates of their setting (layout x
    population x seed), without loading a model. Writes DIR/results.json (its grid
    section, the sources), DIR/sweep.md and the figures."""
    records, rewards = [], []
    for s in sources:
        if not is_sweep(s):
            raise UsageError(f"--pool: {s} is not a sweep, and the others are")
        rec = json.loads((Path(s) / SWEEP_FILE).read_text())
        records.append(rec)
        rewards.append(read_rewards(s, rec))
    layouts = [Path(r["base"]["layout"]).stem for r in records]
    if len(set(layouts)) != len(layouts):
        raise UsageError(f"--pool: two sweeps on one layout ({', '.join(layouts)})")
    grids = {json.dumps([r["fields"], r["grid"]]) for r in records}
    methods = set.intersection(*(set(r) for r in rewards))
    shapes = {tuple(rw[m].shape[1:]) for rw in rewards for m in methods}
    if len(grids) > 1:
        raise UsageError("--pool: the sweeps' grids differ (fields or values)")
    if not methods or len(shapes) > 1:
        raise UsageError(
            "--pool: the sweeps share no method evaluated alike (seeds, partners, "
            "episodes)"
        )
    record = {
        "fields": ["layout", *records[0]["fields"]],
        "grid": {"layout": layouts, **records[0]["grid"]},
        "points": [
            {"name": f"{lay}/{p['name']}", "values": {"layout": lay, **p["values"]}}
            for lay, r in zip(layouts, records, strict=True)
            for p in r["points"]
        ],
    }
    pooled = {m: np.concatenate([rw[m] for rw in rewards]) for m in sorted(methods)}
    grid = summarise(record, pooled, reference_of(record, None))
    grid["methods_compared"] = compare_methods(record, pooled)
    episodes = next(iter(shapes))[-1]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {
        "grid": grid,
        "meta": {
            "episodes": episodes,
            "sources": [str(s) for s in sources],
            **provenance.collect(),
        },
    }
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    text = markdown(grid, episodes)
    (out / "sweep.md").write_text(text + "\n")
    draw(grid, out / "figures")
    print(text)
    return 0
