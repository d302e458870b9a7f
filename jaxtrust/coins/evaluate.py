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

from jaxtrust.coins import coplay, population, trustor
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
    """coplay.play records {name: [seeds, 8, blocks * 5, ...]} of a trained method."""
    _, params = coplay.coin_env(cfg, run, method == "trustpomdp")
    _, agents = trustor.load_agents(cfg, run, method)
    return trustor.member_returns(cfg, method, params, agents, blocks, seed=seed)


def records(layout: str, method: str, team: np.ndarray) -> list[dict]:
    """Flat per-episode rows for results.summarise from team [seeds, members,
    episodes]."""
    names = [m.name for m in population.members()]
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


def partner_cells(recs: dict) -> dict:
    """{method: {member: {"mean", "ci95", "n"}}}: 95% t-interval over every seed's
    episodes with that member."""
    out = {}
    for method, rec in recs.items():
        out[method] = {}
        for k, m in enumerate(population.members()):
            x = rec["team"][:, k].reshape(-1)
            mean, lo, hi = stats.mean_ci(x)
            out[method][m.name] = {"mean": mean, "ci95": [lo, hi], "n": int(x.size)}
    return out


def short(name: str) -> str:
    """'highA_lowB_highI' -> 'A+ B- I+'."""
    return " ".join(
        p[-1] + ("+" if p.startswith("high") else "-") for p in name.split("_")
    )


def figure(cells: dict, path: Path, size_px=(900, 420)) -> Path:
    """Fig. 20: grouped bars of team reward per partner type with 95% CIs."""
    names = [m.name for m in population.members()]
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
    ax.set_ylabel("team reward per episode")
    ax.axhline(0, color="black", lw=0.6)
    ax.legend(fontsize=8)
    fig.subplots_adjust(bottom=0.15, left=0.08, right=0.98, top=0.95)
    return figures._save(fig, path)


def _fmt_ci(c) -> str:
    return f"{c['mean']:.2f} [{c['ci95'][0]:.2f}, {c['ci95'][1]:.2f}]"


def comparison(cells: dict, recs: dict) -> tuple[str, dict]:
    """Per-partner table (TrustPOMDP against POMDP, difference, Mann-Whitney p) and the
    issue's check: TrustPOMDP >= POMDP on every type, clearly above (CIs apart and
    p < 0.05) on low-benevolence ones."""
    a, b = "trustpomdp", "pomdp"
    if a not in cells or b not in cells:
        return "Both trustpomdp and pomdp are needed for the comparison.", {}
    rows = [
        "| partner | A,B,I | trustpomdp | pomdp | difference | Mann-Whitney p |",
        "|---|---|---:|---:|---:|---:|",
    ]
    verdict = {"at_least": [], "significantly_below": [], "clearly_above": []}
    for k, m in enumerate(population.members()):
        ca, cb = cells[a][m.name], cells[b][m.name]
        test = stats.mann_whitney(
            recs[a]["team"][:, k].ravel(), recs[b]["team"][:, k].ravel()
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
    low_b = [m.name for m in population.members() if m.label[1] == 0]
    verdict["holds"] = len(verdict["at_least"]) == 8 and set(low_b) <= set(
        verdict["clearly_above"]
    )
    text = (
        "\n".join(rows) + "\n\n"
        f"TrustPOMDP's mean is at least POMDP's on {len(verdict['at_least'])} "
        "of 8 partner "
        f"types; significantly below (p < {results_io.ALPHA}) on "
        f"{len(verdict['significantly_below'])}"
        + (
            f" ({', '.join(verdict['significantly_below'])})"
            if verdict["significantly_below"]
            else ""
        )
        + "; clearly above (CIs apart, p < 0.05) on "
        f"{', '.join(verdict['clearly_above']) or 'none'}. The issue's expectation "
        "(at least POMDP everywhere, clearly above on the four low-benevolence types) "
        + ("holds." if verdict["holds"] else "does not hold.")
    )
    return text, verdict


def behaviour(recs: dict) -> str:
    """Who took which coin: shares of episodes per method and partner type."""
    rows = [
        "| method | partner | ego own coin | ego stole | partner own coin "
        "| partner stole | steps |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for method, rec in recs.items():
        for k, m in enumerate(population.members()):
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


def adaptation(recs: dict, k: int) -> str:
    """Mean team return by episode within a block (1 = first with a new partner), for
    low- and high-benevolence partners; TrustPOMDP's mean B signal in that episode."""
    lowb = np.array([m.label[1] == 0 for m in population.members()])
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
    if stages.get("coin_partners", {}).get("members"):
        out["Partner traits (beside the scripted own-coin ego)"] = traits_table(
            stages["coin_partners"]["members"]
        )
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


def main(run, episodes: int | None = None) -> int:
    """Write results.json, the figures and report.md of a coin run; 0 on success."""
    run = Path(run)
    try:
        cfg = load_run(run)
        methods = trained_methods(run)
        if not methods:
            raise UsageError(
                f"{run} has no trained coin methods (train.py --env coins "
                "--stages trustpomdp,pomdp)"
            )
    except UsageError as exc:
        return fail(str(exc))
    k = cfg.coins.partner_switch_episodes
    # default: the stage summary's blocks (trustor.eval_episodes), whose compiled
    # rollout train.py's evaluation then reuses
    blocks = math.ceil(episodes / k) if episodes else cfg.trustor.eval_episodes
    layout = Path(cfg.layout).stem
    recs, rows = {}, []
    for method in methods:
        recs[method] = evaluate_method(cfg, run, method, blocks)
        rows += records(layout, method, recs[method]["team"])
        print(
            f"[eval] coins {layout} {method}: mean team reward "
            f"{recs[method]['team'].mean():.2f} over "
            f"{recs[method]['team'].size} episodes",
            file=sys.stderr,
        )
    results = results_io.summarise(rows, methods=METHODS)
    cells = partner_cells(recs)
    text, verdict = comparison(cells, recs)
    results["meta"].update(
        env="coins",
        episodes_per_partner=blocks * k,
        episodes_per_block=k,
        greedy_learner=True,
        partners=[m.name for m in population.members()],
        ego_reward_weights=[cfg.ego_alpha, cfg.ego_beta],
        per_partner_ci=cells,
        expectation=verdict,
    )
    results[provenance.KEY] = {
        "evaluation": provenance.collect(),
        "runs": {cfg.layout: provenance.of_run(run)},
    }
    results_io.write_results(run, results, methods=METHODS)
    fig_dir = run / "figures"
    figs = {
        "coin_team_reward": figure(cells, fig_dir / "coin_team_reward.png"),
        "team_reward": figures.team_reward_bars(
            results, fig_dir / "team_reward.png", pooled=False
        ),
    }
    extra = {
        "TrustPOMDP against POMDP per partner type (Fig. 20)": text,
        "Adaptation within a block of five episodes": adaptation(recs, k),
        "Who takes which coin (share of episodes)": behaviour(recs),
        **stage_sections(run),
    }
    labels = (
        "A,B,I",
        {m.name: ",".join(str(int(x)) for x in m.label) for m in population.members()},
    )
    path = report.write_report(
        run, results, figs, extra, methods=METHODS, title=TITLE, partner_labels=labels
    )
    print(f"results: {run / 'results.json'}; report: {path}")
    return 0
