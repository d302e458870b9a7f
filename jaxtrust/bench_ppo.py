"""PPO training throughput on the kitchen: ``python -m jaxtrust.bench train [--json]``.

Two learning agents with the paper's separate actor and critic MLPs (256-128-64) and
10 epochs, timed over whole jitted updates after compilation. FLOPs per environment
step are counted with XLA's cost analysis on the loop-free pieces (one vectorised
rollout step, one minibatch gradient step), since XLA does not multiply the cost of a
while-loop body by its trip count; they are compared with the measured rate of a
large float32 matrix product.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp

from . import env as kitchen
from .losses import Batch
from .ppo import PPOConfig, make_agent_update, make_optimizer, make_rollout_step, make_train
from .networks import make_network


def matmul_gflops(n: int = 2048, repeats: int = 5) -> float:
    """Measured float32 GFLOP/s of an n x n matrix product."""
    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    f = jax.jit(lambda x, y: x @ y)
    f(a, a).block_until_ready()
    best = min(_time(lambda: f(a, a).block_until_ready()) for _ in range(repeats))
    return 2 * n**3 / best / 1e9


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _flops(fn, *args) -> float:
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get("flops", 0.0))


def bench_train(num_envs: int = 256, num_steps: int = 128, minibatch_size: int = 4096,
                epochs: int = 10, hidden=(256, 128, 64), layout: str = "resource_asymmetry",
                repeats: int = 2, **_) -> dict:
    """Measure PPO env steps collected and trained on per second, and the FLOP share."""
    batch = num_envs * num_steps
    cfg = PPOConfig(num_envs=num_envs, num_steps=num_steps,
                    num_minibatches=max(1, batch // minibatch_size), update_epochs=epochs,
                    hidden=tuple(hidden), total_steps=batch, updates_per_chunk=1)
    env, params = kitchen.KitchenEnv(), kitchen.make_params(layout)
    init, chunk = make_train(cfg, env, params)
    rs = jax.jit(init)(jax.random.key(0))
    t0 = time.perf_counter()
    step = jax.jit(chunk).lower(rs).compile()
    compile_s = time.perf_counter() - t0
    rs, _ = step(rs)
    jax.block_until_ready(rs)
    best = min(_time(lambda: jax.block_until_ready(step(rs))) for _ in range(repeats))
    # FLOPs of the loop-free pieces
    net = make_network(cfg.network, env.num_actions, cfg.hidden, cfg.activation)
    rollout = make_rollout_step(cfg, env, net.apply)
    f_roll = _flops(lambda r: rollout(r, None), rs)
    one_step = dataclasses.replace(cfg, update_epochs=1, num_envs=cfg.minibatch_size,
                                   num_steps=1, num_minibatches=1)
    update = make_agent_update(one_step, net.apply, make_optimizer(cfg))
    agent = jax.tree.map(lambda x: x[0], rs.agents)
    d = env.obs_dim
    mb = Batch(obs=jnp.zeros((cfg.minibatch_size, d)), actions=jnp.zeros(cfg.minibatch_size, jnp.int32),
               log_probs=jnp.zeros(cfg.minibatch_size), values=jnp.zeros(cfg.minibatch_size),
               advantages=jnp.ones(cfg.minibatch_size), targets=jnp.zeros(cfg.minibatch_size))
    f_mb = _flops(lambda a, b: update(a, b, jax.random.key(0)), agent, mb)
    flops_per_step = (f_roll / num_envs
                      + env.num_agents * epochs * f_mb * cfg.num_minibatches / batch)
    steps_per_s = batch / best
    peak = matmul_gflops()
    achieved = flops_per_step * steps_per_s / 1e9
    return {
        "bench": "train", "layout": layout, "num_envs": num_envs, "num_steps": num_steps,
        "minibatch_size": cfg.minibatch_size, "epochs": epochs, "hidden": list(hidden),
        "learning_agents": env.num_agents, "train_steps_per_s": steps_per_s,
        "update_s": best, "compile_s": compile_s, "flops_per_step": flops_per_step,
        "achieved_gflops": achieved, "matmul_gflops": peak, "flop_fraction": achieved / peak,
        "jax": jax.__version__, "device": str(jax.devices()[0].device_kind),
    }


def bench_coplay(layout: str = "resource_asymmetry", updates: int = 4, repeats: int = 2,
                 seeds: int = 1, run: str | None = None, **_) -> dict:
    """Co-play training throughput of the fast preset's learners, per method, through
    the stages' own builder (trustor.build): `seeds` seeds vmapped, split over the host
    devices when their count divides the seeds, the preset's learner shaping, schedule
    and reward scale.

    With `run` (a run directory with trained trustees and belief model) the pool and
    model are the run's and so is the config; otherwise the fast preset of `layout` with
    five randomly initialised trustee networks and belief model (the cost does not
    depend on what they learned, except through the partner's put-down rate, ~1-3% of
    steps either way). Times one jitted chunk of `updates` PPO updates, best of
    `repeats` after compilation.
    """
    from pathlib import Path

    from . import config, inference, population
    from .devices import seed_devices
    from .ppo import network_of
    from .trustor import METHODS, build, pool_env, trustee_env

    if run is None:
        cfg = config.preset("fast", layout)

        def make_env(cfg, _, with_belief):
            tnet = network_of(cfg.trustee.ppo, kitchen.NUM_HL_ACTIONS)
            pool = jax.vmap(tnet.init, in_axes=(0, None))(
                jax.random.split(jax.random.key(0), len(population.PROFILES)),
                jnp.zeros(kitchen.OBS_DIM))
            return pool_env(cfg, pool, inference.init_params(jax.random.key(1),
                                                            cfg.inference), with_belief)
    else:
        from .cli import load_run

        cfg, make_env = load_run(Path(run)), trustee_env
    cfg = config.apply_overrides(config.replace(cfg, seeds=seeds),
                                 [f"trustor.ppo.updates_per_chunk={updates}"])
    out = {"bench": "coplay", "layout": cfg.layout, "run": run, "updates": updates,
           "seeds": seeds, "seed_devices": seed_devices(seeds)}
    for method in METHODS:
        init, chunk, _, steps, _, _ = build(cfg, method, Path(run or "."), make_env)
        rs = init()
        t0 = time.perf_counter()
        step = chunk.lower(rs).compile()
        out[f"{method}_compile_s"] = time.perf_counter() - t0
        rs, _ = step(rs)
        jax.block_until_ready(rs)
        best = min(_time(lambda: jax.block_until_ready(step(rs))) for _ in range(repeats))
        out[f"{method}_steps_per_s"] = steps / best  # all seeds' steps
    ppo = cfg.trustor.ppo
    out.update(num_envs=ppo.num_envs, num_steps=ppo.num_steps,
               minibatch_size=ppo.minibatch_size, epochs=ppo.update_epochs,
               jax=jax.__version__, device=str(jax.devices()[0].device_kind),
               devices=len(jax.devices()))
    return out
