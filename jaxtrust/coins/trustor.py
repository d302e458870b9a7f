"""Stages 'trustpomdp' and 'pomdp' of the coin game (D.3, D.4): the kitchen's co-play
stages (trustor.build: the same engine, networks, belief and seed vmapping) with the
coin co-play environment of coins/coplay.py plugged in.

TrustPOMDP reads the six ABI signals through the gated network (``abi_gated``); the
POMDP baseline has the same partners, PPO settings and budget, the backbone network
and no signals. All seeds of a method train side by side in one vmapped program.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.coins import coplay, game, stage
from jaxtrust.methods import trustor
from jaxtrust.rl.devices import mesh_record, seed_devices
from jaxtrust.rl.ppo import network_of
from jaxtrust.rl.runner import Built, Stage, digest, train_stage

METHODS = ("trustpomdp", "pomdp")


def describe(metrics):
    """Metrics row and progress text: the ego's mean return per finished episode of
    each seed over the chunk (the team reward with the default ego weights)."""
    ret = np.asarray(metrics["episode_return"])[..., 0].mean(axis=1)  # [seeds]
    ent = np.asarray(metrics["entropy"])[:, -1, 0]
    row = {
        "ego_return_per_episode": [round(float(x), 3) for x in ret],
        "entropy": [round(float(x), 3) for x in ent],
    }
    return row, "ego return/episode " + " ".join(f"{x:.2f}" for x in ret)


def net_of(cfg, method: str):
    return network_of(trustor.method_ppo(cfg, method), game.NUM_ACTIONS)


def load_agents(cfg, run_dir: Path, method: str):
    """(network, learner params [seeds, 1, ...]) of a trained method."""
    net = net_of(cfg, method)
    env = coplay.env_of(cfg, trustor.METHODS[method][1])
    one = jax.eval_shape(
        lambda k: jax.vmap(net.init, in_axes=(0, None))(
            jax.random.split(k, 1), jnp.zeros(env.obs_dim)
        ),
        jax.random.key(0),
    )
    like = jax.tree.map(
        lambda s: jax.ShapeDtypeStruct((cfg.seeds,) + s.shape, s.dtype), one
    )
    return net, trustor.load_agents(run_dir, method, like)


def member_returns(cfg, method: str, params, agents, blocks: int, seed: int = 7):
    """coplay.play's records of every seed's greedy learner against each member, blocks
    of switch_episodes episodes: {name: [seeds, members, blocks * k, ...]}. One
    compiled program per (config, method, blocks), shared by the stage summary and
    eval.py in one process."""
    keys = jax.random.split(jax.random.key(seed), cfg.seeds)
    return jax.device_get(_returns_fn(cfg, method, blocks)(agents, keys, params))


@functools.lru_cache(maxsize=8)
def _returns_fn(cfg, method: str, blocks: int):
    apply = net_of(cfg, method).apply
    env = coplay.env_of(cfg, trustor.METHODS[method][1])
    k = cfg.coins.partner_switch_episodes
    m = len(stage.members(cfg))
    members = jnp.repeat(jnp.arange(m), blocks)
    horizon = stage.episode_steps(cfg)

    def one(agent, key, params):
        rec = coplay.play(
            env,
            apply,
            jax.tree.map(lambda x: x[0], agent),
            params,
            key,
            members,
            k,
            max_steps=horizon,
        )
        return jax.tree.map(lambda x: x.reshape((m, blocks * k) + x.shape[2:]), rec)

    return jax.jit(jax.vmap(one, in_axes=(0, 0, None)))


def _build_of(method: str):
    def build_stage(cfg, run_dir: Path, resume: bool, log=print) -> Built:
        program, _, params = trustor.build(
            cfg, method, Path(run_dir), make_env=coplay.coin_env
        )
        return Built(program, describe, params)

    return build_stage


def _save_of(method: str):
    def save(cfg, run_dir: Path, carry, params, summary) -> dict:
        """Save the learners [seeds, 1, ...]; their returns with each member."""
        agents = carry.agents.params
        trustor.save_agents(Path(run_dir), method, agents)
        rets = member_returns(cfg, method, params, agents, cfg.trustor.eval_episodes)[
            "team"
        ]
        names = [mm.name for mm in stage.members(cfg)]
        return dict(
            digest=digest(agents),
            seeds=cfg.seeds,
            seed_devices=seed_devices(cfg.seeds),
            mesh=mesh_record(cfg.seeds, cfg.trustor.ppo.num_envs),
            final_mean_return=[round(float(x), 2) for x in rets.mean((1, 2))],
            return_per_member={
                n: [round(float(x), 2) for x in rets[:, i].mean(-1)]
                for i, n in enumerate(names)
            },
        )

    return save


SPECS = {
    m: Stage(
        m,
        _build_of(m),
        _save_of(m),
        needs=("coin_partners",) + (("inference",) if m == "trustpomdp" else ()),
        reads=("seed", "seeds", "coins", "trustor", "ego_alpha", "ego_beta")
        + (("inference",) if m == "trustpomdp" else ()),
        ignores=trustor.ignored_fields(m),
        method=True,
    )
    for m in METHODS
}


def train(
    cfg, run_dir: Path, resume: bool, log=print, method: str = "trustpomdp"
) -> dict:
    """Train all seeds of a coin co-play method; save the learners; return the
    summary."""
    return train_stage(SPECS[method], cfg, Path(run_dir), resume, log)
