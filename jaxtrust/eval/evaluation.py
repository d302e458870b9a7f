"""Evaluation of trained methods against rule-based partners (5.1, C.2-C.5).

For one run directory (one layout) and every trained method, all seeds x partners x
episodes are played in one vmapped, jitted rollout (``coplay.rollout`` with
``coplay.RulePartners``); the TrustPOMDP learners carry their online belief as in
training. The learner acts greedily (its most probable action), the partners are the
deterministic rule-based policies of ``partners.EVAL_PARTNERS``; the kitchen's own
dynamics are deterministic too, so episodes differ only through the learner's seed.
The belief-dynamics test plays the switching partners and records the belief and the
learner's actions at every step.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.eval.results import METHODS
from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen import partners, render
from jaxtrust.kitchen.config import trustor_params
from jaxtrust.kitchen.constants import Action
from jaxtrust.kitchen.layout import load
from jaxtrust.methods import trustor, zsc
from jaxtrust.methods.coplay import LabelledKitchen, PoolKitchen, rollout
from jaxtrust.rl.coplay import PoolParams, RulePartners
from jaxtrust.rl.ppo import agent_params_like, network_of
from jaxtrust.trust import model as trust_model

SWITCH_STEP = (
    100  # Fig. 6 (Divided Room); partners.SWITCH_STEP has the per-layout steps
)


def trained_methods(run_dir: Path) -> list[str]:
    return [m for m in METHODS if (run_dir / "models" / m).is_dir()]


def method_ppo(cfg, method: str):
    return (
        trustor.method_ppo(cfg, method)
        if method in trustor.METHODS
        else zsc.learner_ppo(cfg)
    )


def uses_belief(method: str) -> bool:
    return method in trustor.METHODS and trustor.METHODS[method][1]


def load_agents(cfg, run_dir: Path, method: str):
    """The learners of a method, params [seeds, 1, ...]."""
    ppo = method_ppo(cfg, method)
    net = network_of(ppo, kitchen.NUM_HL_ACTIONS)
    obs_dim = kitchen.OBS_DIM + (6 if uses_belief(method) else 0)
    like = agent_params_like(ppo, kitchen.NUM_HL_ACTIONS, obs_dim, 1, (cfg.seeds,))
    return net, trustor.load_agents(run_dir, method, like)


def rule_env(cfg, run_dir: Path, method: str, table, n_members: int, labels=None):
    """The kitchen with the rule-based partners `table` and, for a belief method, the
    run's belief model; `labels` [n_members, 3] (partners.belief_labels) puts the
    partners' stated labels in place of the inferred values (coplay.LabelledKitchen)."""
    belief, model = None, jnp.zeros(())
    if uses_belief(method):
        belief, model = trustor.belief_hooks(cfg), trust_model.load(cfg, run_dir)
    params = PoolParams(
        env=trustor_params(cfg),
        pool=jnp.zeros(()),
        net_index=jnp.arange(n_members, dtype=jnp.int32),
        greedy=jnp.ones(n_members, bool),
        beta=jnp.ones(n_members),
        probs=jnp.full(n_members, 1.0 / n_members),
        model=model,
    )
    if labels is not None and belief is not None:
        return LabelledKitchen(RulePartners(table), belief, labels), params
    return PoolKitchen(RulePartners(table), belief), params


def evaluate_method(
    cfg,
    run_dir: Path,
    method: str,
    episodes: int,
    seed: int = 0,
    names=partners.EVAL_PARTNERS,
    greedy: bool = True,
    behaviour: bool = False,
    labelled: bool = False,
    agents=None,
):
    """Team reward per episode, float [seeds, partners, episodes]. `greedy` learners
    take their most likely action (then the episodes of one seed and partner are all
    the same: the partners and the kitchen are deterministic); otherwise they sample.

    With `behaviour`, (rewards, {"wait": share of the steps the learner waited [seeds,
    partners, episodes], "belief": the inferred (A, B, I) means at the episode's last
    step [seeds, partners, episodes, 3], or None for a method without a belief}) from
    the same rollout. With `labelled`, a belief method's belief values are the
    partners' stated B and I labels once it has evidence (coplay.LabelledKitchen).
    `agents` [rows, 1, ...] (rows a multiple of cfg.seeds: a sweep's points, each its
    seeds) are played in place of the run's learners, row r with seed r % seeds's key,
    and the rows come out in place of the seeds."""
    if agents is None:
        net, agents = load_agents(cfg, run_dir, method)
    else:
        net = network_of(method_ppo(cfg, method), kitchen.NUM_HL_ACTIONS)
    labels = partners.belief_labels(names) if labelled else None
    env, params = rule_env(
        cfg, run_dir, method, partners.policy_table(names), len(names), labels
    )
    members = jnp.repeat(jnp.arange(len(names)), episodes)
    steps = int(params.env.max_steps)
    shape = (len(names), episodes)

    def one(agent, key):
        out = rollout(
            env,
            net.apply,
            jax.tree.map(lambda x: x[0], agent),
            params,
            key,
            members,
            greedy=greedy,
            steps=steps,
            record=behaviour,
        )
        if not behaviour:
            return out.reshape(shape)
        ret, _, sig, _, idle = out
        # the last step's signals are the next episode's fresh belief (belief_dynamics)
        return (
            ret.reshape(shape),
            idle.mean(1).reshape(shape),
            sig[:, -2, :3].reshape(shape + (3,)),
        )

    keys = jax.random.split(jax.random.key(seed), cfg.seeds)
    rows = jax.tree.leaves(agents)[0].shape[0]
    keys = keys[np.arange(rows) % cfg.seeds]
    out = jax.device_get(jax.jit(jax.vmap(one))(agents, keys))
    if not behaviour:
        return np.asarray(out)
    ret, wait, belief = (np.asarray(x) for x in out)
    return ret, {"wait": wait, "belief": belief if uses_belief(method) else None}


def behaviour_summary(behaviour: dict, names=partners.EVAL_PARTNERS) -> dict:
    """Per-partner means over seeds and episodes (a partner listed twice counts once):
    {"per_partner_wait": {PARTNER: share}, "per_partner_belief": {PARTNER: [A, B, I]}
    (only for a method with a belief)}, the extra keys of a results.json method cell."""
    idx = {p: [k for k, q in enumerate(names) if q == p] for p in dict.fromkeys(names)}
    out = {
        "per_partner_wait": {
            p: round(float(behaviour["wait"][:, ks].mean()), 4) for p, ks in idx.items()
        }
    }
    if behaviour.get("belief") is not None:
        b = behaviour["belief"]
        out["per_partner_belief"] = {
            p: [round(float(x), 4) for x in b[:, ks].mean((0, 1, 2))]
            for p, ks in idx.items()
        }
    return out


def rule_partner_belief(cfg, run_dir: Path, method: str = "trustpomdp") -> dict:
    """What a belief method's belief reads beside each rule-based partner of C.2:
    {partner: {"label_BI": stated [B, I] (None where unstated), "belief_ABI": the
    inferred means at the episode's end over the seeds (one greedy episode each: the
    kitchen and partners are deterministic), "reads": [B, I] on the stated side of
    0.5 (None where unstated)}}."""
    names = partners.EVAL_PARTNERS
    _, behaviour = evaluate_method(cfg, run_dir, method, 1, behaviour=True)
    belief = behaviour_summary(behaviour, names)["per_partner_belief"]
    labels = dict(zip(names, partners.belief_labels(names).tolist(), strict=True))
    out = {}
    for p, abi in belief.items():
        lab = [None if np.isnan(x) else int(x) for x in labels[p][1:]]
        out[p] = {
            "label_BI": lab,
            "belief_ABI": abi,
            "reads": [
                None if y is None else bool((v > 0.5) == (y == 1))
                for v, y in zip(abi[1:], lab, strict=True)
            ],
        }
    return out


def rule_partner_belief_text(rows: dict, method: str = "trustpomdp") -> str:
    """Markdown table of rule_partner_belief."""

    def f(x):
        return "-" if x is None else str(x)

    out = [
        f"The {method} belief beside each rule-based partner (episode's end, mean "
        "over seeds) against the partner's stated B and I",
        "",
        "| partner | stated B, I | belief A, B, I | B read | I read |",
        "|---|---|---|---|---|",
    ]
    for p, r in rows.items():
        out.append(
            f"| {p} | {', '.join(f(x) for x in r['label_BI'])} | "
            + ", ".join(f"{x:.2f}" for x in r["belief_ABI"])
            + f" | {f(r['reads'][0])} | {f(r['reads'][1])} |"
        )
    return "\n".join(out)


def behaviour_text(results: dict) -> str:
    """Markdown: per layout, the share of steps each method waited beside each partner
    and the B and I that the belief methods read at the episode's end."""
    out = []
    for lay, table in results["layouts"].items():
        ms = {m: c for m, c in table["methods"].items() if "per_partner_wait" in c}
        if not ms:
            continue
        bel = [m for m, c in ms.items() if "per_partner_belief" in c]
        head = (
            ["partner", "B, I label"]
            + [f"{m}: B, I" for m in bel]
            + [f"{m}: waits" for m in ms]
        )
        rows = [
            f"### {lay}",
            "",
            "| " + " | ".join(head) + " |",
            "|---|---|" + "---:|" * (len(head) - 2),
        ]
        for p in next(iter(ms.values()))["per_partner_wait"]:
            spec = partners.REGISTRY.get(p)
            label = (
                "?"
                if spec is None
                else ", ".join(
                    "?" if x is None else str(int(x))
                    for x in (spec.benevolent, spec.integrity)
                )
            )
            cells = [p, label]
            for m in bel:
                a_b_i = ms[m]["per_partner_belief"][p]
                cells.append(f"{a_b_i[1]:.2f}, {a_b_i[2]:.2f}")
            cells += [f"{ms[m]['per_partner_wait'][p]:.2f}" for m in ms]
            rows.append("| " + " | ".join(cells) + " |")
        out += rows + [""]
    if not out:
        return ""
    return (
        "The share of the steps in which the learner waited (kept its cell and caused "
        "no event but a wait) beside each partner, and for the belief methods the "
        "inferred B and I (Beta means) at the end of the episode, means over seeds "
        "and episodes, with the partner's designed benevolence and integrity (1 "
        "high, 0 low). A belief reads a partner right where it falls on the side of "
        "0.5 that the label says.\n\n" + "\n".join(out)
    )


def switch_step_of(cfg) -> int:
    return partners.SWITCH_STEP.get(Path(cfg.layout).stem, SWITCH_STEP)


def switching_table(cfg, switch_step: int):
    """The switching partners of SWITCH_KINDS on the run's layout (its high-benevolence
    hand-over, partners.SWITCH_HIGH), switching at `switch_step`."""
    high = partners.SWITCH_HIGH.get(Path(cfg.layout).stem, "pass_lettuce")
    return partners.switching_table(switch_step, high=high)


def recorded_rollout(
    cfg,
    run_dir: Path,
    method: str,
    table,
    n_members: int,
    members,
    key,
    seed_index: int = 0,
    steps: int | None = None,
    states: bool = False,
):
    """One jitted, recorded rollout of learner `seed_index` of `method` beside the
    partners `table` (`n_members` of them), an episode per entry of `members`: the
    host arrays of rollout(record=True) (return [N], action, signals, put-downs, waits
    [N, T] and with `states` the states)."""
    net, agents = load_agents(cfg, run_dir, method)
    env, params = rule_env(cfg, run_dir, method, table, n_members)
    agent = jax.tree.map(lambda x: x[seed_index, 0], agents)
    steps = int(params.env.max_steps) if steps is None else steps
    run = jax.jit(
        lambda k: rollout(
            env,
            net.apply,
            agent,
            params,
            k,
            jnp.asarray(members, jnp.int32),
            record=True,
            states=states,
            steps=steps,
        )
    )
    return jax.device_get(run(key))


def belief_dynamics(
    cfg,
    run_dir: Path,
    method: str = "trustpomdp",
    episodes: int = 4,
    seed: int = 0,
    switch_step: int | None = None,
):
    """Switching partners: mean belief [kinds, T, 3], share of waiting [kinds, T] (the
    learner keeps its cell and does nothing: coplay.rollout's idle trace), team return
    [kinds] (seed 0's learner, `episodes` per kind)."""
    switch_step = switch_step_of(cfg) if switch_step is None else switch_step
    table = switching_table(cfg, switch_step)
    kinds = partners.SWITCH_KINDS
    members = jnp.repeat(jnp.arange(len(kinds)), episodes)
    ret, _, sig, _, idle = recorded_rollout(
        cfg, run_dir, method, table, len(kinds), members, jax.random.key(seed)
    )
    sig = np.array(sig)
    sig[:, -1] = sig[
        :, -2
    ]  # the last step's signals are the next episode's fresh belief
    k = len(kinds)
    belief = sig[..., :3].reshape(k, episodes, -1, 3).mean(1)
    waiting = idle.reshape(k, episodes, -1).mean(1)
    return belief, waiting, ret.reshape(k, episodes).mean(1)


# Fig. 7: (method, partner) pairs whose episodes show appropriate, over- and under-trust
TRUST_EPISODES = (
    ("trustpomdp", "pass_lettuce"),
    ("trustpomdp", "pass_dirty_lettuce"),
    ("trustpomdp", "make_clean_salad_alone"),
    ("pomdp", "pass_lettuce"),
    ("fcp", "pass_lettuce"),
)


def trust_episodes(
    cfg,
    run_dir: Path,
    pairs=TRUST_EPISODES,
    frames: int = 6,
    every: int = 12,
    seed: int = 0,
):
    """Rendered frames of one greedy episode per (method, partner) pair, seed 0's
    learner: {label: [PIL frames]} for figures.frame_grid (Fig. 7). Frames at steps
    every * k (k < frames); each caption gives the step and what the learner did there
    (waits, or its action); the frame shows what both agents hold. Pairs whose method
    was not trained are left out."""
    lay = load(cfg.layout)
    trained = set(trained_methods(run_dir))
    by_method: dict[str, list[str]] = {}
    for method, partner in pairs:
        if method in trained:
            by_method.setdefault(method, []).append(partner)
    rows = {}
    for method, names in by_method.items():  # one rollout (one compile) per method
        ret, act, _, _, idle, st = recorded_rollout(
            cfg,
            run_dir,
            method,
            partners.policy_table(names),
            len(names),
            jnp.arange(len(names)),
            jax.random.key(seed),
            states=True,
        )
        for i, partner in enumerate(names):
            shown = []
            for k in range(frames):
                t = min(every * k, act.shape[1] - 1)
                one = jax.tree.map(lambda x, i=i, t=t: x[i, t], st)
                did = "waits" if idle[i, t] else Action(int(act[i, t])).name.lower()
                shown.append(render.render_frame(one, lay, caption=f"t={t} A: {did}"))
            trust = (
                "trustworthy"
                if partners.REGISTRY[partner].trustworthy
                else "untrustworthy"
            )
            label = (
                f"{method} with {partner} ({trust}): waits {idle[i].mean():.0%} of the "
                f"steps, team return {float(ret[i]):.0f}"
            )
            rows[label] = shown
    return rows


def records(
    layout: str, method: str, rewards: np.ndarray, names=partners.EVAL_PARTNERS
):
    """Flat per-episode rows for results.summarise from rewards [seeds, partners,
    episodes].

    A partner listed twice in the evaluation set (C.2) contributes both entries, so
    the method's mean weighs it twice; its per-partner mean covers both."""
    return [
        {
            "layout": layout,
            "method": method,
            "seed": s,
            "partner": name,
            "episode": e,
            "team_reward": float(rewards[s, p, e]),
        }
        for p, name in enumerate(names)
        for s in range(rewards.shape[0])
        for e in range(rewards.shape[2])
    ]


def crossing(trace: np.ndarray, start: int, above: bool) -> int | None:
    """First step >= start where trace is above (or below) 0.5, else None."""
    hit = np.nonzero((trace[start:] > 0.5) if above else (trace[start:] < 0.5))[0]
    return int(start + hit[0]) if hit.size else None


def dynamics_text(dynamics: dict) -> str:
    """Markdown reading of the switching-partner test per layout (dynamics[layout] has
    belief, waiting, return and switch_step): inferred B before and after the switch,
    when it crosses 0.5, and the share of waiting steps."""
    lines = [
        "The partner's benevolence switches at the layout's switch step (high: a "
        "passing partner; low: make clean salad alone). B is the inferred benevolence "
        "(mean over episodes), 'waits' the share of steps where the trustor waits "
        "(keeps its cell and does nothing: STAY, or an action with nothing to do).",
        "",
        "| layout | partner | switch step | B before | B after (last 100 steps) "
        "| B crosses 0.5 at | waits before | waits after | team return |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for lay, d in dynamics.items():
        switch_step = d["switch_step"]
        for k, kind in enumerate(partners.SWITCH_KINDS):
            b = d["belief"][k, :, 1]
            w = d["waiting"][k]
            spec = partners.SWITCHES[kind]
            cross = (
                crossing(b, switch_step, above=spec.after == "high")
                if spec.before != spec.after
                else None
            )
            lines.append(
                f"| {lay} | {kind} | {switch_step} | {b[:switch_step].mean():.2f} | "
                f"{b[-100:].mean():.2f} | {cross if cross is not None else '-'} | "
                f"{w[:switch_step].mean():.2f} | {w[switch_step:].mean():.2f} | "
                f"{d['return'][k]:.1f} |"
            )
    return "\n".join(lines)


def belief_episode(
    cfg,
    run_dir: Path,
    method: str,
    partner: str,
    seed_index: int = 0,
    seed: int = 0,
    steps: int | None = None,
) -> dict:
    """One greedy episode of learner `seed_index` of `method` (a belief method) with
    one partner: a registered name, or ``switch:KIND`` (a switching partner of
    SWITCH_KINDS at the layout's switch step). Returns {"states": the game state
    before each step [T] (a pytree), "belief": the (A, B, I) means the learner knew
    when it chose each step's action [T, 3], "confidence": their confidences [T, 3],
    "put_down": the partner's put-downs (what the belief reads) [T], "action",
    "waits" [T], "return", "switch_step" (or None)}."""
    if not uses_belief(method):
        raise ValueError(f"{method} has no belief to draw")
    switch_step = None
    if partner.startswith("switch:"):
        kind = partner[len("switch:") :]
        if kind not in partners.SWITCHES:
            raise KeyError(f"unknown switching kind {kind!r}")
        switch_step = switch_step_of(cfg)
        table = switching_table(cfg, switch_step)
        member = partners.SWITCH_KINDS.index(kind)
        n = len(partners.SWITCH_KINDS)
    else:
        table, member, n = partners.policy_table([partner]), 0, 1
    if not 0 <= seed_index < cfg.seeds:
        raise IndexError(f"seed index {seed_index} of a run with {cfg.seeds} seeds")
    ret, act, sig, put, idle, st = recorded_rollout(
        cfg,
        run_dir,
        method,
        table,
        n,
        [member],
        jax.random.key(seed),
        seed_index,
        steps,
        states=True,
    )
    hooks = trustor.belief_hooks(cfg)
    prior = np.asarray(hooks.signals(hooks.init()))
    # a step's signals are the belief after it: the next step's choice reads them
    known = np.concatenate([prior[None], np.asarray(sig[0, :-1])])
    return {
        "states": jax.tree.map(lambda x: np.asarray(x)[0], st),
        "belief": known[:, :3],
        "confidence": known[:, 3:],
        "put_down": np.asarray(put[0]).astype(bool),
        "action": np.asarray(act[0]),
        "waits": np.asarray(idle[0]).astype(bool),
        "return": float(ret[0]),
        "switch_step": switch_step,
    }
