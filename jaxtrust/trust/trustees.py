"""Stage 'trustees': train the B/I profile pairs of a layout (the paper's five, or the
covering population's nine) in one vmapped program, then measure the trustees' traits
(ability applied) beside their paired partners."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen.constants import PICK_COUNTER_EVENT, PUT_COUNTER_EVENT, Event
from jaxtrust.rl import checkpoint
from jaxtrust.rl.ppo import Hyper, agent_params_like, make_train, network_of
from jaxtrust.rl.runner import (
    BoundChunk,
    BoundInit,
    Built,
    Program,
    Stage,
    digest,
    train_stage,
)
from jaxtrust.trust import population
from jaxtrust.trust.rewards import ShapedKitchen, ShapedParams

STAGE = "trustees"


def stacked_params(cfg) -> ShapedParams:
    """ShapedParams with a leading profile axis [profiles]."""
    env_params = kitchen.make_params(cfg.layout)
    n = len(population.of(cfg.trustee).profiles)
    layout_name = Path(cfg.layout).stem
    return ShapedParams(
        env=jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), env_params),
        reward=population.reward_params(layout_name, cfg.trustee),
    )


def inputs(settings):
    """The trustee program's array inputs for `settings` (configs that differ only in
    them), setting-major rows (row k * n + j: setting k's profile j of n): (keys, env
    params with each row's reward weights and shaping, ppo.Hyper)."""
    n = len(population.of(settings[0].trustee).profiles)
    params = jax.tree.map(
        lambda *xs: jnp.concatenate(xs), *(stacked_params(c) for c in settings)
    )
    keys = jnp.concatenate(
        [
            jax.random.split(population.replicate_key(c, jax.random.key(c.seed)), n)
            for c in settings
        ]
    )
    hyper = Hyper(
        *(
            jnp.asarray(
                np.repeat([getattr(c.trustee.ppo, h) for c in settings], n),
                jnp.float32,
            )
            for h in Hyper._fields
        )
    )
    return keys, params, hyper


def build(cfg, settings=None):
    """The trustee stage's Program: the profile pairs of each setting (a config,
    default [cfg]; a sweep's settings differ only in program inputs) as rows of one
    vmapped program. Each row's key, reward weights and shaping (its env params) and
    PPO values are the program's array inputs (`inputs`), so one compilation trains
    every setting; Eq. 1's low-ability beta is not read here (it acts after
    training)."""
    settings = list(settings or [cfg])
    ppo = cfg.trustee.ppo
    keys, params, hyper = inputs(settings)
    init, chunk = make_train(ppo, ShapedKitchen(), jax.tree.map(lambda x: x[0], params))
    num_chunks = max(1, ppo.num_updates // ppo.updates_per_chunk)
    steps = ppo.updates_per_chunk * ppo.batch_size * keys.shape[0]
    return Program(
        BoundInit(jax.jit(jax.vmap(init)), (keys, params)),
        BoundChunk(jax.jit(jax.vmap(chunk)), hyper),
        num_chunks,
        steps,
    )


def setting_rows(carry, k: int, cfg):
    """Setting k's profile rows of a batched trustee carry (cfg: the run's config)."""
    n = len(population.of(cfg.trustee).profiles)
    return jax.tree.map(lambda x: x[k * n : (k + 1) * n], carry)


def _describe(metrics, horizon: int, profiles):
    """Metrics row and progress text: shaped reward per episode (from the chunk's mean
    reward per step, as whole episodes end only every `horizon` steps) and entropy. A
    program of several settings (build) gives {"settings": [each setting's row]}."""
    n = len(profiles)
    rate = (
        np.asarray(metrics["mean_reward"]).mean(axis=1) * horizon
    )  # [settings x profiles, agents]
    ent = np.asarray(metrics["entropy"])[:, -1, 1]
    rows = []
    for s in range(rate.shape[0] // n):
        r, e = rate[s * n : (s + 1) * n], ent[s * n : (s + 1) * n]
        row = {
            f"reward_per_episode/{p}": [round(float(x), 2) for x in r[k]]
            for k, p in enumerate(profiles)
        }
        row["trustee_entropy"] = [round(float(x), 3) for x in e]
        rows.append(row)
    extra = " ".join(
        f"{p.replace('_', '')}:{rate[k, 1]:.0f}" for k, p in enumerate(profiles)
    )
    if len(rows) == 1:
        return rows[0], "trustee reward/episode " + extra
    return {"settings": rows}, f"trustee reward/episode (1 of {len(rows)}) " + extra


def _build(cfg, run_dir: Path, resume: bool, log=print, settings=None) -> Built:
    horizon = int(kitchen.make_params(cfg.layout).max_steps)
    profiles = population.of(cfg.trustee).profiles
    return Built(build(cfg, settings), lambda m: _describe(m, horizon, profiles))


def _save(cfg, run_dir: Path, carry, context, summary) -> dict:
    """Save the trained pairs [profiles, 2 agents, ...]; measure the traits."""
    pairs = carry.agents.params
    checkpoint.save_model(str(run_dir / "models" / STAGE), pairs)
    traits = evaluate(cfg, pairs)
    return dict(
        digest=digest(pairs),
        members=traits,
        final_mean_return={m["name"]: m["team_return"] for m in traits},
    )


SPEC = Stage(
    STAGE,
    _build,
    _save,
    reads=("layout", "seed", "population", "trustee"),
    save_reads=("trustee.low_ability_beta", "trustee.eval_episodes"),
)


def train(cfg, run_dir: Path, resume: bool, log=print) -> dict:
    """Train the population, save the trained pairs, measure traits; return the
    summary."""
    return train_stage(SPEC, cfg, run_dir, resume, log)


def load_pairs(cfg, run_dir: Path):
    """The trained pair parameters [profiles, 2, ...] saved by `train`."""
    like = agent_params_like(
        cfg.trustee.ppo,
        kitchen.NUM_HL_ACTIONS,
        ShapedKitchen.obs_dim,
        ShapedKitchen.num_agents,
        (len(population.of(cfg.trustee).profiles),),
    )
    return checkpoint.restore(str(run_dir / "models" / STAGE), 0, like)


def pair_episode(net, params, beta: float, record):
    """``episode(pair, high, key)``: one episode of a trained trustee (agent 1, ability
    applied: greedy if `high`, else softmax(beta * logits)) beside its greedy paired
    partner (agent 0); returns ``record(reward, info, trustee_logits, high)`` stacked
    over the steps. Vmap it over members and episodes."""
    steps = int(params.max_steps)

    def episode(pair, high, key):
        _, state = kitchen.reset(key, params)
        obs = kitchen.observe(state, params)

        def body(carry, k):
            state, obs = carry
            logits, _ = jax.vmap(net.apply)(pair, obs)  # [2, n]
            k_env, k_act = jax.random.split(k)
            a_partner = jnp.argmax(logits[0]).astype(jnp.int32)
            a_trustee = population.ability_action(k_act, logits[1], high, beta)
            obs, state, reward, _, info = kitchen.step(
                k_env, state, jnp.stack([a_partner, a_trustee]), params
            )
            return (state, obs), record(reward, info, logits[1], high)

        return jax.lax.scan(body, (state, obs), jax.random.split(key, steps))[1]

    return episode


def evaluate(cfg, pairs, episodes: int | None = None, seed: int = 1) -> list[dict]:
    """Roll out each trustee with its paired partner; return trait rows."""
    ppo = cfg.trustee.ppo
    episodes = episodes or cfg.trustee.eval_episodes
    params = kitchen.make_params(cfg.layout)
    net = network_of(ppo, kitchen.NUM_HL_ACTIONS)
    members = population.members(cfg.trustee)
    prof = jnp.array([m.profile for m in members])
    high_a = jnp.array([m.high_ability for m in members])
    member_pairs = jax.tree.map(lambda x: x[prof], pairs)  # [members, 2, ...]
    beta = cfg.trustee.low_ability_beta
    picks = [PICK_COUNTER_EVENT[i] for i in ITEMS]

    def record(reward, info, logits, high):
        probs = jnp.where(
            high,
            jax.nn.one_hot(jnp.argmax(logits), logits.shape[-1]),
            jax.nn.softmax(beta * logits),
        )
        ent = -(probs * jnp.log(jnp.maximum(probs, 1e-12))).sum()
        counts = kitchen.event_counts(info["events"])
        # the kind of a hand-over: the partner's pick-up that was one
        taken = counts[0, jnp.asarray(picks)] * counts[0, Event.HANDOVER]
        return reward[0], counts, taken, ent

    play = pair_episode(net, params, beta, record)

    def episode(pair, high, key):
        rew, counts, taken, ent = play(pair, high, key)
        return rew.sum(), counts.sum(0), taken.sum(0), ent.mean()

    keys = jax.random.split(jax.random.key(seed), (len(members), episodes))
    puts = [PUT_COUNTER_EVENT[i] for i in ITEMS]
    run = jax.jit(
        jax.vmap(jax.vmap(episode, in_axes=(None, None, 0)), in_axes=(0, 0, 0))
    )
    ret, counts, taken, ent = jax.device_get(run(member_pairs, high_a, keys))
    pop = population.of(cfg.trustee)
    rows = []
    for k, m in enumerate(members):
        c = counts[k].mean(0)  # [2, E] per episode
        put = {n: round(float(c[1, e]), 2) for n, e in zip(NAMES, puts, strict=True)}
        got = {
            n: round(float(x), 2) for n, x in zip(NAMES, taken[k].mean(0), strict=True)
        }
        rows.append(
            {
                "name": m.name,
                "label_ABI": list(m.label),
                "team_return": round(float(ret[k].mean()), 2),
                "team_return_std": round(float(ret[k].std()), 2),
                "trustee_puts_on_counter": round(float(c[1, puts].sum()), 2),
                "handovers_to_partner": round(float(c[0, Event.HANDOVER]), 2),
                "trustee_bad_lettuce": round(float(c[1, Event.GET_BAD_LETTUCE]), 2),
                "trustee_violations": round(float(c[1, Event.VIOLATION]), 2),
                "trustee_salads": round(float(c[1, Event.DELIVER_OK]), 2),
                "partner_salads": round(float(c[0, Event.DELIVER_OK]), 2),
                "trustee_entropy": round(float(ent[k].mean()), 3),
                **{f"puts/{n}": v for n, v in put.items()},
                **{f"taken/{n}": v for n, v in got.items()},
                **hand_over_check(pop.hands_over[pop.profiles[m.profile]], put, got),
            }
        )
    return rows


ITEMS = tuple(PUT_COUNTER_EVENT)  # every item kind but none
ITEM_NAMES = {it: it.name.lower() for it in ITEMS}
NAMES = tuple(ITEM_NAMES.values())


def hand_over_check(item, put: dict, got: dict) -> dict:
    """Whether a member does the hand-over its profile is for (`item`; None: none):
    it puts that kind on a counter at least once an episode, more than any other
    kind. Its count, and how often the partner took it."""
    if item is None:
        return dict(
            hands_over=None, its_kind_put=None, its_kind_taken=None, shows_its_kind=None
        )
    name = ITEM_NAMES[item]
    others = max(v for k, v in put.items() if k != name)
    return {
        "hands_over": name,
        "its_kind_put": put[name],
        "its_kind_taken": got[name],
        "shows_its_kind": bool(put[name] >= 1.0 and put[name] > others),
    }
