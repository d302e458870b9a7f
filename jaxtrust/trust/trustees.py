"""Stage 'trustees': train the five B/I profile pairs of a layout in one vmapped
program, then measure the ten trustees' traits (ability applied) beside their paired
partners."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen.constants import PUT_COUNTER_EVENT, Event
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
    """ShapedParams with a leading profile axis [len(PROFILES)]."""
    env_params = kitchen.make_params(cfg.layout)
    n = len(population.PROFILES)
    layout_name = Path(cfg.layout).stem
    return ShapedParams(
        env=jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), env_params),
        reward=population.reward_params(layout_name, cfg.trustee),
    )


def inputs(settings):
    """The trustee program's array inputs for `settings` (configs that differ only in
    them), setting-major rows (row k * 5 + j: setting k's profile j): (keys, env
    params with each row's reward weights and shaping, ppo.Hyper)."""
    n = len(population.PROFILES)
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
    """The trustee stage's Program: the five profile pairs of each setting (a config,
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


def setting_rows(carry, k: int):
    """Setting k's five profile rows of a batched trustee carry."""
    n = len(population.PROFILES)
    return jax.tree.map(lambda x: x[k * n : (k + 1) * n], carry)


def _describe(metrics, horizon: int):
    """Metrics row and progress text: shaped reward per episode (from the chunk's mean
    reward per step, as whole episodes end only every `horizon` steps) and entropy. A
    program of several settings (build) gives {"settings": [each setting's row]}."""
    n = len(population.PROFILES)
    rate = (
        np.asarray(metrics["mean_reward"]).mean(axis=1) * horizon
    )  # [settings x profiles, agents]
    ent = np.asarray(metrics["entropy"])[:, -1, 1]
    rows = []
    for s in range(rate.shape[0] // n):
        r, e = rate[s * n : (s + 1) * n], ent[s * n : (s + 1) * n]
        row = {
            f"reward_per_episode/{p}": [round(float(x), 2) for x in r[k]]
            for k, p in enumerate(population.PROFILES)
        }
        row["trustee_entropy"] = [round(float(x), 3) for x in e]
        rows.append(row)
    extra = " ".join(
        f"{p.replace('_', '')}:{rate[k, 1]:.0f}"
        for k, p in enumerate(population.PROFILES)
    )
    if len(rows) == 1:
        return rows[0], "trustee reward/episode " + extra
    return {"settings": rows}, f"trustee reward/episode (1 of {len(rows)}) " + extra


def _build(cfg, run_dir: Path, resume: bool, log=print, settings=None) -> Built:
    horizon = int(kitchen.make_params(cfg.layout).max_steps)
    return Built(build(cfg, settings), lambda m: _describe(m, horizon))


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
        (len(population.PROFILES),),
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
    """Roll out each of the ten trustees with its paired partner; return trait rows."""
    ppo = cfg.trustee.ppo
    episodes = episodes or cfg.trustee.eval_episodes
    params = kitchen.make_params(cfg.layout)
    net = network_of(ppo, kitchen.NUM_HL_ACTIONS)
    members = population.members()
    prof = jnp.array([m.profile for m in members])
    high_a = jnp.array([m.high_ability for m in members])
    member_pairs = jax.tree.map(lambda x: x[prof], pairs)  # [10, 2, ...]
    beta = cfg.trustee.low_ability_beta

    def record(reward, info, logits, high):
        probs = jnp.where(
            high,
            jax.nn.one_hot(jnp.argmax(logits), logits.shape[-1]),
            jax.nn.softmax(beta * logits),
        )
        ent = -(probs * jnp.log(jnp.maximum(probs, 1e-12))).sum()
        return reward[0], kitchen.event_counts(info["events"]), ent

    play = pair_episode(net, params, beta, record)

    def episode(pair, high, key):
        rew, counts, ent = play(pair, high, key)
        return rew.sum(), counts.sum(0), ent.mean()

    keys = jax.random.split(jax.random.key(seed), (len(members), episodes))
    run = jax.jit(
        jax.vmap(jax.vmap(episode, in_axes=(None, None, 0)), in_axes=(0, 0, 0))
    )
    ret, counts, ent = jax.device_get(run(member_pairs, high_a, keys))
    puts = [PUT_COUNTER_EVENT[i] for i in PUT_COUNTER_EVENT]
    rows = []
    for k, m in enumerate(members):
        c = counts[k].mean(0)  # [2, E] per episode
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
            }
        )
    return rows
