"""Co-play over any game: one learning agent (seat 0) beside a partner drawn from a
pool.

``PoolEnv`` has the engine's interface with ``num_agents = 1``. At every episode start
each environment samples a member of the pool (by ``PoolParams.probs``); the member's
partner acts in seat 1 inside ``step``, so no Python dispatch happens in a rollout:

* ``NetPartners``: members are trained policies (the trustee population, FCP's self-play
  checkpoints, MEP's population). Each env's partner network runs on that env's
  partner observation only (grouped by network under vmap); the member acts greedily
  or by Boltzmann over its logits (Eq. 1).
* ``RulePartners``: members are rule-based policies dispatched by ``lax.switch``.

With a belief model (TrustPOMDP), the trust belief about the partner rides in the state:
each step pushes the partner's own features (position, held item) into its history and,
at the partner's put-down events, updates the smoothed Beta belief (Eq. 6); the six
signals (A, B, I values, then confidences) are appended to the learner's observation.
The belief restarts with the partner at every episode start. The reward is the team
reward (B.3), plus, where ``PoolParams.shaping`` is set (``Shaping``), a learner-only
exploration aid: a first-time-per-episode bonus on the learner's own events and a
potential-based term ``gamma * Phi(s') - Phi(s)`` (Ng et al. 1999) from the game's
``potential``, both times ``Shaping.scale``, which the stages anneal to zero early in
training through ``ppo.make_train``'s schedule (``shaping_schedule``). Evaluation never
sets it.

The game is pluggable (``Game``: its reset/step, sizes, the partner's feature row and
the event that triggers a belief update; the kitchen's is methods/coplay.py's
``KITCHEN``, the coin game's coins/coplay.py's), and so is how long a partner stays:
with ``switch_episodes = k`` a member plays k episodes in a row, its belief carried
across them, and is redrawn (belief reset) after the k-th (the coin game's D.3: k = 5;
the kitchen's: k = 1, a new partner and belief every episode).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from jax.custom_batching import custom_vmap

from jaxtrust.rl.grouped import grouped_apply
from jaxtrust.rl.networks import NUM_SIGNALS


class Game(NamedTuple):
    """What a PoolKitchen plays: ``reset(key, params) -> (obs [2, D], state)``,
    ``step(key, state, actions [2], params) -> (obs, state, reward [2], done, info)``,
    the sizes, and from a step's info the partner's feature row (``features``) and
    whether the belief updates (``update``, bool []); ``extra`` names info entries
    passed on in the step's info."""

    reset: Callable
    step: Callable
    obs_dim: int
    num_actions: int
    features: Callable
    update: Callable
    extra: tuple[str, ...] = ()
    # the learner's events of a step as 0/1 float32 [E] (Shaping.bonus); None: no events
    learner_events: Callable | None = None
    # potential(game_state, game_params) -> float32 [] of the learner
    # (Shaping.potential)
    potential: Callable | None = None
    # the part of a step's team reward caused by the partner, float32 []
    # (Shaping.partner)
    partner_credit: Callable | None = None


@struct.dataclass
class PoolParams:
    """Game parameters and the partner pool of one co-play environment."""

    env: Any  # the game's params (kitchen.EnvParams by default)
    pool: Any  # partner network params stacked [P, ...] (NetPartners) or a dummy array
    net_index: jax.Array  # int32 [M]: the pool network (or rule) each member uses
    greedy: jax.Array  # bool [M]: argmax partner (high ability) or Boltzmann
    beta: jax.Array  # float32 [M]: Boltzmann rationality of non-greedy members
    probs: jax.Array  # float32 [M]: sampling distribution over members at episode start
    model: Any  # belief model params (a dummy array without a belief)
    # Shaping: the learner's exploration aid; None: team reward only
    shaping: Any = None
    # float32 []: the share of steps at which the learner's belief values are noise
    # (methods.coplay.NoisyGateKitchen); None elsewhere
    noise: Any = None


# the PoolParams fields that a program's rows may each set for themselves (a sweep's
# settings as inputs of one program: the learner shaping and the gate noise); the
# others (the game, the pool, the belief model) are shared by all rows
ROW_FIELDS = ("shaping", "noise")


def row_axes(params: PoolParams, rows, shared) -> PoolParams:
    """A PoolParams-shaped prefix tree for `params` (vmap axes, shardings): `rows` for
    the ROW_FIELDS that are set, `shared` for the other fields, None where unset."""
    return params.replace(
        **{
            f.name: None
            if getattr(params, f.name) is None
            else (rows if f.name in ROW_FIELDS else shared)
            for f in dataclasses.fields(params)
        }
    )


@struct.dataclass
class Shaping:
    """Learner-only reward terms added to the team reward during early training."""

    bonus: jax.Array  # float32 [E] first-time-per-episode bonus per learner event
    potential: jax.Array  # float32 [] weight of gamma * Phi(s') - Phi(s)
    gamma: jax.Array  # float32 [] the learner's discount (policy-invariant shaping)
    partner: jax.Array  # float32 [] share of the partner-caused team reward taken out
    scale: jax.Array  # float32 [] multiplies all three (annealed by shaping_schedule)


@struct.dataclass
class PoolState:
    env: Any  # the game's state (kitchen.EnvState by default)
    partner_obs: jax.Array  # float32 [OBS_DIM] the partner's current observation
    member: jax.Array  # int32 [] this episode's partner
    belief: Any  # the belief model's state (a dummy array without a belief)
    signals: jax.Array  # float32 [6]
    episodes: jax.Array  # int32 [] episodes finished with this member since its draw
    # float32 [E] learner events already given their bonus this episode
    seen: Any = None


class NetPartners:
    """Pool members that are trained networks (any registered flax module).

    Each env's partner network runs on that env's partner observation only: under
    ``jax.vmap`` over envs (a custom vmap rule) the envs are grouped by their pool
    network into tiles (grouped.grouped_apply), one batched forward pass per tile,
    instead of every pool network on every env. ``grouped=False`` keeps the plain
    vmap of one env's rule, which evaluates all pool networks and selects the
    member's row (the reference the grouping is tested and measured against).
    """

    def __init__(self, network, grouped: bool = True):
        self.network, self.grouped = network, grouped
        self._logits = _member_logits_fn(network) if grouped else None

    def logits(self, pool, net: jax.Array, obs: jax.Array) -> jax.Array:
        """The logits [n] of pool network `net` (of the stacked `pool`) at obs [D]."""
        if self.grouped:
            return self._logits(pool, net, obs)
        logits_all, _ = jax.vmap(self.network.apply, in_axes=(0, None))(pool, obs)
        return logits_all[net]

    def __call__(self, key, state: PoolState, params: PoolParams) -> jax.Array:
        m = state.member
        logits = self.logits(params.pool, params.net_index[m], state.partner_obs)
        noisy = jax.random.categorical(key, params.beta[m] * logits)
        return jnp.where(params.greedy[m], jnp.argmax(logits), noisy).astype(jnp.int32)


@functools.lru_cache(maxsize=32)
def _member_logits_fn(network):
    """logits(pool, net, obs) of one env, grouped by network under vmap over envs."""

    def one(pool, net, obs):
        return network.apply(jax.tree.map(lambda x: x[net], pool), obs)[0]

    @custom_vmap
    def logits(pool, net, obs):
        return one(pool, net, obs)

    @logits.def_vmap
    def _rule(axis_size, in_batched, pool, net, obs):
        pool_b, net_b, obs_b = in_batched
        if any(jax.tree.leaves(pool_b)):  # a pool per env: the generic vmap
            axes = (
                jax.tree.map(lambda b: 0 if b else None, pool_b),
                0 if net_b else None,
                0 if obs_b else None,
            )
            return jax.vmap(one, in_axes=axes)(pool, net, obs), True

        def full(x, batched):
            return x if batched else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))

        out = grouped_apply(
            lambda p, rows: network.apply(p, rows)[0],
            pool,
            full(net, net_b),
            full(obs, obs_b),
        )
        return out, True

    return logits


class RulePartners:
    """Pool members that are rule-based policies: ``table(index, key, env_state,
    env_params, agent) -> action`` dispatching over the members (see
    partners.policy_table)."""

    def __init__(self, table: Callable):
        self.table = table

    def __call__(self, key, state: PoolState, params: PoolParams) -> jax.Array:
        return jnp.asarray(
            self.table(params.net_index[state.member], key, state.env, params.env, 1),
            jnp.int32,
        )


class Belief:
    """The belief hooks PoolKitchen calls: ``init() -> b``, ``step(model, b, feat6,
    put_down) -> (b, signals [6])`` and ``signals(b) -> [6]`` (see
    inference.belief_step)."""

    def __init__(self, init: Callable, step: Callable, signals: Callable):
        self.init, self.step, self.signals = init, step, signals


def no_belief_signals() -> jax.Array:
    return jnp.full((NUM_SIGNALS,), 0.5, jnp.float32)


class PoolEnv:
    """One learner (seat 0) with pool partners (seat 1); engine interface, num_agents 1.

    ``game`` is what is played; a partner stays for ``switch_episodes`` episodes, the
    belief with it."""

    num_agents = 1

    def __init__(
        self,
        partners: Callable,
        belief: Belief | None = None,
        *,
        game: Game,
        num_actions: int | None = None,
        switch_episodes: int = 1,
        keep_potential: bool = False,
    ):
        if switch_episodes < 1:
            raise ValueError("switch_episodes must be at least 1")
        self.partners, self.belief, self.game = partners, belief, game
        self.switch_episodes = switch_episodes
        # Shaping's potential term at full weight whatever Shaping.scale says
        self.keep_potential = keep_potential
        self.num_actions = game.num_actions if num_actions is None else num_actions
        self.obs_dim = game.obs_dim + (NUM_SIGNALS if belief is not None else 0)

    def _obs(self, obs, signals):
        own = obs[0]
        if self.belief is not None:
            own = jnp.concatenate([own, signals])
        return own[None]

    def _fresh_belief(self):
        if self.belief is None:
            return jnp.zeros(()), no_belief_signals()
        b = self.belief.init()
        return b, self.belief.signals(b)

    @staticmethod
    def _sample(key, params: PoolParams):
        return jax.random.categorical(key, jnp.log(params.probs)).astype(jnp.int32)

    def reset(self, key, params: PoolParams):
        k_m, k_env = jax.random.split(key)
        obs, env_state = self.game.reset(k_env, params.env)
        b, sig = self._fresh_belief()
        seen = None if params.shaping is None else jnp.zeros_like(params.shaping.bonus)
        state = PoolState(
            env_state, obs[1], self._sample(k_m, params), b, sig, jnp.int32(0), seen
        )
        return self._obs(obs, sig), state

    def step(self, key, state: PoolState, actions, params: PoolParams):
        k_p, k_env, k_m = jax.random.split(key, 3)
        a_partner = self.partners(k_p, state, params)
        joint = jnp.stack([actions[0].astype(jnp.int32), a_partner])
        obs, env_state, reward, done, info = self.game.step(
            k_env, state.env, joint, params.env
        )
        played = state.episodes + done.astype(jnp.int32)
        switch = done & (played >= self.switch_episodes)  # k = 1: every episode end
        if self.belief is None:
            b, sig = state.belief, state.signals
        else:
            b, sig = self.belief.step(
                params.model,
                state.belief,
                self.game.features(info),
                self.game.update(info),
            )
            b0, sig0 = self._fresh_belief()
            b = jax.tree.map(lambda x, y: jnp.where(switch, x, y), b0, b)
            sig = jnp.where(switch, sig0, sig)
        member = jnp.where(switch, self._sample(k_m, params), state.member)
        own = reward[:1]
        seen = state.seen
        sh = params.shaping
        if sh is not None:
            ev = self.game.learner_events(info)
            extra = jnp.sum(sh.bonus * ev * (1.0 - seen))
            kept = 0.0  # the potential term when keep_potential (not scaled)
            if self.game.potential is not None:  # Phi = 0 after the episode's last step
                phi0 = self.game.potential(state.env, params.env)
                phi1 = jnp.where(done, 0.0, self.game.potential(env_state, params.env))
                term = sh.potential * (sh.gamma * phi1 - phi0)
                if self.keep_potential:
                    kept = term
                else:
                    extra = extra + term
            if self.game.partner_credit is not None:
                extra = extra - sh.partner * self.game.partner_credit(info)
            own = own + sh.scale * extra + kept
            seen = jnp.where(done, 0.0, jnp.maximum(seen, ev))
        new = PoolState(
            env_state, obs[1], member, b, sig, jnp.where(switch, 0, played), seen
        )
        out = {
            "truncated": info["truncated"],
            "terminated": info["terminated"],
            "member": state.member,
            "partner_action": a_partner,
            "signals": sig,
            "switch": switch,
            "team_reward": reward[0],
            **{k: info[k] for k in self.game.extra},
        }
        return self._obs(obs, sig), new, own, done, out


def shaping_schedule(fraction: float, num_updates: int) -> Callable:
    """``ppo.make_train`` schedule: Shaping.scale falls linearly from 1 to 0 over the
    first ``fraction`` of the updates and stays 0 after (Carroll et al. 2019's shaping
    horizon)."""
    horizon = max(1.0, fraction * num_updates)

    def schedule(params: PoolParams, update_step):
        scale = jnp.clip(1.0 - update_step.astype(jnp.float32) / horizon, 0.0, 1.0)
        return params.replace(shaping=params.shaping.replace(scale=scale))

    return schedule


def make_shaping(
    num_events: int,
    events=(),
    bonus: float = 0.0,
    potential: float = 0.0,
    gamma: float = 1.0,
    partner: float = 0.0,
) -> Shaping:
    """Shaping at full scale: `bonus` for each of `events` (ids of the game's
    `num_events` events), the potential term with weight `potential`, and `partner` (in
    [0, 1]) of the reward of the partner's own events taken out of the learner's
    reward."""
    w = jnp.zeros((num_events,), jnp.float32)
    if events:
        w = w.at[jnp.asarray([int(e) for e in events])].set(bonus)
    return Shaping(
        bonus=w,
        potential=jnp.float32(potential),
        gamma=jnp.float32(gamma),
        partner=jnp.float32(partner),
        scale=jnp.float32(1.0),
    )


def rollout(
    env: PoolEnv,
    apply_fn: Callable,
    agent_params,
    params: PoolParams,
    key,
    members: jax.Array,
    greedy: bool = True,
    steps: int | None = None,
    trace: Callable | None = None,
):
    """Episodes of a fixed learner with fixed partners: one env per entry of `members`,
    `steps` steps (default: the game's max_steps, which must then be concrete; an env
    that finishes an episode resets and goes on with the same partner).

    Returns the learner's summed reward [N]; with a `trace` function ``(state,
    new_state, action, reward, done, info) -> pytree`` of [N, ...] leaves, (return,
    that pytree [N, T, ...]).
    """
    steps = int(params.env.max_steps) if steps is None else steps
    n = members.shape[0]
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(k_reset, n), params
    )
    # the observation is the same
    state = state.replace(member=members.astype(jnp.int32))

    def body(carry, k):
        state, obs = carry
        k_act, k_env = jax.random.split(k)
        logits, _ = apply_fn(agent_params, obs[:, 0])
        act = jnp.where(
            greedy, jnp.argmax(logits, -1), jax.random.categorical(k_act, logits)
        ).astype(jnp.int32)
        obs, new, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, n), state, act[:, None], params
        )
        # the partner stays for the whole rollout
        new = new.replace(member=state.member)
        out = () if trace is None else trace(state, new, act, reward, done, info)
        return (new, obs), (reward[:, 0], out)

    _, (rew, out) = jax.lax.scan(body, (state, obs), jax.random.split(k_run, steps))
    ret = rew.sum(0)
    if trace is None:
        return ret
    return ret, jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1), out)
