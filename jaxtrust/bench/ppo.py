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
import optax

from jaxtrust.kitchen import env as kitchen
from jaxtrust.pipeline.provenance import cpu_model
from jaxtrust.rl.devices import jit_over_seeds
from jaxtrust.rl.losses import Batch
from jaxtrust.rl.networks import make_network
from jaxtrust.rl.ppo import (
    PPOConfig,
    hyper_of,
    make_agent_update,
    make_rollout_step,
    make_train,
)


def matmul_gflops(n: int = 2048, repeats: int = 5) -> float:
    """Measured float32 GFLOP/s of an n x n matrix product."""
    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    f = jax.jit(lambda x, y: x @ y)
    f(a, a).block_until_ready()
    best = min(best_time(lambda: f(a, a).block_until_ready()) for _ in range(repeats))
    return 2 * n**3 / best / 1e9


def best_time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def xla_flops(fn, *args) -> float:
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost.get("flops", 0.0))


def piece_flops(cfg, env, net, rs) -> tuple[float, float]:
    """XLA's FLOPs of the loop-free pieces of a PPO update (XLA does not multiply a
    while-loop body by its trip count): one vectorised rollout step from RunnerState
    `rs`, and one minibatch gradient step of agent 0 (cfg.minibatch_size rows)."""
    f_roll = xla_flops(lambda r: make_rollout_step(cfg, env, net.apply)(r, None), rs)
    n = cfg.minibatch_size
    one_step = dataclasses.replace(
        cfg,
        update_epochs=1,
        num_envs=n,
        num_steps=1,
        num_minibatches=1,
    )
    update = make_agent_update(one_step, net.apply)
    agent = jax.tree.map(lambda x: x[0], rs.agents)
    mb = Batch(
        obs=jnp.zeros((n, env.obs_dim)),
        actions=jnp.zeros(n, jnp.int32),
        log_probs=jnp.zeros(n),
        values=jnp.zeros(n),
        advantages=jnp.ones(n),
        targets=jnp.zeros(n),
    )
    hyper = hyper_of(cfg)
    return f_roll, xla_flops(
        lambda a, b: update(a, b, jax.random.key(0), hyper), agent, mb
    )


def bench_train(
    num_envs: int = 256,
    num_steps: int = 128,
    minibatch_size: int = 4096,
    epochs: int = 10,
    hidden=(256, 128, 64),
    layout: str = "resource_asymmetry",
    repeats: int = 2,
    **_,
) -> dict:
    """Measure PPO env steps collected and trained on per second, and the FLOP share."""
    batch = num_envs * num_steps
    cfg = PPOConfig(
        num_envs=num_envs,
        num_steps=num_steps,
        num_minibatches=max(1, batch // minibatch_size),
        update_epochs=epochs,
        hidden=tuple(hidden),
        total_steps=batch,
        updates_per_chunk=1,
    )
    env, params = kitchen.KitchenEnv(), kitchen.make_params(layout)
    init, chunk = make_train(cfg, env, params)
    rs = jax.jit(init)(jax.random.key(0))
    t0 = time.perf_counter()
    step = jax.jit(chunk).lower(rs).compile()
    compile_s = time.perf_counter() - t0
    rs, _ = step(rs)
    jax.block_until_ready(rs)
    best = min(
        best_time(lambda: jax.block_until_ready(step(rs))) for _ in range(repeats)
    )
    # FLOPs of the loop-free pieces
    net = make_network(cfg.network, env.num_actions, cfg.hidden, cfg.activation)
    f_roll, f_mb = piece_flops(cfg, env, net, rs)
    flops_per_step = (
        f_roll / num_envs + env.num_agents * epochs * f_mb * cfg.num_minibatches / batch
    )
    steps_per_s = batch / best
    peak = matmul_gflops()
    achieved = flops_per_step * steps_per_s / 1e9
    return {
        "bench": "train",
        "layout": layout,
        "num_envs": num_envs,
        "num_steps": num_steps,
        "minibatch_size": cfg.minibatch_size,
        "epochs": epochs,
        "hidden": list(hidden),
        "learning_agents": env.num_agents,
        "train_steps_per_s": steps_per_s,
        "update_s": best,
        "compile_s": compile_s,
        "flops_per_step": flops_per_step,
        "achieved_gflops": achieved,
        "matmul_gflops": peak,
        "flop_fraction": achieved / peak,
        "jax": jax.__version__,
        "device": str(jax.devices()[0].device_kind),
    }


def devices_matmul_gflops(devices: int, n: int = 2048, repeats: int = 5) -> float:
    """Measured float32 GFLOP/s of one n x n matrix product on each of `devices` host
    devices at once (the rate the co-play learners' seeds, split over them, share)."""
    if devices <= 1:
        return matmul_gflops(n, repeats)
    a = jax.random.normal(jax.random.key(0), (devices, n, n), jnp.float32)
    f = jit_over_seeds(
        lambda x: jnp.einsum("bij,bjk->bik", x, x),
        devices,
        ins=lambda lay: (lay.rows,),
        outs=lambda lay: lay.rows,
    )
    f(a).block_until_ready()
    best = min(best_time(lambda: f(a).block_until_ready()) for _ in range(repeats))
    return devices * 2 * n**3 / best / 1e9


def bench_gated(rows: int = 2048, steps: int = 16, repeats: int = 5, **_) -> dict:
    """The gated network's minibatch gradient step (PPO's loss shape: log-probabilities
    and a squared value, then Adam) on `rows` random rows, for each gate_impl of the
    binary and continuous networks and POMDP's network of the same size, `steps` steps
    in one jitted scan, best of `repeats`, every variant in turn within each round."""
    obs = jax.random.normal(jax.random.key(1), (rows, kitchen.OBS_DIM + 6))
    obs = obs.at[:, kitchen.OBS_DIM : kitchen.OBS_DIM + 3].set(
        jax.random.uniform(jax.random.key(2), (rows, 3))
    )
    actions = jax.random.randint(jax.random.key(3), (rows,), 0, kitchen.NUM_HL_ACTIONS)
    variants = {
        f"{name}_{impl}": (name, impl)
        for name in ("abi_gated", "abi_gated_continuous")
        for impl in ("copies", "factored", "grouped")
    }
    variants["pomdp"] = ("backbone_mlp", "grouped")
    tx = optax.adam(1e-3)
    jobs = {}
    for tag, (name, impl) in variants.items():
        net = make_network(
            name, kitchen.NUM_HL_ACTIONS, (128, 64), "tanh", gate_impl=impl
        )
        x = obs if name != "backbone_mlp" else obs[:, : kitchen.OBS_DIM]
        params = net.init(jax.random.key(0), x[0])

        def loss(p, x, apply=net.apply):
            logits, value = apply(p, x)
            logp = jax.nn.log_softmax(logits)[jnp.arange(rows), actions]
            return -jnp.mean(logp) + jnp.mean(value**2)

        def run(p, o, x):
            def body(c, _):
                p, o = c
                u, o = tx.update(jax.grad(loss)(p, x), o, p)
                return (optax.apply_updates(p, u), o), None

            return jax.lax.scan(body, (p, o), None, length=steps)[0]

        fn = jax.jit(run).lower(params, tx.init(params), x).compile()
        args = (params, tx.init(params), x)
        jax.block_until_ready(fn(*args))
        jobs[tag] = (fn, args)
    best = {tag: float("inf") for tag in jobs}
    for _ in range(repeats):
        for tag, (fn, args) in jobs.items():
            t = best_time(lambda: jax.block_until_ready(fn(*args)))  # noqa: B023
            best[tag] = min(best[tag], t)
    out = {"bench": "gated", "rows": rows, "steps": steps}
    out.update({f"{tag}_ms_per_step": 1e3 * t / steps for tag, t in best.items()})
    out.update(
        jax=jax.__version__, device=str(jax.devices()[0].device_kind), cpu=cpu_model()
    )
    return out
