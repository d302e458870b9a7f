"""Stages 'trustpomdp', 'trustpomdp_continuous' and 'pomdp': trust co-play (4.5, B.3).

A learner in seat 0 trains by PPO against the trustee population: every environment
draws one of the ten members (five trained policies, each with high or low ability) at
every episode start. The TrustPOMDP learners read the six ABI signals of the online
belief (belief.belief_step) through the gated network; the POMDP ablation has the
same population and budget but neither the signals nor the gates. All seeds of a method
train side by side in one vmapped program.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen.config import trustor_params
from jaxtrust.methods.coplay import (
    Learner,
    NoisyGateKitchen,
    PoolKitchen,
    make_shaping,
    rollout,
)
from jaxtrust.rl import checkpoint
from jaxtrust.rl.coplay import (
    Belief,
    NetPartners,
    PoolParams,
    row_axes,
    shaping_schedule,
)
from jaxtrust.rl.devices import jit_over_seeds, mesh_record, seed_devices
from jaxtrust.rl.networks import tie_gated_heads
from jaxtrust.rl.ppo import (
    Hyper,
    RunnerState,
    carry_shardings,
    hyper_of,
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
from jaxtrust.trust import belief as online_belief
from jaxtrust.trust import model as trust_model
from jaxtrust.trust import population, trustees

# method -> (network, reads the belief)
METHODS = {
    "trustpomdp": ("abi_gated", True),
    "trustpomdp_continuous": ("abi_gated_continuous", True),
    "pomdp": ("backbone_mlp", False),
}
METHOD_IDS = {
    "trustpomdp": 1,
    "trustpomdp_continuous": 2,
    "pomdp": 3,
    "fcp": 4,
    "mep": 5,
}


def seed_keys(cfg, method: str) -> jax.Array:
    """One PRNG key per seed of a method: reproducible, different across
    methods/seeds."""
    base = jax.random.fold_in(jax.random.key(cfg.seed), METHOD_IDS[method])
    return jax.random.split(base, cfg.seeds)


def method_ppo(cfg, method: str):
    return dataclasses.replace(cfg.trustor.ppo, network=METHODS[method][0])


def belief_hooks(cfg) -> Belief:
    icfg = cfg.inference
    return Belief(
        init=lambda: online_belief.init_belief(icfg),
        step=lambda m, b, f, p: online_belief.belief_step(m, b, f, p, icfg),
        signals=lambda b: online_belief.signals_of(b, icfg),
    )


def trustee_env(
    cfg, run_dir: Path, with_belief: bool
) -> tuple[PoolKitchen, PoolParams]:
    """The co-play environment with the trained trustee population of `run_dir`."""
    pairs = trustees.load_pairs(cfg, run_dir)
    # the trustee seat [profiles], sliced on the host (an eager slice compiles a
    # program)
    pool = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[:, 1]), pairs)
    model = jnp.zeros(())
    if with_belief:
        model = trust_model.load(cfg, run_dir)
    return pool_env(cfg, pool, model, with_belief)


def pool_env(cfg, pool, model, with_belief: bool) -> tuple[PoolKitchen, PoolParams]:
    """The co-play environment over the trustee networks `pool` ([profiles], stacked)
    and the belief model parameters `model` (read only when with_belief), with cfg's
    shaping."""
    members = population.members(cfg.trustee)
    net = network_of(cfg.trustee.ppo, kitchen.NUM_HL_ACTIONS)
    params = PoolParams(
        env=trustor_params(cfg),
        pool=pool,
        net_index=jnp.array([m.profile for m in members], jnp.int32),
        greedy=jnp.array([m.high_ability for m in members]),
        beta=jnp.full((len(members),), cfg.trustee.low_ability_beta, jnp.float32),
        probs=jnp.full((len(members),), 1.0 / len(members), jnp.float32),
        model=model,
    )
    belief = belief_hooks(cfg) if with_belief else None
    partners = NetPartners(net, grouped=cfg.trustor.partner_eval == "grouped")
    kw = dict(keep_potential=cfg.trustor.keep_potential)
    if with_belief and cfg.trustor.gate_noise > 0:
        env = NoisyGateKitchen(partners, belief, **kw)
        params = params.replace(noise=jnp.float32(cfg.trustor.gate_noise))
    else:
        env = PoolKitchen(partners, belief, **kw)
    return env, with_shaping(cfg, params, cfg.trustor.ppo.gamma)


def with_shaping(cfg, params: PoolParams, gamma: float) -> PoolParams:
    """The learner shaping of cfg.trustor on a kitchen co-play env's params, its
    potential term for a learner with discount `gamma` (unchanged when the bonus, the
    potential weight and the own credit are all 0)."""
    t = cfg.trustor
    if not (t.solo_bonus or t.solo_potential or t.own_credit):
        return params
    return params.replace(
        shaping=make_shaping(
            population.SOLO_EVENTS, t.solo_bonus, t.solo_potential, gamma, t.own_credit
        )
    )


LEARNERS = tuple(METHODS) + ("fcp", "mep")
# the trustor fields that enter a learner's program as arrays, one value per row
# (rl.coplay.ROW_FIELDS: the gate noise, the shaping weights), and the learners that
# read each: one compilation trains a sweep over them
ROW_INPUTS = {
    "trustor.gate_noise": ("trustpomdp", "trustpomdp_continuous"),
    "trustor.solo_bonus": LEARNERS,
    "trustor.solo_potential": LEARNERS,
    "trustor.own_credit": LEARNERS,
}


# the gated heads' initialisation, an input of the belief learners' init: the rows
# start "independent" and those of "tied" tie their heads (networks.tie_gated_heads)
ROW_INIT = {"trustor.ppo.gate_init": ("trustpomdp", "trustpomdp_continuous")}


def env_config(cfg, settings):
    """The config a program over the sweep settings `settings` builds its env from:
    cfg with the largest gate noise and shaping weights among cfg and them, so that
    the env has the noise and the shaping wherever one setting has (row_params then
    gives each row its own values)."""
    names = [f.split(".")[1] for f in ROW_INPUTS]  # all trustor fields
    every = [cfg.trustor, *(c.trustor for c in settings)]
    top = {n: max(float(getattr(t, n)) for t in every) for n in names}
    return dataclasses.replace(cfg, trustor=dataclasses.replace(cfg.trustor, **top))


def init_inputs(method: str, keys, params: PoolParams, cfgs, gamma: float) -> tuple:
    """The inputs of the init of a program built with `settings` (build) for rows of
    configs `cfgs` [R]: their keys, their env params (row_params) and, for the
    belief learners, whether each row's heads start tied (ROW_INIT)."""
    out = (keys, row_params(params, cfgs, gamma))
    if method in METHODS and METHODS[method][1]:
        out += (jnp.asarray([c.trustor.ppo.gate_init == "tied" for c in cfgs]),)
    return out


def row_params(params: PoolParams, cfgs, gamma: float) -> PoolParams:
    """`params` with the per-row inputs of the learner rows whose configs are `cfgs`
    [R]: their Shaping stacked [R] (all weights 0 for a row without) where params has
    shaping, their gate noise [R] where params has noise. A row's zero weights and
    zero noise leave its rewards and observations those of a program without them,
    bit for bit."""
    if params.shaping is not None:
        zero = make_shaping(population.SOLO_EVENTS, 0.0, 0.0, gamma, 0.0)
        each = [with_shaping(c, params.replace(shaping=zero), gamma) for c in cfgs]
        params = params.replace(
            shaping=jax.tree.map(lambda *x: jnp.stack(x), *[p.shaping for p in each])
        )
    if params.noise is not None:
        noise = [c.trustor.gate_noise for c in cfgs]
        params = params.replace(noise=jnp.asarray(noise, jnp.float32))
    return params


def without_shaping(params: PoolParams) -> PoolParams:
    """Params for measuring the team reward alone (evaluation, stage summaries)."""
    return params.replace(shaping=None)


def schedule_of(cfg, ppo, params: PoolParams):
    """The shaping's annealing schedule for ppo.make_train (None without shaping)."""
    if params.shaping is None:
        return None
    return shaping_schedule(cfg.trustor.solo_bonus_fraction, ppo.num_updates)


def rows_of(cfg, keys, hypers: Hyper | None, ppo):
    """The learner rows of a program: (keys [R], Hyper of arrays [R]). Without `hypers`
    one row per seed with cfg's values; with hypers [G] (grid points) G x seeds rows,
    point-major, row g * seeds + s taking seed s's key, as a standalone run of point
    g would."""
    if hypers is None:
        return keys, hyper_of(ppo, (cfg.seeds,))
    g = int(jnp.shape(hypers.lr)[0])
    seeds = np.tile(np.arange(cfg.seeds), g)
    return keys[seeds], jax.tree.map(
        lambda h: jnp.repeat(jnp.asarray(h, jnp.float32), cfg.seeds), hypers
    )


def build(
    cfg,
    method: str,
    run_dir: Path,
    make_env=None,
    hypers: Hyper | None = None,
    settings=None,
):
    """The Learner (Program, env, params) of a co-play stage; make_env(cfg, run_dir,
    with_belief) -> (env, params) gives the co-play environment (default trustee_env:
    the kitchen with the trained trustees). The PPO settings of Hyper enter the program
    as arrays: `hypers` [G] (a sweep's points, rows_of) trains G x seeds learners in
    one program. `settings` (the G configs of those points) makes their ROW_INPUTS
    the rows' own too (the init's env params: row_params); the Learner's params stay
    the shared ones."""
    ppo, own = method_ppo(cfg, method), settings is not None
    tie = own and METHODS[method][1]
    if tie:  # the rows tie their own heads (ROW_INIT)
        ppo = dataclasses.replace(ppo, gate_init="independent")
    env_cfg = cfg if settings is None else env_config(cfg, settings)
    env, params = (make_env or trustee_env)(env_cfg, run_dir, METHODS[method][1])
    init, chunk = make_train(ppo, env, params, schedule_of(cfg, ppo, params))
    keys, hyp = rows_of(cfg, seed_keys(cfg, method), hypers, ppo)
    n = keys.shape[0]
    inputs = (keys, params)
    if own:
        each = [c for c in settings for _ in range(cfg.seeds)]
        inputs = init_inputs(method, keys, params, each, ppo.gamma)
    per_row = inputs[1]
    if tie:
        width = ppo.backbone[-1]

        def init(key, env_params, tied, plain=init):
            rs = plain(key, env_params)
            p = rs.agents.params
            p = jax.tree.map(
                lambda t, u: jnp.where(tied, t, u), tie_gated_heads(p, width), p
            )
            return rs._replace(agents=rs.agents._replace(params=p))

    # the seeds share one copy of the pool and the belief model (env_params unbatched
    # but for the rows' own inputs): belief.belief_step's fast path runs the model
    # only for the envs whose partner put something down, which needs unbatched model
    # parameters
    p_axes = row_axes(per_row, 0 if own else None, None)
    axes = RunnerState(*([0] * 6), env_params=p_axes)
    # the rows over the mesh's replicate devices (each row's envs over its env
    # devices), the shared pool and model on each
    state = lambda lay: carry_shardings(  # noqa: E731
        lay, row_axes(per_row, lay.rows if own else lay.shared, lay.shared)
    )
    v_init = jit_over_seeds(
        jax.vmap(init, in_axes=(0, p_axes) + (0,) * (len(inputs) - 2), out_axes=axes),
        n,
        outs=state,
        num_envs=ppo.num_envs,
    )
    v_chunk = jit_over_seeds(
        jax.vmap(chunk, in_axes=(axes, 0), out_axes=(axes, 0)),
        n,
        ins=lambda lay: (state(lay), lay.rows),
        outs=lambda lay: (state(lay), lay.rows),
        num_envs=ppo.num_envs,
    )
    steps = ppo.updates_per_chunk * ppo.batch_size * n
    return Learner(
        Program(
            BoundInit(v_init, inputs),
            BoundChunk(v_chunk, hyp),
            ppo.num_chunks,
            steps,
        ),
        env,
        params,
    )


def rows_in(tree) -> int:
    """The leading (row) size of a stacked pytree."""
    return int(jax.tree.leaves(tree)[0].shape[0])


def rows(carry: RunnerState, start: int, stop: int) -> RunnerState:
    """Learner rows start:stop of a co-play carry (the shared env params whole)."""
    cut = lambda x: x[start:stop]  # noqa: E731
    return carry._replace(
        **{f: jax.tree.map(cut, getattr(carry, f)) for f in carry._fields[:6]}
    )


def describe(metrics, horizon: int):
    """Metrics row and progress text: team reward per episode of each seed (without the
    learner bonus; the learner's own reward with it as learner_reward_per_episode)."""
    rate = np.asarray(metrics["mean_team_reward"]).mean(axis=1) * horizon  # [seeds]
    own = np.asarray(metrics["mean_reward"]).mean(axis=1)[:, 0] * horizon
    ent = np.asarray(metrics["entropy"])[:, -1, 0]
    row = {
        "team_reward_per_episode": [round(float(x), 2) for x in rate],
        "learner_reward_per_episode": [round(float(x), 2) for x in own],
        "entropy": [round(float(x), 3) for x in ent],
    }
    return row, "team reward/episode " + " ".join(f"{x:.0f}" for x in rate)


def save_agents(run_dir: Path, method: str, params) -> None:
    """Write a stage's final learners [seeds, 1, ...]."""
    checkpoint.save_model(str(run_dir / "models" / method), params)


def load_agents(run_dir: Path, method: str, like):
    """Trained learner params [seeds, 1, ...] of a method (`like`: a matching
    pytree)."""
    like = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), like)
    return checkpoint.restore(str(run_dir / "models" / method), 0, like)


def population_returns(
    cfg, method: str, env, params, agents, episodes: int, seed: int = 7
):
    """Mean team return of every seed's learner (greedy) with each trustee member
    [S, M]."""
    net = network_of(method_ppo(cfg, method), kitchen.NUM_HL_ACTIONS)
    m = len(population.members(cfg.trustee))
    members = jnp.repeat(jnp.arange(m), episodes)

    def one(agent):
        ret = rollout(
            env,
            net.apply,
            jax.tree.map(lambda x: x[0], agent),
            params,
            jax.random.key(seed),
            members,
        )
        return ret.reshape(m, episodes).mean(1)

    return np.asarray(jax.jit(jax.vmap(one))(agents))


def _build_of(method: str):
    def build_stage(cfg, run_dir: Path, resume: bool, log=print) -> Built:
        program, env, params = build(cfg, method, run_dir)
        horizon = int(params.env.max_steps)
        return Built(program, lambda m: describe(m, horizon), (env, params))

    return build_stage


def _save_of(method: str):
    def save(cfg, run_dir: Path, carry, context, summary) -> dict:
        """Save the learners [seeds, 1, ...]; their returns with each trustee."""
        env, params = context
        agents = carry.agents.params
        save_agents(run_dir, method, agents)
        if isinstance(env, NoisyGateKitchen):  # the summary plays the belief as it is
            env = env.without_noise()
        rets = population_returns(
            cfg,
            method,
            env,
            without_shaping(params),
            agents,
            cfg.trustor.eval_episodes,
        )
        names = [mm.name for mm in population.members(cfg.trustee)]
        return dict(
            digest=digest(agents),
            seeds=cfg.seeds,
            seed_devices=seed_devices(rows_in(agents)),
            mesh=mesh_record(rows_in(agents), method_ppo(cfg, method).num_envs),
            final_mean_return=[round(float(x), 2) for x in rets.mean(1)],
            return_per_trustee={
                n: [round(float(x), 2) for x in rets[:, k]] for k, n in enumerate(names)
            },
        )

    return save


# trustor fields no stage's result depends on: each co-play stage sets its own network
# (method_ppo), and two exact reformulations of the same functions
UNREAD = ("trustor.ppo.network", "trustor.ppo.gate_impl", "trustor.partner_eval")
# the belief learners' gates (networks.ABIGatedExtractor; gate_prior: binary gates
# only) and the gate noise: read only by these stages
GATE_FIELDS = {
    "trustor.gate_noise": ("trustpomdp", "trustpomdp_continuous"),
    "trustor.ppo.gate_prior": ("trustpomdp",),
    "trustor.ppo.gate_init": ("trustpomdp", "trustpomdp_continuous"),
    "trustor.ppo.gate_shared": ("trustpomdp", "trustpomdp_continuous"),
}


def ignored_fields(method: str) -> tuple[str, ...]:
    """The trustor fields a learner stage (co-play, FCP, MEP) does not read."""
    return UNREAD + tuple(f for f, ms in GATE_FIELDS.items() if method not in ms)


def stage_of(method: str) -> Stage:
    """The Stage record of a co-play method."""
    belief = METHODS[method][1]
    return Stage(
        method,
        _build_of(method),
        _save_of(method),
        needs=("trustees", "inference") if belief else ("trustees",),
        reads=("layout", "seed", "seeds", "population", "kitchen", "trustee")
        + (("inference",) if belief else ())
        + ("trustor",),
        ignores=ignored_fields(method),
        method=True,
    )


SPECS = {m: stage_of(m) for m in METHODS}


def train(
    cfg, run_dir: Path, resume: bool, log=print, method: str = "trustpomdp"
) -> dict:
    """Train all seeds of a co-play method; save the learners; return the stage
    summary."""
    return train_stage(SPECS[method], cfg, run_dir, resume, log)
