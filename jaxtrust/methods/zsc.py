"""Stages 'fcp' and 'mep': the zero-shot coordination baselines (B.4).

Each stage first trains a self-play population (``cfg.zsc.population`` pairs of agents
on the team reward, all in one vmapped program through the PPO engine), then a learner
in seat 0 against partners drawn from it, through the same co-play environment as the
trustor (``coplay.PoolKitchen``), for ``zsc.learner_ppo.total_steps`` steps.

* FCP: the seat-1 agent of every self-play pair is kept at the fractions of training
  that B.4 gives (100k, 200k, 400k, 2M, 6.1M of 6.1M steps): 5 x 5 = 25 partners,
  sampled uniformly.
* MEP: the self-play reward gets the population-entropy bonus -alpha log pi_bar(a|s),
  pi_bar the mean policy of the population in the agent's seat (alpha = 1.0). The
  population's parameters are refreshed in every environment after every update, so
  the bonus uses the current population. The learner samples the final population's
  partners with probability proportional to rank^beta (beta = 3), the rank by the
  learner's own current return with each partner (lowest return = highest rank),
  re-measured at the start of every chunk inside the jitted program.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen.config import trustor_params
from jaxtrust.methods.coplay import Learner, PoolKitchen, rollout
from jaxtrust.methods.trustor import (
    describe,
    env_config,
    ignored_fields,
    row_params,
    rows_in,
    rows_of,
    save_agents,
    schedule_of,
    seed_keys,
    with_shaping,
    without_shaping,
)
from jaxtrust.rl import checkpoint
from jaxtrust.rl.coplay import NetPartners, PoolParams, row_axes
from jaxtrust.rl.devices import jit_over_seeds, mesh_record, seed_devices
from jaxtrust.rl.ppo import (
    Hyper,
    agent_params_like,
    carry_shardings,
    make_components,
    make_train,
    network_of,
)
from jaxtrust.rl.runner import (
    BoundChunk,
    BoundInit,
    Built,
    Program,
    Stage,
    digest,
    train_stage,
)


@struct.dataclass
class MEPParams:
    env: kitchen.EnvParams
    pop: Any  # population params [K, 2, ...]
    alpha: jax.Array  # float32 []


@struct.dataclass
class MEPState:
    env: kitchen.EnvState
    obs: jax.Array  # float32 [2, OBS_DIM]


class MEPKitchen:
    """The kitchen with MEP's population-entropy bonus added to both agents' team
    reward."""

    num_agents = 2
    obs_dim = kitchen.OBS_DIM

    def __init__(self, network, num_actions: int = kitchen.NUM_HL_ACTIONS):
        self.network, self.num_actions = network, num_actions

    def reset(self, key, params: MEPParams):
        obs, state = kitchen.reset(key, params.env)
        return obs, MEPState(state, obs)

    def step(self, key, state: MEPState, actions, params: MEPParams):
        seat_apply = jax.vmap(self.network.apply, in_axes=(0, 0))  # seats
        logits, _ = jax.vmap(seat_apply, in_axes=(0, None))(
            params.pop, state.obs
        )  # [K, 2, n]
        mean_pi = jax.nn.softmax(logits, -1).mean(0)  # [2, n]
        logp = jnp.log(jnp.take_along_axis(mean_pi, actions[:, None], -1)[:, 0] + 1e-8)
        obs, env_state, reward, done, info = kitchen.step(
            key, state.env, actions, params.env
        )
        info = dict(info, team_reward=reward[0])
        return obs, MEPState(env_state, obs), reward - params.alpha * logp, done, info


def _targets(cfg) -> np.ndarray:
    n = cfg.zsc.sp_ppo.num_updates
    return np.array(
        [max(1, round(f * n)) for f in cfg.zsc.snapshot_fractions], np.int32
    )


def build_population(cfg, mep: bool):
    """(init, jitted chunk, num_chunks, steps per chunk) of a self-play population; the
    carry is (RunnerState [K], snapshots of every agent [K, F, 2, ...])."""
    ppo, k = cfg.zsc.sp_ppo, cfg.zsc.population
    net = network_of(ppo, kitchen.NUM_HL_ACTIONS)
    p_env = kitchen.make_params(cfg.layout)
    if mep:
        env = MEPKitchen(net)
        like = agent_params_like(ppo, kitchen.NUM_HL_ACTIONS, kitchen.OBS_DIM, 2)
        pop = jax.tree.map(lambda s: jnp.zeros((k,) + s.shape, s.dtype), like)
        params = MEPParams(p_env, pop, jnp.float32(cfg.zsc.mep_alpha))
    else:
        env, params = kitchen.KitchenEnv(), p_env
    init, update = make_components(ppo, env, params)
    keys = jax.random.split(
        jax.random.fold_in(jax.random.key(cfg.seed), 100 + int(mep)), k
    )
    targets = jnp.asarray(_targets(cfg))
    nf = len(cfg.zsc.snapshot_fractions)

    def refresh(rs):
        if not mep:
            return rs
        pop = jax.tree.map(
            lambda x: jnp.broadcast_to(x[None], (k,) + x.shape), rs.agents.params
        )
        return rs._replace(env_params=rs.env_params.replace(pop=pop))

    def init_all():
        rs = refresh(jax.vmap(init, in_axes=(0, None))(keys, params))
        snaps = jax.tree.map(
            lambda x: jnp.broadcast_to(x[:, None], (k, nf) + x.shape[1:]),
            rs.agents.params,
        )
        return rs, snaps

    def chunk(carry):
        def body(c, _):
            rs, snaps = c
            rs, metrics = jax.vmap(update, in_axes=(0, None))(rs, None)
            rs = refresh(rs)
            hit = rs.update_step[0] == targets  # [F]

            def keep(s, x):
                mask = hit.reshape((1, nf) + (1,) * (x.ndim - 1))
                return jnp.where(mask, x[:, None], s)

            return (rs, jax.tree.map(keep, snaps, rs.agents.params)), metrics

        carry, metrics = jax.lax.scan(body, carry, None, length=ppo.updates_per_chunk)
        return carry, jax.tree.map(
            lambda x: jnp.moveaxis(x, 0, 1), metrics
        )  # [K, U, ...]

    steps = ppo.updates_per_chunk * ppo.batch_size * k
    return Program(jax.jit(init_all), jax.jit(chunk), ppo.num_chunks, steps)


def _describe_population(metrics, horizon: int):
    rate = np.asarray(metrics["mean_reward"]).mean(axis=(1, 2)) * horizon  # [K]
    row = {"selfplay_reward_per_episode": [round(float(x), 2) for x in rate]}
    return row, "self-play reward/episode " + " ".join(f"{x:.0f}" for x in rate)


def _population_of(mep: bool) -> Stage:
    name = ("mep" if mep else "fcp") + "_population"

    def build_stage(cfg, run_dir: Path, resume: bool, log=print) -> Built:
        horizon = int(kitchen.make_params(cfg.layout).max_steps)
        return Built(
            build_population(cfg, mep), lambda m: _describe_population(m, horizon)
        )

    def save(cfg, run_dir: Path, carry, context, summary) -> dict:
        _, snaps = carry
        checkpoint.save_model(str(run_dir / "models" / name), snaps)
        return dict(digest=digest(snaps), snapshot_updates=_targets(cfg).tolist())

    return Stage(
        name,
        build_stage,
        save,
        reads=("layout", "seed", "zsc"),
        ignores=("zsc.learner_ppo",),
    )


POPULATIONS = {mep: _population_of(mep) for mep in (False, True)}
POPULATIONS_BY_NAME = {s.name: s for s in POPULATIONS.values()}


def train_population(cfg, run_dir: Path, resume: bool, mep: bool, log=print):
    """Train (or, on resume, load) the self-play population; return (snapshots,
    summary)."""
    stage = POPULATIONS[mep]
    model_dir = run_dir / "models" / stage.name
    summary = {"loaded": True}
    if resume and checkpoint.latest_step(str(model_dir)) is not None:
        log(f"[{stage.name}] already trained; loaded")
    else:
        summary = train_stage(stage, cfg, run_dir, resume, log)
    like = jax.eval_shape(lambda: build_population(cfg, mep).init()[1])
    like = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), like)
    return checkpoint.restore(str(model_dir), 0, like), summary


def partner_env(cfg, snaps, mep: bool) -> tuple[PoolKitchen, PoolParams]:
    """The learner's co-play environment: seat-1 agents of the population as
    partners."""
    net = network_of(cfg.zsc.sp_ppo, kitchen.NUM_HL_ACTIONS)
    # sliced on the host (numpy): eager XLA slices would each compile a program
    seat1 = jax.tree.map(lambda x: np.asarray(x)[:, :, 1], snaps)  # [K, F, ...]
    if mep:  # the final population
        pool = jax.tree.map(lambda x: jnp.asarray(x[:, -1]), seat1)
    else:  # every checkpoint of every seed
        pool = jax.tree.map(
            lambda x: jnp.asarray(x.reshape((-1,) + x.shape[2:])), seat1
        )
    m = jax.tree.leaves(pool)[0].shape[0]
    params = PoolParams(
        env=trustor_params(cfg),
        pool=pool,
        net_index=jnp.arange(m, dtype=jnp.int32),
        greedy=jnp.full((m,), cfg.zsc.partner_greedy),
        beta=jnp.ones((m,), jnp.float32),
        probs=jnp.full((m,), 1.0 / m, jnp.float32),
        model=jnp.zeros(()),
    )
    partners = NetPartners(net, grouped=cfg.trustor.partner_eval == "grouped")
    return (
        PoolKitchen(partners, keep_potential=cfg.trustor.keep_potential),
        with_shaping(cfg, params, learner_ppo(cfg).gamma),
    )


def learner_ppo(cfg):
    return cfg.zsc.learner_ppo


def build_learner(cfg, method: str, snaps, hypers: Hyper | None = None, settings=None):
    """The Learner of FCP or MEP beside the population `snaps`; `hypers` [G] and
    `settings` as in trustor.build (G x seeds rows, every leaf of the carry with the
    row axis)."""
    mep = method == "mep"
    ppo = learner_ppo(cfg)
    env_cfg = cfg if settings is None else env_config(cfg, settings)
    env, params = partner_env(env_cfg, snaps, mep)
    init, chunk = make_train(ppo, env, params, schedule_of(cfg, ppo, params))
    m = params.probs.shape[0]

    if mep:
        apply = network_of(ppo, kitchen.NUM_HL_ACTIONS).apply
        members = jnp.repeat(jnp.arange(m), cfg.zsc.mep_rank_episodes)
        beta = cfg.zsc.mep_beta
        horizon = int(params.env.max_steps)

        def prioritised(rs, hyper):
            key, k_eval = jax.random.split(rs.key)
            agent = jax.tree.map(lambda x: x[0], rs.agents.params)
            ret = rollout(
                env,
                apply,
                agent,
                without_shaping(rs.env_params),
                k_eval,
                members,
                greedy=False,
                steps=horizon,
            )
            ret = ret.reshape(m, -1).mean(1)
            # rank 1 = highest return (easiest) ... m = lowest return (hardest)
            rank = jnp.argsort(jnp.argsort(-ret)).astype(jnp.float32) + 1.0
            probs = rank**beta / jnp.sum(rank**beta)
            rs = rs._replace(key=key, env_params=rs.env_params.replace(probs=probs))
            rs, metrics = chunk(rs, hyper)
            return rs, dict(
                metrics,
                partner_probs=jnp.broadcast_to(probs, (ppo.updates_per_chunk, m)),
            )

        run_chunk = prioritised
    else:
        run_chunk = chunk
    keys, hyp = rows_of(cfg, seed_keys(cfg, method), hypers, ppo)
    n = keys.shape[0]
    per_row, own = params, settings is not None
    if own:
        each = [c for c in settings for _ in range(cfg.seeds)]
        per_row = row_params(params, each, ppo.gamma)
    # every leaf of the learners' state has the row axis (over the mesh's replicate
    # devices); each row's envs over its env devices
    state = carry_shardings
    chunk_outs = lambda lay: (state(lay), lay.rows)  # noqa: E731
    v_init = jit_over_seeds(
        jax.vmap(init, in_axes=(0, row_axes(per_row, 0 if own else None, None))),
        n,
        outs=state,
        num_envs=ppo.num_envs,
    )
    v_chunk = jit_over_seeds(
        jax.vmap(run_chunk),
        n,
        ins=chunk_outs,
        outs=chunk_outs,
        num_envs=ppo.num_envs,
    )
    steps = ppo.updates_per_chunk * ppo.batch_size * n
    return Learner(
        Program(
            BoundInit(v_init, (keys, per_row)),
            BoundChunk(v_chunk, hyp),
            ppo.num_chunks,
            steps,
        ),
        env,
        params,
    )


def rows(carry, start: int, stop: int):
    """Learner rows start:stop of an FCP or MEP carry."""
    return jax.tree.map(lambda x: x[start:stop], carry)


def _build_of(method: str):
    def build_stage(cfg, run_dir: Path, resume: bool, log=print) -> Built:
        """The self-play population first (trained, or loaded on resume), then the
        learner's program beside it."""
        snaps, pop_summary = train_population(
            cfg, run_dir, resume, method == "mep", log
        )
        program, _, params = build_learner(cfg, method, snaps)
        horizon = int(params.env.max_steps)
        return Built(program, lambda m: describe(m, horizon), pop_summary)

    return build_stage


def _save_of(method: str):
    def save(cfg, run_dir: Path, carry, pop_summary, summary) -> dict:
        agents = carry.agents.params
        save_agents(run_dir, method, agents)
        return dict(
            digest=digest(agents),
            seeds=cfg.seeds,
            seed_devices=seed_devices(rows_in(agents)),
            mesh=mesh_record(rows_in(agents), cfg.zsc.learner_ppo.num_envs),
            population=pop_summary,
        )

    return save


# FCP and MEP read of `trustor` only the learner shaping they share with co-play:
# their learners' PPO is zsc.learner_ppo, not trustor.ppo
SPECS = {
    m: Stage(
        m,
        _build_of(m),
        _save_of(m),
        reads=("layout", "seed", "seeds", "kitchen", "trustor", "zsc"),
        ignores=ignored_fields(m) + ("trustor.ppo", "trustor.eval_episodes"),
        method=True,
        parts=(f"{m}_population",),
    )
    for m in ("fcp", "mep")
}


def train(cfg, run_dir: Path, resume: bool, log=print, method: str = "fcp") -> dict:
    """Self-play population, then the FCP or MEP learner (all seeds vmapped)."""
    return train_stage(SPECS[method], cfg, run_dir, resume, log)
