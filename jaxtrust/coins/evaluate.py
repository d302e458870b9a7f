"""Evaluation of a coin run (``python eval.py --run RUN`` on a coin run): D.4, Fig. 20.

Every seed's learner of each method (trustpomdp, pomdp) plays each of the eight ABI
partners in blocks of ``partner_switch_episodes`` (5) episodes in a row, the belief
carried across a block as in training (coplay.play; one jitted vmapped rollout per
method). The learner acts greedily (its most probable action); low-ability partners
sample, and the game's contested-cell coin flips are random, so episodes differ.
Written: RUN/results.json (results_io.summarise's schema; the layout is the coin layout,
the partners the eight members), RUN/figures/coin_team_reward.png (Fig. 20: team
reward per partner type, both methods, 95% t-intervals over all seeds' episodes),
RUN/figures/team_reward.png and RUN/report.md.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from jaxtrust.coins import coplay, repeated, stage, trustor
from jaxtrust.coins.config import METHODS, is_coin_config, load_run
from jaxtrust.coins.infer import heldout_table
from jaxtrust.coins.stage import traits_table
from jaxtrust.eval import figures, report, stats
from jaxtrust.eval import results as results_io
from jaxtrust.pipeline import provenance
from jaxtrust.pipeline.cli import UsageError, fail

TITLE = "Coin game: TrustPOMDP against POMDP (appendix D, Fig. 20)"


def is_coin_run(run) -> bool:
    """True if run/config.json is a coin run's (``"env": "coins"``)."""
    path = Path(run) / "config.json"
    try:
        return is_coin_config(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError):
        return False


def trained_methods(run: Path) -> list[str]:
    return [m for m in METHODS if (Path(run) / "models" / m).is_dir()]


def evaluate_method(cfg, run: Path, method: str, blocks: int, seed: int = 0) -> dict:
    """coplay.play records {name: [seeds, 8, blocks * 5, ...]} of a trained method,
    with ``objective``: the return the learner was trained on (its Eq. 2 weights on
    its own and the partner's returns)."""
    _, params = coplay.coin_env(cfg, run, method == "trustpomdp")
    _, agents = trustor.load_agents(cfg, run, method)
    rec = trustor.member_returns(cfg, method, params, agents, blocks, seed=seed)
    alpha, beta = cfg.ego_weights
    rec["objective"] = alpha * rec["ego"] + beta * (rec["team"] - rec["ego"])
    return rec


def round_table(recs: dict, ms) -> str:
    """The repeated game round by round: per method and partner type, the share of
    episodes in which the ego and the partner steal in each round, and the ego's
    mean own reward in it."""
    rounds = next(iter(recs.values()))["rounds/ego"].shape[-1]
    head = " | ".join(f"r{r + 1}" for r in range(rounds))
    rows = [
        f"| method | partner | per round | {head} |",
        "|---|---|---|" + "---:|" * rounds,
    ]
    for method, rec in recs.items():
        for k, m in enumerate(ms):
            for label, key, fmt in (
                ("ego steals", "rounds/ego_stole", "{:.2f}"),
                ("partner steals", "rounds/partner_stole", "{:.2f}"),
                ("ego reward", "rounds/ego", "{:.1f}"),
            ):
                v = rec[key][:, k].mean((0, 1))
                rows.append(
                    f"| {method} | {m.name} | {label} | "
                    + " | ".join(fmt.format(x) for x in v)
                    + " |"
                )
    return "\n".join(rows)


def records(layout: str, method: str, team: np.ndarray, ms) -> list[dict]:
    """Flat per-episode rows for results.summarise from team [seeds, members,
    episodes] and the members `ms`."""
    names = [m.name for m in ms]
    return [
        {
            "layout": layout,
            "method": method,
            "seed": s,
            "partner": names[p],
            "episode": e,
            "team_reward": float(team[s, p, e]),
        }
        for p in range(team.shape[1])
        for s in range(team.shape[0])
        for e in range(team.shape[2])
    ]


def partner_cells(recs: dict, ms, key: str = "team") -> dict:
    """{method: {member: {"mean", "ci95", "n"}}}: 95% t-interval of `key` (team or
    ego return) over every seed's episodes with that member."""
    out = {}
    for method, rec in recs.items():
        out[method] = {}
        for k, m in enumerate(ms):
            x = rec[key][:, k].reshape(-1)
            mean, lo, hi = stats.mean_ci(x)
            out[method][m.name] = {"mean": mean, "ci95": [lo, hi], "n": int(x.size)}
    return out


def short(name: str) -> str:
    """'highA_lowB_highI' -> 'A+ B- I+' ('highA_highB_highI_tft' -> 'A+ B+ I+ tft')."""
    parts = name.split("_")
    return " ".join(
        [p[-1] + ("+" if p.startswith("high") else "-") for p in parts[:3]] + parts[3:]
    )


def figure(
    cells: dict, path: Path, names, size_px=(900, 420), ylabel="team reward per episode"
) -> Path:
    """Fig. 20: grouped bars of team reward per partner type (`names`) with 95%
    CIs."""
    methods = list(cells)
    fig = figures._figure(size_px)
    ax = fig.subplots()
    x = np.arange(len(names))
    width = 0.8 / max(len(methods), 1)
    for j, method in enumerate(methods):
        c = [cells[method][n] for n in names]
        mean = np.array([v["mean"] for v in c])
        lo, hi = (
            np.array([v["ci95"][0] for v in c]),
            np.array([v["ci95"][1] for v in c]),
        )
        ax.bar(
            x + (j - (len(methods) - 1) / 2) * width,
            mean,
            width=width,
            label=method,
            color=figures.METHOD_COLOURS.get(method, "#7f7f7f"),
            yerr=np.stack([mean - lo, hi - mean]),
            capsize=3,
        )
    ax.set_xticks(x, [short(n) for n in names], fontsize=8)
    ax.set_xlabel("partner type (ability, benevolence, integrity)")
    ax.set_ylabel(ylabel)
    ax.axhline(0, color="black", lw=0.6)
    ax.legend(fontsize=8)
    fig.subplots_adjust(bottom=0.15, left=0.08, right=0.98, top=0.95)
    return figures._save(fig, path)


def _fmt_ci(c) -> str:
    return f"{c['mean']:.2f} [{c['ci95'][0]:.2f}, {c['ci95'][1]:.2f}]"


def expected_above(ms) -> tuple[list[str], str]:
    """The partner types TrustPOMDP is expected to beat POMDP beside, and their words:
    the one-shot game's low-benevolence types (D.4), the repeated game's
    reciprocators and deceivers (where the memoryless policy cannot tell them from
    the thief before they move)."""
    if [m.name for m in ms] == [m.name for m in repeated.members()]:
        thief = repeated.Strategy.THIEF
        names = [m.name for m in ms if m.profile != thief]
        return names, "the reciprocators and the deceivers"
    return [m.name for m in ms if m.label[1] == 0], "the four low-benevolence types"


def comparison(cells: dict, recs: dict, ms, key: str = "team") -> tuple[str, dict]:
    """Per-partner table of `key` (TrustPOMDP against POMDP, difference, Mann-Whitney
    p) and the issue's check: TrustPOMDP >= POMDP on every type, clearly above (CIs
    apart and p < 0.05) on the expected ones (expected_above)."""
    a, b = "trustpomdp", "pomdp"
    if a not in cells or b not in cells:
        return "Both trustpomdp and pomdp are needed for the comparison.", {}
    rows = [
        "| partner | A,B,I | trustpomdp | pomdp | difference | Mann-Whitney p |",
        "|---|---|---:|---:|---:|---:|",
    ]
    verdict = {"at_least": [], "significantly_below": [], "clearly_above": []}
    for k, m in enumerate(ms):
        ca, cb = cells[a][m.name], cells[b][m.name]
        test = stats.mann_whitney(
            recs[a][key][:, k].ravel(), recs[b][key][:, k].ravel()
        )
        diff = ca["mean"] - cb["mean"]
        if diff >= 0:
            verdict["at_least"].append(m.name)
        elif test["p"] < results_io.ALPHA:
            verdict["significantly_below"].append(m.name)
        if ca["ci95"][0] > cb["ci95"][1] and test["p"] < results_io.ALPHA:
            verdict["clearly_above"].append(m.name)
        rows.append(
            f"| {m.name} | {','.join(map(str, m.label))} | {_fmt_ci(ca)} | "
            f"{_fmt_ci(cb)} | {diff:+.2f} | {test['p']:.4f} |"
        )
    expect, words = expected_above(ms)
    verdict["expected_above"] = expect
    verdict["holds"] = len(verdict["at_least"]) == len(ms) and set(expect) <= set(
        verdict["clearly_above"]
    )
    text = (
        "\n".join(rows) + "\n\n"
        f"TrustPOMDP's mean is at least POMDP's on {len(verdict['at_least'])} "
        f"of {len(ms)} partner "
        f"types; significantly below (p < {results_io.ALPHA}) on "
        f"{len(verdict['significantly_below'])}"
        + (
            f" ({', '.join(verdict['significantly_below'])})"
            if verdict["significantly_below"]
            else ""
        )
        + "; clearly above (CIs apart, p < 0.05) on "
        f"{', '.join(verdict['clearly_above']) or 'none'}. The issue's expectation "
        f"(at least POMDP everywhere, clearly above beside {words}) "
        + ("holds." if verdict["holds"] else "does not hold.")
    )
    return text, verdict


def behaviour(recs: dict, ms) -> str:
    """Who took which coin: shares of episodes per method and partner type."""
    rows = [
        "| method | partner | ego own coin | ego stole | partner own coin "
        "| partner stole | steps |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for method, rec in recs.items():
        for k, m in enumerate(ms):
            v = [
                float(rec[f][:, k].mean())
                for f in (
                    "ego_own",
                    "ego_stole",
                    "partner_own",
                    "partner_stole",
                    "steps",
                )
            ]
            rows.append(
                f"| {method} | {m.name} | "
                + " | ".join(f"{x:.2f}" for x in v[:4])
                + f" | {v[4]:.1f} |"
            )
    return "\n".join(rows)


def adaptation(recs: dict, k: int, ms) -> str:
    """Mean team return by episode within a block (1 = first with a new partner), for
    low- and high-benevolence partners; TrustPOMDP's mean B signal in that episode."""
    lowb = np.array([m.label[1] == 0 for m in ms])
    head = " | ".join(f"ep {e + 1}" for e in range(k))
    rows = [f"| method | partners | {head} |", "|---|---|" + "---:|" * k]
    for method, rec in recs.items():
        team = rec["team"]  # [S, M, blocks * k]
        by_ep = team.reshape(team.shape[:2] + (-1, k))  # [S, M, blocks, k]
        for label, sel in (("low B", lowb), ("high B", ~lowb)):
            v = by_ep[:, sel].mean((0, 1, 2))
            rows.append(
                f"| {method} | {label} | " + " | ".join(f"{x:.2f}" for x in v) + " |"
            )
        if method == "trustpomdp":
            sig = rec["signals"].reshape(team.shape[:2] + (-1, k, 6))[..., 1]
            for label, sel in (("low B", lowb), ("high B", ~lowb)):
                v = sig[:, sel].mean((0, 1, 2))
                rows.append(
                    f"| {method}: belief B | {label} | "
                    + " | ".join(f"{x:.2f}" for x in v)
                    + " |"
                )
    return "\n".join(rows)


def stage_sections(run: Path) -> dict:
    """Report sections from summary.json: the partners' traits, held-out inference."""
    path = run / "summary.json"
    stages = json.loads(path.read_text()).get("stages", {}) if path.is_file() else {}
    out = {}
    rows = stages.get("coin_partners", {}).get("members")
    if rows:
        ego = (
            "the scripted ego of partner training, its mode drawn per round"
            if "steals_round_1" in rows[0]
            else "the scripted own-coin ego"
        )
        out[f"Partner traits (beside {ego})"] = traits_table(rows)
    held = stages.get("inference", {}).get("heldout")
    if held:
        acc = {
            v: ", ".join(
                f"{held['metrics'][v][d].get('accuracy', float('nan')):.3f}"
                for d in ("A", "B", "I")
            )
            for v in held["metrics"]
        }
        out["ABI inference, held-out streams"] = (
            f"{held['data']['snapshots']} held-out snapshots (every step of "
            f"{held['data']['streams_per_member']} five-episode streams per member). "
            "Snapshot accuracy A, B, I: "
            + "; ".join(f"{v} {a}" for v, a in acc.items())
            + ".\n\n"
            + heldout_table(held)
        )
    return out


def play_run(run: Path, episodes: int | None = None):
    """(config, members, blocks, {method: evaluate_method records}) of a coin run
    (UsageError if it has no trained method)."""
    cfg = load_run(run)
    methods = trained_methods(run)
    if not methods:
        raise UsageError(
            f"{run} has no trained coin methods (train.py --env coins "
            "--stages trustpomdp,pomdp)"
        )
    k = cfg.coins.partner_switch_episodes
    # default: the stage summary's blocks (trustor.eval_episodes), whose compiled
    # rollout train.py's evaluation then reuses
    blocks = math.ceil(episodes / k) if episodes else cfg.trustor.eval_episodes
    layout = Path(cfg.layout).stem
    recs = {}
    for method in methods:
        recs[method] = evaluate_method(cfg, run, method, blocks)
        print(
            f"[eval] coins {layout} {method}: mean team reward "
            f"{recs[method]['team'].mean():.2f}, ego's objective "
            f"{recs[method]['objective'].mean():.2f} over "
            f"{recs[method]['team'].size} episodes",
            file=sys.stderr,
        )
    return cfg, stage.members(cfg), blocks, recs


def reference_table(cfg, run: Path, ms, episodes: int) -> str:
    """The ego's own return of repeated.Reference's scripted egos beside each member:
    what always taking its own coin, always stealing, and the memoryless reactive
    answer (wait a step, steal back from a partner heading for the ego's coin; and in
    the last round) earn."""
    refs = repeated.reference_returns(stage.load_partners(cfg, run), episodes)
    head = " | ".join(refs)
    rows = [f"| partner | {head} |", "|---|" + "---:|" * len(refs)]
    for k, m in enumerate(ms):
        rows.append(
            f"| {m.name} | " + " | ".join(f"{v[k]:.1f}" for v in refs.values()) + " |"
        )
    rows.append(
        "| mean | " + " | ".join(f"{sum(v) / len(v):.1f}" for v in refs.values()) + " |"
    )
    return "\n".join(rows)


def main(run, episodes: int | None = None) -> int:
    """Write results.json, the figures and report.md of a coin run; 0 on success."""
    run = Path(run)
    try:
        cfg, ms, blocks, recs = play_run(run, episodes)
    except UsageError as exc:
        return fail(str(exc))
    write_run(run, cfg, ms, blocks, recs)
    return 0


def write_run(run: Path, cfg, ms, blocks: int, recs: dict) -> Path:
    """results.json, the figures and report.md of a coin run from play_run's
    records; the report's path."""
    k = cfg.coins.partner_switch_episodes
    layout = Path(cfg.layout).stem
    rows = [r for m, rec in recs.items() for r in records(layout, m, rec["team"], ms)]
    weights = list(cfg.ego_weights)
    team_only = weights == [1.0, 1.0]
    results = results_io.summarise(rows, methods=METHODS)
    cells = partner_cells(recs, ms)
    text, verdict = comparison(cells, recs, ms)
    meta = dict(
        env="coins",
        rounds=cfg.coins.rounds,
        episodes_per_partner=blocks * k,
        episodes_per_block=k,
        greedy_learner=True,
        partners=[m.name for m in ms],
        ego_reward_weights=weights,
        per_partner_ci=cells,
        expectation=verdict,
    )
    if not team_only:  # the learners' own objective decides; the team reward too
        ocells = partner_cells(recs, ms, "objective")
        otext, overdict = comparison(ocells, recs, ms, "objective")
        meta.update(
            per_partner_ci_objective=ocells,
            expectation=overdict,
            expectation_team_reward=verdict,
        )
    results["meta"].update(meta)
    results[provenance.KEY] = {
        "evaluation": provenance.collect(),
        "runs": {cfg.layout: provenance.of_run(run)},
    }
    results_io.write_results(run, results, methods=METHODS)
    fig_dir = run / "figures"
    figs = {
        "coin_team_reward": figure(
            cells, fig_dir / "coin_team_reward.png", [m.name for m in ms]
        ),
        "team_reward": figures.team_reward_bars(
            results, fig_dir / "team_reward.png", pooled=False
        ),
    }
    extra = {}
    if not team_only:
        figs["coin_ego_objective"] = figure(
            ocells,
            fig_dir / "coin_ego_objective.png",
            [m.name for m in ms],
            ylabel=f"ego's reward per episode (weights {weights[0]:g}, {weights[1]:g})",
        )
        extra["TrustPOMDP against POMDP per partner type: the ego's own objective"] = (
            otext
        )
    extra.update(
        {
            "TrustPOMDP against POMDP per partner type: team reward (Fig. 20)": text,
            f"Adaptation within a block of {k} episodes": adaptation(recs, k, ms),
            "Who takes which coin (share of episodes)": behaviour(recs, ms),
        }
    )
    if cfg.coins.rounds > 1:
        extra["Round by round"] = round_table(recs, ms)
    if cfg.coins.partner_set == "repeated":
        extra["Scripted reference egos (own return per episode)"] = reference_table(
            cfg, run, ms, blocks * k
        )
    extra.update(stage_sections(run))
    labels = (
        "A,B,I",
        {m.name: ",".join(str(int(x)) for x in m.label) for m in ms},
    )
    path = report.write_report(
        run, results, figs, extra, methods=METHODS, title=TITLE, partner_labels=labels
    )
    print(f"results: {run / 'results.json'}; report: {path}")
    return path
