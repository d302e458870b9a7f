"""Co-play training throughput: ``python -m jaxtrust.bench coplay [--json]``, every
co-play learner (trustpomdp, trustpomdp_continuous, pomdp, and the FCP and MEP learners)
through the stages' own builders, with XLA's FLOPs per env step and the share of the
matrix-product rate measured in the same run; ``--compare`` against the reference
implementations of the same functions, interleaved in one process.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.bench.ppo import best_time, devices_matmul_gflops, piece_flops
from jaxtrust.kitchen import env as kitchen
from jaxtrust.methods import trustor, zsc
from jaxtrust.methods.trustor import pool_env, trustee_env
from jaxtrust.pipeline import config
from jaxtrust.pipeline.cli import load_run
from jaxtrust.pipeline.provenance import cpu_model
from jaxtrust.rl import checkpoint
from jaxtrust.rl.devices import (
    check_mesh,
    current_mesh,
    mesh_record,
    parse_mesh,
    seed_devices,
    set_mesh,
)
from jaxtrust.rl.ppo import (
    PPOConfig,
    init_agent_params,
    make_components,
    network_of,
)
from jaxtrust.trust import model as trust_model
from jaxtrust.trust import population

LEARNERS = ("trustpomdp", "trustpomdp_continuous", "pomdp", "fcp", "mep")
# the reference implementations of the same functions (bench coplay --compare): the
# gated heads over the built 390 gated features, every partner network on every env
REFERENCE = ("trustor.ppo.gate_impl=copies", "trustor.partner_eval=all")


def random_snapshots(cfg, key=None):
    """Self-play snapshots [K, F, 2, ...] of randomly initialised networks, shaped as
    zsc.train_population's (the cost of the FCP and MEP learners does not depend on
    what the partners learned, only on how many there are)."""
    k, nf = cfg.zsc.population, len(cfg.zsc.snapshot_fractions)
    net = network_of(cfg.zsc.sp_ppo, kitchen.NUM_HL_ACTIONS)
    keys = jax.random.split(jax.random.key(2) if key is None else key, k * nf)
    init = jax.vmap(lambda kk: init_agent_params(net, kk, 2, kitchen.OBS_DIM))
    flat = jax.jit(init)(keys)
    return jax.tree.map(lambda x: np.asarray(x).reshape((k, nf) + x.shape[1:]), flat)


def random_env(cfg, _run_dir, with_belief: bool):
    """trustor.build's make_env with randomly initialised trustee networks and belief
    model in place of a run's (the cost does not depend on what they learned)."""
    tnet = network_of(cfg.trustee.ppo, kitchen.NUM_HL_ACTIONS)
    pool = jax.vmap(tnet.init, in_axes=(0, None))(
        jax.random.split(jax.random.key(0), len(population.of(cfg.trustee).profiles)),
        jnp.zeros(kitchen.OBS_DIM),
    )
    model = trust_model.init_params(jax.random.key(1), cfg.inference)
    return pool_env(cfg, pool, model, with_belief)


def coplay_flops_per_step(ppo: PPOConfig, env, params) -> float:
    """XLA's FLOPs per env step of one seed of a co-play learner: one vectorised
    rollout step (the game, the partners, the belief, the learner's forward pass) per
    env plus update_epochs minibatch gradient steps per minibatch of transitions."""
    init, _ = make_components(ppo, env, params)
    rs = jax.jit(init)(jax.random.key(0))
    f_roll, f_mb = piece_flops(ppo, env, network_of(ppo, env.num_actions), rs)
    return (
        f_roll / ppo.num_envs
        + ppo.update_epochs * f_mb * ppo.num_minibatches / ppo.batch_size
    )


def _coplay_learner(cfg, method: str, run: str | None, make_env, snaps):
    """(init, jitted chunk, env steps per chunk, PPOConfig, env, params)."""
    if method in trustor.METHODS:
        (init, chunk, _, steps), env, params = trustor.build(
            cfg, method, Path(run or "."), make_env
        )
        return init, chunk, steps, trustor.method_ppo(cfg, method), env, params
    (init, chunk, _, steps), env, params = zsc.build_learner(cfg, method, snaps[method])
    return init, chunk, steps, zsc.learner_ppo(cfg), env, params


def bench_coplay(
    layout: str = "resource_asymmetry",
    updates: int = 4,
    repeats: int = 3,
    seeds: int = 1,
    run: str | None = None,
    compare: bool = False,
    learners=LEARNERS,
    meshes=None,
    **_,
) -> dict:
    """Co-play training throughput of the fast preset's learners (TrustPOMDP, its
    continuous variant, POMDP, the FCP and the MEP learner), through the stages' own
    builders (trustor.build, zsc.build_learner): `seeds` seeds vmapped, split over the
    host devices when their count divides the seeds, the preset's learner shaping,
    schedule and reward scale.

    With `run` (a run directory with trained trustees and belief model) the pool, the
    model, the config and, where the run has them, the self-play snapshots are the
    run's; otherwise the fast preset of `layout` with randomly initialised trustee
    networks, belief model and self-play snapshots (the cost does not depend on what
    they learned, except through the partner's put-down rate, ~1-3% of steps either
    way). Times one jitted chunk of `updates` PPO updates (steps/s counts the training
    steps; MEP's chunk also plays its ranking episodes), best of `repeats` after
    compilation, every learner in turn within each repeat. Each learner's XLA FLOPs
    per env step are set against the measured matrix-product rate of the devices its
    seeds run on. `compare` also builds every learner with the REFERENCE
    implementations and times both, interleaved, with their ratio. `meshes` (--mesh
    texts, rl.devices.parse_mesh) builds and times every learner under each mesh,
    interleaved, its keys prefixed "[MESH] ".
    """
    if run is None:
        cfg, make_env = config.preset("fast", layout), random_env
    else:
        cfg, make_env = load_run(Path(run)), trustee_env
    cfg = config.apply_overrides(
        config.replace(cfg, seeds=seeds),
        [
            f"trustor.ppo.updates_per_chunk={updates}",
            f"zsc.learner_ppo.updates_per_chunk={updates}",
        ],
    )
    for mesh in meshes or ():  # MeshError before anything compiles
        for method in learners:
            ppo = (
                zsc.learner_ppo(cfg)
                if method in ("fcp", "mep")
                else trustor.method_ppo(cfg, method)
            )
            check_mesh(parse_mesh(mesh), seeds, ppo.num_envs, method)
    snaps = {m: _run_snapshots(cfg, run, m) for m in ("fcp", "mep") if m in learners}
    variants = {"": cfg}
    if compare:
        variants["reference_"] = config.apply_overrides(cfg, list(REFERENCE))
    out = {
        "bench": "coplay",
        "layout": cfg.layout,
        "run": run,
        "updates": updates,
        "seeds": seeds,
        "seed_devices": seed_devices(seeds),
        "compare": compare,
    }
    jobs = []
    before = current_mesh()
    for mesh in meshes or [None]:
        if mesh is not None:
            set_mesh(parse_mesh(mesh))
        where = "" if mesh is None else f"[{mesh}] "
        out[f"{where}mesh"] = mesh_record(seeds, cfg.trustor.ppo.num_envs)
        for method in learners:
            for vtag, vcfg in variants.items():
                tag = where + vtag
                init, chunk, steps, ppo, env, params = _coplay_learner(
                    vcfg, method, run, make_env, snaps
                )
                rs = init()
                t0 = time.perf_counter()
                step = chunk.compile(rs)
                out[f"{tag}{method}_compile_s"] = time.perf_counter() - t0
                rs, _ = step(rs)
                jax.block_until_ready(rs)
                flops = coplay_flops_per_step(ppo, env, params)
                out[f"{tag}{method}_flops_per_step"] = flops
                used = mesh_record(seeds, ppo.num_envs)
                jobs.append(
                    (tag, method, step, rs, steps, used["replicate"] * used["env"])
                )
                print(
                    f"[bench coplay] {tag}{method}: compiled in "
                    f"{out[f'{tag}{method}_compile_s']:.1f} s",
                    file=sys.stderr,
                    flush=True,
                )
    set_mesh(before)
    best: dict = {}
    for r in range(repeats):  # interleaved: every variant of every learner each round
        for tag, method, step, rs, _, _ in jobs:
            t = best_time(lambda: jax.block_until_ready(step(rs)))  # noqa: B023
            best[tag, method] = min(best.get((tag, method), float("inf")), t)
        print(
            f"[bench coplay] timed round {r + 1} of {repeats}",
            file=sys.stderr,
            flush=True,
        )
    rates = {n: devices_matmul_gflops(n) for n in {j[5] for j in jobs}}
    for tag, method, _, _, steps, n in jobs:
        sps = steps / best[tag, method]  # all seeds' steps
        out[f"{tag}{method}_steps_per_s"] = sps
        out[f"{tag}{method}_flop_fraction"] = (
            out[f"{tag}{method}_flops_per_step"] * sps / 1e9 / rates[n]
        )
    rate = rates[max(rates)]
    if compare:
        for method in learners:
            out[f"{method}_speedup"] = (
                out[f"{method}_steps_per_s"] / out[f"reference_{method}_steps_per_s"]
            )
    ppo = cfg.trustor.ppo
    out.update(
        matmul_gflops=rate,
        num_envs=ppo.num_envs,
        num_steps=ppo.num_steps,
        minibatch_size=ppo.minibatch_size,
        epochs=ppo.update_epochs,
        jax=jax.__version__,
        device=str(jax.devices()[0].device_kind),
        devices=len(jax.devices()),
        cpu=cpu_model(),
    )
    return out


def _run_snapshots(cfg, run: str | None, method: str):
    """The run's self-play snapshots of `method` (fcp, mep) if it has them, else
    random ones."""
    if run is not None:
        model_dir = Path(run) / "models" / f"{method}_population"
        if checkpoint.latest_step(str(model_dir)) is not None:
            init = zsc.build_population(cfg, method == "mep").init
            like = jax.eval_shape(lambda: init()[1])
            like = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), like)
            return checkpoint.restore(str(model_dir), 0, like)
    return random_snapshots(cfg)
