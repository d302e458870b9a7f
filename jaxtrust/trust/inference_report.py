"""Held-out report of the ABI inference models (eval.py --inference).

Both variants run along fresh rollouts of the ten trustees (rollout keys disjoint from
the training data's) through the online belief (``inference.belief_step``); at each
put-down of agent 1 the model's own prediction (the held-out snapshot) and the smoothed
belief (Eq. 6) are scored: per dimension accuracy, AUC, Brier score and ECE, accuracy by
the number of snapshots seen in the episode, and per trustee.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax
import numpy as np

from jaxtrust.trust import inference_data, trustees
from jaxtrust.trust.belief import belief_step, init_belief
from jaxtrust.trust.model import DIMS, VARIANTS, load, predict


def auc(p, y):
    """ROC AUC as Mann-Whitney U / (n1 n0) (ties count half); None with one class
    only."""
    from scipy.stats import mannwhitneyu  # noqa: PLC0415  scipy only for the report

    pos, neg = p[y == 1], p[y == 0]
    if len(pos) == 0 or len(neg) == 0:
        return None
    return float(mannwhitneyu(pos, neg).statistic / (len(pos) * len(neg)))


def ece(p, y, bins: int = 10):
    """Expected calibration error over equal-width bins of p."""
    idx = np.clip((p * bins).astype(int), 0, bins - 1)
    total = 0.0
    for b in range(bins):
        sel = idx == b
        if sel.any():
            total += sel.sum() * abs(p[sel].mean() - y[sel].mean())
    return float(total / max(len(p), 1))


def binary_metrics(p, y) -> dict:
    """Accuracy (p > 0.5), AUC, Brier score, ECE and the share of high labels."""
    p, y = np.asarray(p, np.float64), np.asarray(y, np.float64)
    if len(y) == 0:
        return {"n": 0}
    a = auc(p, y)
    return {
        "n": int(len(y)),
        "accuracy": round(float(((p > 0.5) == (y > 0.5)).mean()), 4),
        "auc": None if a is None else round(a, 4),
        "brier": round(float(((p - y) ** 2).mean()), 4),
        "ece": round(ece(p, y), 4),
        "share_high": round(float(y.mean()), 4),
    }


def online(params: dict, ro: inference_data.Rollouts, icfg) -> dict:
    """Signals [M, E, L, 6] of the smoothed belief (belief_step) of both variants along
    every rollout, keyed by variant."""
    return _online_fn(icfg)(params, ro.feats, ro.put_down)


@functools.lru_cache(maxsize=8)
def _online_fn(icfg):
    def episode(params, feats, put):
        def body(beliefs, inp):
            new, out = {}, {}
            for v in VARIANTS:
                new[v], out[v] = belief_step(
                    params[v], beliefs[v], inp[0], inp[1], icfg, v
                )
            return new, out

        return jax.lax.scan(
            body, {v: init_belief(icfg) for v in VARIANTS}, (feats, put)
        )[1]

    return jax.jit(
        jax.vmap(jax.vmap(episode, in_axes=(None, 0, 0)), in_axes=(None, 0, 0))
    )


SEEN = ((1, 1), (2, 2), (3, 3), (5, 5), (10, 10**9))  # snapshots seen: ranges, "10+"


def _accuracy(p, y):
    return round(float(((p > 0.5) == (y > 0.5)).mean()), 4) if len(y) else None


def _per_dim(p, y):
    return {d: binary_metrics(p[:, j], y[:, j]) for j, d in enumerate(DIMS)}


def eval_model(
    cfg, run_dir: Path, params: dict | None = None, population=None, source=None
) -> dict:
    """Held-out metrics of both variants: per dimension, by snapshots seen, per member.

    Held-out snapshots: those of eval_episodes fresh episodes per member (rollout keys
    disjoint from the training data's). The smoothed belief is belief_step's along the
    same episodes, read at every put-down. `population`, (its run config, its trustee
    pairs), takes the episodes from another population of the same layout (a
    replicate's, named `source` in the report), whose high-ability episodes are not
    the training ones.
    """
    icfg = cfg.inference
    params = params or {v: load(cfg, run_dir, v) for v in VARIANTS}
    if population is None:
        population = (cfg, trustees.load_pairs(cfg, run_dir))
    pop_cfg, pairs = population
    pop_cfg = dataclasses.replace(pop_cfg, inference=icfg)
    ro = inference_data.rollouts(pop_cfg, pairs, icfg.eval_episodes, "eval")
    data, record = inference_data.dataset(
        ro,
        icfg,
        inference_data.labels(pop_cfg.trustee),
        inference_data.names(pop_cfg.trustee),
    )
    signals = jax.device_get(online(params, ro, icfg))
    put = np.asarray(ro.put_down)
    labels = inference_data.labels(pop_cfg.trustee)
    seen = np.cumsum(put, -1)[put]  # 1 for an episode's first put-down
    y_seen = labels[
        np.broadcast_to(np.arange(len(labels))[:, None, None], put.shape)[put]
    ]
    low = data.y[:, 0] == 0  # low-ability members sample actions: new episodes
    metrics, metrics_low, curve, preds = {}, {}, {}, {}
    for v in VARIANTS:
        p = (
            np.asarray(predict(params[v], data.x, data.valid, icfg, v)[0])
            if len(data.y)
            else np.zeros((0, 3), np.float32)
        )
        preds[v], metrics[v], metrics_low[v] = (
            p,
            _per_dim(p, data.y),
            _per_dim(p[low], data.y[low]),
        )
        sig = signals[v][put]  # [P, 6]
        curve[v] = {}
        for lo, hi in SEEN:
            sel, inst = (
                (seen >= lo) & (seen <= hi),
                (data.ordinal >= lo) & (data.ordinal <= hi),
            )
            curve[v][f"{lo}+" if hi > lo else str(lo)] = {
                "n": int(sel.sum()),
                "smoothed": [_accuracy(sig[sel, j], y_seen[sel, j]) for j in range(3)],
                "instant": [_accuracy(p[inst, j], data.y[inst, j]) for j in range(3)],
            }
    members = []
    for k, mb in enumerate(inference_data.population.members(pop_cfg.trustee)):
        sel = data.member == k
        p, y = preds["beta"][sel], data.y[sel]
        members.append(
            {
                "name": mb.name,
                "label_ABI": list(mb.label),
                "snapshots": int(sel.sum()),
                "episodes_without_put_down": record["episodes_without_put_down"][
                    mb.name
                ],
                "accuracy": [_accuracy(p[:, j], y[:, j]) for j in range(3)],
                "mean_p": [
                    round(float(p[:, j].mean()), 3) if sel.any() else None
                    for j in range(3)
                ],
            }
        )
    return {
        "layout": cfg.layout,
        "heldout_population": source,
        "data": record,
        "metrics": metrics,
        "metrics_low_ability": metrics_low,
        "by_snapshots_seen": curve,
        "members": members,
    }


def _f(x, fmt="{:.3f}"):
    return "-" if x is None else fmt.format(x)


def markdown(res: dict) -> str:
    """The report as markdown tables."""
    d = res["data"]
    out = [
        f"ABI inference, {res['layout']}: held-out rollouts "
        f"({d['episodes_per_member']} "
        f"episodes per trustee, {d['snapshots']} snapshots)",
        "",
        "| dim | model | accuracy | AUC | Brier | ECE | share high |",
        "|---|---|---|---|---|---|---|",
    ]
    for part, tag in (("metrics", ""), ("metrics_low_ability", " (lowA only)")):
        for dim in DIMS:
            for v in VARIANTS:
                m = res[part][v][dim]
                out.append(
                    f"| {dim}{tag} | {v} | {_f(m.get('accuracy'))} | "
                    f"{_f(m.get('auc'))} | {_f(m.get('brier'))} | {_f(m.get('ece'))} | "
                    f"{_f(m.get('share_high'))} |"
                )
    out += [
        "",
        (
            f"Held-out episodes of another population ({res['heldout_population']}): "
            "every one is new to the model."
            if res.get("heldout_population")
            else "lowA trustees sample their actions, so their held-out episodes "
            "are new; the highA trustees and their partners act greedily in a "
            "deterministic kitchen, so their held-out episodes repeat the training "
            "ones."
        ),
    ]
    out += [
        "",
        "Accuracy by snapshots seen in the episode: smoothed online belief (Eq. 6) / "
        "the snapshot's own prediction",
        "",
        "| seen | n | "
        + " | ".join(f"{dim} {v}" for v in VARIANTS for dim in DIMS)
        + " |",
        "|---|---|" + "---|" * 6,
    ]
    for key, row in res["by_snapshots_seen"]["beta"].items():
        cells = []
        for v in VARIANTS:
            r = res["by_snapshots_seen"][v][key]
            cells += [
                f"{_f(s)} / {_f(i)}"
                for s, i in zip(r["smoothed"], r["instant"], strict=True)
            ]
        out.append(f"| {key} | {row['n']} | " + " | ".join(cells) + " |")
    out += [
        "",
        "Per trustee (Beta model, held-out snapshots): accuracy and mean p per "
        "dimension",
        "",
        "| trustee | A,B,I | snapshots | episodes w/o put-down | acc A,B,I | "
        "mean p A,B,I |",
        "|---|---|---|---|---|---|",
    ]
    for m in res["members"]:
        out.append(
            f"| {m['name']} | {','.join(map(str, m['label_ABI']))} | "
            f"{m['snapshots']} | "
            f"{m['episodes_without_put_down']} | "
            f"{', '.join(_f(x, '{:.2f}') for x in m['accuracy'])} | "
            f"{', '.join(_f(x, '{:.2f}') for x in m['mean_p'])} |"
        )
    return "\n".join(out)
