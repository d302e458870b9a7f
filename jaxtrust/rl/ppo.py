"""Generic multi-agent PPO engine (PureJaxRL style): every agent has its own params and
optimizer. Any game that satisfies ``EngineEnv`` trains here."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxtrust.rl.config import EngineEnv, PPOConfig
from jaxtrust.rl.losses import Batch, categorical_log_prob, compute_gae, ppo_loss
from jaxtrust.rl.networks import make_network


class Hyper(NamedTuple):
    """The PPO settings a training program can take as arrays (one value per run of a
    vmapped axis), so that one compilation trains a sweep over them. A program built
    without them uses the config's values as constants."""

    lr: Any
    ent_coef: Any
    clip_eps: Any
    vf_coef: Any


def hyper_of(cfg: PPOConfig, batch: tuple[int, ...] | None = None) -> Hyper:
    """cfg's values as a Hyper: Python floats (batch None), or float32 arrays of shape
    `batch` (the program's inputs)."""
    if batch is None:
        return Hyper(*(getattr(cfg, f) for f in Hyper._fields))
    return Hyper(
        *(jnp.full(batch, getattr(cfg, f), jnp.float32) for f in Hyper._fields)
    )


class AgentState(NamedTuple):
    """One agent's learner: params and optax state (leading [A] axis when stacked)."""

    params: Any
    opt_state: Any


class Transition(NamedTuple):
    """One rollout step for all envs and agents; fields [E, A, ...] ([T, E, A, ...] when
    stacked).

    obs [E, A, D], actions/log_probs/values/rewards/dones/truncated/bootstrap_value
    [E, A], completed_return [E, A] (episode return where an episode ended at this step,
    else 0), team_reward [E] (info["team_reward"] where the env reports it, e.g. beside
    a learner bonus or MEP's entropy bonus; else agent 0's reward).
    """

    obs: jax.Array
    actions: jax.Array
    log_probs: jax.Array
    values: jax.Array
    rewards: jax.Array
    dones: jax.Array
    truncated: jax.Array
    bootstrap_value: jax.Array
    completed_return: jax.Array
    team_reward: jax.Array


class RunnerState(NamedTuple):
    """Training carry: agents [A] stacked, env_state [E], obs [E, A, D], ep_return
    [E, A]."""

    agents: AgentState
    env_state: Any
    obs: jax.Array
    ep_return: jax.Array
    key: jax.Array  # typed PRNG key []
    update_step: jax.Array  # int32 []
    env_params: Any


def carry_shardings(lay, env_params=None) -> RunnerState:
    """A RunnerState of the shardings of a rows-stacked carry under a
    devices.Layout: the envs' arrays over (replicate, env), the rest over replicate;
    env_params as given (default: with the rows)."""
    return RunnerState(
        lay.rows,
        lay.envs,
        lay.envs,
        lay.envs,
        lay.rows,
        lay.rows,
        lay.rows if env_params is None else env_params,
    )


def _global_norm(tree) -> jax.Array:
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree.leaves(tree)))


def _tree_finite(tree) -> jax.Array:
    leaves = [
        jnp.all(jnp.isfinite(x))
        for x in jax.tree.leaves(tree)
        if jnp.issubdtype(x.dtype, jnp.inexact)
    ]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)


def make_optimizer(cfg: PPOConfig, lr=None) -> optax.GradientTransformation:
    """clip_by_global_norm + Adam, with optional linear LR annealing to 0 over
    num_updates; `lr` (a float or a traced array) defaults to cfg.lr. Its state does
    not depend on `lr`, so one state serves any value."""
    base = cfg.lr if lr is None else lr
    steps_per_update = cfg.num_minibatches * cfg.update_epochs
    if cfg.anneal_lr:

        def rate(count):
            frac = 1.0 - (count // steps_per_update) / cfg.num_updates
            return base * jnp.maximum(frac, 0.0)
    else:
        rate = base
    return optax.chain(
        optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(rate, eps=cfg.adam_eps)
    )


def apply_agents(
    apply_fn: Callable, params: Any, obs: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Apply stacked per-agent params [A] to obs [..., A, D] -> logits [..., A, n],
    values [..., A]."""
    lead = obs.shape[:-2]
    a, d = obs.shape[-2:]
    flat = jnp.moveaxis(obs.reshape((-1, a, d)), 1, 0)  # [A, N, D]
    logits, values = jax.vmap(apply_fn)(params, flat)
    logits = jnp.moveaxis(logits, 0, 1).reshape(lead + (a, -1))
    values = jnp.moveaxis(values, 0, 1).reshape(lead + (a,))
    return logits, values


def make_rollout_step(cfg: PPOConfig, env: EngineEnv, apply_fn: Callable) -> Callable:
    """Scan body for one vectorised env step: (RunnerState, None) -> (RunnerState,
    Transition)."""

    def rollout_step(rs: RunnerState, _):
        key, k_act, k_env = jax.random.split(rs.key, 3)
        logits, values = apply_agents(apply_fn, rs.agents.params, rs.obs)
        actions = jax.random.categorical(k_act, logits).astype(jnp.int32)  # [E, A]
        log_probs = categorical_log_prob(logits, actions)
        env_keys = jax.random.split(k_env, cfg.num_envs)
        obs, env_state, reward, done, info = jax.vmap(
            env.step, in_axes=(0, 0, 0, None)
        )(env_keys, rs.env_state, actions, rs.env_params)
        done_a = jnp.broadcast_to(done[:, None], reward.shape)
        trunc_a = jnp.broadcast_to(info["truncated"][:, None], reward.shape) & done_a
        if cfg.bootstrap_truncation:
            if "final_obs" not in info:
                raise KeyError(
                    "bootstrap_truncation=True needs info['final_obs'] from env.step"
                )
            _, boot = apply_agents(apply_fn, rs.agents.params, info["final_obs"])
            boot = jax.lax.stop_gradient(boot)
        else:
            boot = jnp.zeros_like(values)
        reward = reward.astype(jnp.float32)
        ep_ret = rs.ep_return + reward
        tr = Transition(
            obs=rs.obs,
            actions=actions,
            log_probs=log_probs,
            values=values,
            rewards=reward,
            dones=done_a,
            truncated=trunc_a,
            bootstrap_value=boot,
            completed_return=jnp.where(done_a, ep_ret, 0.0),
            team_reward=jnp.asarray(
                info["team_reward"] if "team_reward" in info else reward[:, 0],
                jnp.float32,
            ),
        )
        rs = rs._replace(
            env_state=env_state,
            obs=obs,
            key=key,
            ep_return=jnp.where(done_a, 0.0, ep_ret),
        )
        return rs, tr

    return rollout_step


def make_agent_update(cfg: PPOConfig, apply_fn: Callable) -> Callable:
    """One agent's PPO update (epochs > minibatches scans): (AgentState, Batch [B], key,
    Hyper) -> (AgentState, aux)."""

    def agent_update(agent: AgentState, batch: Batch, key, hyper: Hyper):
        tx = make_optimizer(cfg, hyper.lr)

        def loss_fn(params, mb):
            return ppo_loss(
                params,
                apply_fn,
                mb,
                hyper.clip_eps,
                hyper.vf_coef,
                hyper.ent_coef,
                cfg.clip_value,
                normalize_advantages=cfg.normalize_advantages,
            )

        grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

        def minibatch_step(agent: AgentState, mb: Batch):
            (total, aux), grads = grad_fn(agent.params, mb)
            updates, opt_state = tx.update(grads, agent.opt_state, agent.params)
            params = optax.apply_updates(agent.params, updates)
            aux = dict(aux, total_loss=total, grad_norm=_global_norm(grads))
            return AgentState(params, opt_state), aux

        def epoch(agent: AgentState, k):
            perm = jax.random.permutation(k, cfg.batch_size)
            mbs = jax.tree.map(
                lambda x: x[perm].reshape(
                    (cfg.num_minibatches, cfg.minibatch_size) + x.shape[1:]
                ),
                batch,
            )
            return jax.lax.scan(minibatch_step, agent, mbs)

        agent, aux = jax.lax.scan(
            epoch, agent, jax.random.split(key, cfg.update_epochs)
        )
        return agent, jax.tree.map(jnp.mean, aux)

    return agent_update


def make_update(cfg: PPOConfig, env: Any, apply_fn: Callable) -> Callable:
    """One full PPO update for all agents: (RunnerState, Hyper or None) -> (RunnerState,
    metrics dict); None: cfg's values as constants."""
    rollout_step = make_rollout_step(cfg, env, apply_fn)
    agent_update = make_agent_update(cfg, apply_fn)

    def update(rs: RunnerState, hyper: Hyper | None = None):
        hyper = hyper_of(cfg) if hyper is None else hyper
        # [T, E, A, ...]
        rs, traj = jax.lax.scan(rollout_step, rs, None, length=cfg.num_steps)
        _, last_value = apply_agents(apply_fn, rs.agents.params, rs.obs)  # [E, A]
        gae_kw = {}
        if cfg.bootstrap_truncation:
            gae_kw = dict(
                truncated=traj.truncated, bootstrap_value=traj.bootstrap_value
            )
        adv, targets = compute_gae(
            traj.rewards * cfg.reward_scale,
            traj.values,
            traj.dones,
            last_value,
            cfg.gamma,
            cfg.gae_lambda,
            **gae_kw,
        )

        def per_agent(x):  # [T, E, A, ...] -> [A, T*E, ...]
            x = jnp.moveaxis(x, 2, 0)
            return x.reshape((x.shape[0], cfg.batch_size) + x.shape[3:])

        batch = Batch(
            obs=per_agent(traj.obs),
            actions=per_agent(traj.actions),
            log_probs=per_agent(traj.log_probs),
            values=per_agent(traj.values),
            advantages=per_agent(adv),
            targets=per_agent(targets),
        )
        key, k_upd = jax.random.split(rs.key)
        agent_keys = jax.random.split(k_upd, env.num_agents)
        agents, aux = jax.vmap(agent_update, in_axes=(0, 0, 0, None))(
            rs.agents, batch, agent_keys, hyper
        )

        n_done = jnp.sum(traj.dones, axis=(0, 1))  # [A]
        metrics = dict(aux)
        metrics["episode_return"] = jnp.sum(
            traj.completed_return, axis=(0, 1)
        ) / jnp.maximum(n_done, 1)
        metrics["episode_count"] = n_done[0].astype(jnp.int32)
        metrics["mean_reward"] = jnp.mean(traj.rewards, axis=(0, 1))
        metrics["mean_team_reward"] = jnp.mean(traj.team_reward)
        metrics["update_step"] = rs.update_step + 1
        metrics["finite"] = _tree_finite(aux) & _tree_finite(agents.params)
        rs = rs._replace(agents=agents, key=key, update_step=rs.update_step + 1)
        return rs, metrics

    return update


def network_of(cfg: PPOConfig, num_actions: int):
    """The flax module a PPOConfig names."""
    return make_network(
        cfg.network,
        num_actions,
        cfg.hidden,
        cfg.activation,
        cfg.backbone,
        cfg.gate_prior,
        cfg.gate_init,
        cfg.gate_shared,
        cfg.gate_impl,
    )


def init_agent_params(network, key: jax.Array, num_agents: int, obs_dim: int):
    """The parameters [num_agents, ...] of `num_agents` networks from one key
    (init's)."""
    dummy = jnp.zeros((obs_dim,), jnp.float32)
    return jax.vmap(network.init, in_axes=(0, None))(
        jax.random.split(key, num_agents), dummy
    )


def agent_params_like(
    cfg: PPOConfig,
    num_actions: int,
    obs_dim: int,
    num_agents: int,
    batch: tuple[int, ...] = (),
):
    """Shapes and dtypes (ShapeDtypeStruct) of init's agent parameters with leading axes
    `batch` (seeds, profiles, ...) + [num_agents]: the target of a checkpoint restore,
    traced from the network alone (no environment, no training program)."""
    network = network_of(cfg, num_actions)
    one = jax.eval_shape(
        lambda k: init_agent_params(network, k, num_agents, obs_dim), jax.random.key(0)
    )
    return jax.tree.map(
        lambda s: jax.ShapeDtypeStruct(tuple(batch) + s.shape, s.dtype), one
    )


def make_components(
    cfg: PPOConfig, env: EngineEnv, default_env_params: Any
) -> tuple[Callable, Callable]:
    """(init(key, env_params=None) -> RunnerState, update(RunnerState, Hyper or None)
    -> (RunnerState, metrics)): one PPO update for stages that act between updates (e.g.
    MEP's population)."""
    network = network_of(cfg, env.num_actions)
    tx = make_optimizer(cfg)
    update = make_update(cfg, env, network.apply)

    def init(key: jax.Array, env_params: Any = None) -> RunnerState:
        p = default_env_params if env_params is None else env_params
        key, k_net, k_env = jax.random.split(key, 3)
        params = init_agent_params(network, k_net, env.num_agents, env.obs_dim)
        agents = AgentState(params, jax.vmap(tx.init)(params))
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_env, cfg.num_envs), p
        )
        return RunnerState(
            agents=agents,
            env_state=env_state,
            obs=obs.astype(jnp.float32),
            ep_return=jnp.zeros((cfg.num_envs, env.num_agents), jnp.float32),
            key=key,
            update_step=jnp.zeros((), jnp.int32),
            env_params=p,
        )

    return init, update


def make_train(
    cfg: PPOConfig,
    env: EngineEnv,
    default_env_params: Any,
    schedule: Callable | None = None,
) -> tuple[Callable, Callable]:
    """Return pure (init(key, env_params=None) -> RunnerState, train_chunk(RunnerState,
    hyper=None) -> (RunnerState, metrics)); `hyper` (a Hyper of arrays) gives the PPO
    settings as the program's inputs, None cfg's values as constants.

    train_chunk runs cfg.updates_per_chunk updates in one lax.scan; metrics are a dict
    of arrays with leading [updates_per_chunk] axis: per-agent [U, A]
    losses/entropy/approx_kl/clip_frac/grad_norm/total_loss/episode_return/mean_reward,
    and [U] episode_count, update_step, finite. env_params (default:
    default_env_params) live in the RunnerState, so jax.vmap(init)(keys[, params]) and
    jax.vmap(train_chunk) train several seeds / a population of env configs in one
    program. `schedule(env_params, update_step) -> env_params`, if given, sets the env
    params before every update from the number of updates done (a curriculum or an
    annealed bonus); the carry keeps the unscheduled params.
    """
    init, update = make_components(cfg, env, default_env_params)
    if schedule is not None:
        plain = update

        # the scheduled params are not kept in the carry
        def update(rs: RunnerState, hyper=None):
            out, metrics = plain(
                rs._replace(env_params=schedule(rs.env_params, rs.update_step)), hyper
            )
            return out._replace(env_params=rs.env_params), metrics

    def train_chunk(rs: RunnerState, hyper: Hyper | None = None):
        return jax.lax.scan(
            lambda c, _: update(c, hyper), rs, None, length=cfg.updates_per_chunk
        )

    return init, train_chunk


def make_train_fn(cfg: PPOConfig, env: Any, default_env_params: Any) -> Callable:
    """Return train(key, env_params=None) -> (RunnerState, metrics [num_chunks *
    updates_per_chunk, ...])."""
    init, train_chunk = make_train(cfg, env, default_env_params)

    def train(key: jax.Array, env_params: Any = None):
        rs = init(key, env_params)
        rs, metrics = jax.lax.scan(
            lambda c, _: train_chunk(c), rs, None, length=cfg.num_chunks
        )
        metrics = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), metrics)
        return rs, metrics

    return train
