"""Co-play: the kitchen seen by one learning agent (seat 0) beside a partner drawn from a pool.

``PoolKitchen`` has the engine's interface with ``num_agents = 1``. At every episode start
each environment samples a member of the pool (by ``PoolParams.probs``); the member's
partner acts in seat 1 inside ``step``, so no Python dispatch happens in a rollout:

* ``NetPartners``: members are trained policies (the trustee population, FCP's self-play
  checkpoints, MEP's population). All pool networks are evaluated on the partner's
  observation (dense matrix products, cheap for a handful of small nets) and the member's
  row is selected; the member acts greedily or by Boltzmann over its logits (Eq. 1).
* ``RulePartners``: members are rule-based policies dispatched by ``lax.switch``.

With a belief model (TrustPOMDP), the trust belief about the partner rides in the state:
each step pushes the partner's own features (position, held item) into its history and,
at the partner's put-down events, updates the smoothed Beta belief (Eq. 6); the six
signals (A, B, I values, then confidences) are appended to the learner's observation.
The belief restarts with the partner at every episode start. The reward is the team
reward only (B.3).

The game is pluggable (``Game``: its reset/step, sizes, the partner's feature row and
the event that triggers a belief update; the kitchen by default), and so is how long
a partner stays: with ``switch_episodes = k`` a member plays k episodes in a row, its
belief carried across them, and is redrawn (belief reset) after the k-th (the coin
game's D.3: k = 5; the kitchen's: k = 1, a new partner and belief every episode).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from . import env as kitchen
from .networks import NUM_SIGNALS


class Game(NamedTuple):
    """What a PoolKitchen plays: ``reset(key, params) -> (obs [2, D], state)``, ``step(key,
    state, actions [2], params) -> (obs, state, reward [2], done, info)``, the sizes, and
    from a step's info the partner's feature row (``features``) and whether the belief
    updates (``update``, bool []); ``extra`` names info entries passed on in the step's
    info."""

    reset: Callable
    step: Callable
    obs_dim: int
    num_actions: int
    features: Callable
    update: Callable
    extra: tuple[str, ...] = ()


KITCHEN = Game(kitchen.reset, kitchen.step, kitchen.OBS_DIM, kitchen.NUM_HL_ACTIONS,
               features=lambda info: info["partner_features"][1],
               update=lambda info: info["put_down"][1], extra=("events", "put_down"))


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


@struct.dataclass
class PoolState:
    env: Any  # the game's state (kitchen.EnvState by default)
    partner_obs: jax.Array  # float32 [OBS_DIM] the partner's current observation
    member: jax.Array  # int32 [] this episode's partner
    belief: Any  # the belief model's state (a dummy array without a belief)
    signals: jax.Array  # float32 [6]
    episodes: jax.Array  # int32 [] episodes finished with this member since its draw


class NetPartners:
    """Pool members that are trained networks (any registered flax module)."""

    def __init__(self, network):
        self.network = network

    def __call__(self, key, state: PoolState, params: PoolParams) -> jax.Array:
        logits_all, _ = jax.vmap(self.network.apply, in_axes=(0, None))(params.pool,
                                                                        state.partner_obs)
        m = state.member
        logits = logits_all[params.net_index[m]]
        noisy = jax.random.categorical(key, params.beta[m] * logits)
        return jnp.where(params.greedy[m], jnp.argmax(logits), noisy).astype(jnp.int32)


class RulePartners:
    """Pool members that are rule-based policies: ``table(index, key, env_state, env_params,
    agent) -> action`` dispatching over the members (see partners.policy_table)."""

    def __init__(self, table: Callable):
        self.table = table

    def __call__(self, key, state: PoolState, params: PoolParams) -> jax.Array:
        return jnp.asarray(self.table(params.net_index[state.member], key,
                                      state.env, params.env, 1), jnp.int32)


class Belief:
    """The belief hooks PoolKitchen calls: ``init() -> b``, ``step(model, b, feat6, put_down)
    -> (b, signals [6])`` and ``signals(b) -> [6]`` (see inference.belief_step)."""

    def __init__(self, init: Callable, step: Callable, signals: Callable):
        self.init, self.step, self.signals = init, step, signals


def no_belief_signals() -> jax.Array:
    return jnp.full((NUM_SIGNALS,), 0.5, jnp.float32)


class PoolKitchen:
    """One learner (seat 0) with pool partners (seat 1); engine interface, num_agents 1.

    ``game`` (default the kitchen) is what is played; a partner stays for
    ``switch_episodes`` episodes, the belief with it."""

    num_agents = 1

    def __init__(self, partners: Callable, belief: Belief | None = None,
                 num_actions: int | None = None, game: Game = KITCHEN,
                 switch_episodes: int = 1):
        if switch_episodes < 1:
            raise ValueError("switch_episodes must be at least 1")
        self.partners, self.belief, self.game = partners, belief, game
        self.switch_episodes = switch_episodes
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
        state = PoolState(env_state, obs[1], self._sample(k_m, params), b, sig, jnp.int32(0))
        return self._obs(obs, sig), state

    def step(self, key, state: PoolState, actions, params: PoolParams):
        k_p, k_env, k_m = jax.random.split(key, 3)
        a_partner = self.partners(k_p, state, params)
        joint = jnp.stack([actions[0].astype(jnp.int32), a_partner])
        obs, env_state, reward, done, info = self.game.step(k_env, state.env, joint,
                                                            params.env)
        played = state.episodes + done.astype(jnp.int32)
        switch = done & (played >= self.switch_episodes)  # k = 1: every episode end
        if self.belief is None:
            b, sig = state.belief, state.signals
        else:
            b, sig = self.belief.step(params.model, state.belief, self.game.features(info),
                                      self.game.update(info))
            b0, sig0 = self._fresh_belief()
            b = jax.tree.map(lambda x, y: jnp.where(switch, x, y), b0, b)
            sig = jnp.where(switch, sig0, sig)
        member = jnp.where(switch, self._sample(k_m, params), state.member)
        new = PoolState(env_state, obs[1], member, b, sig, jnp.where(switch, 0, played))
        out = {"truncated": info["truncated"], "terminated": info["terminated"],
               "member": state.member, "partner_action": a_partner, "signals": sig,
               "switch": switch, **{k: info[k] for k in self.game.extra}}
        return self._obs(obs, sig), new, reward[:1], done, out


def rollout(env: PoolKitchen, apply_fn: Callable, agent_params, params: PoolParams, key,
            members: jax.Array, greedy: bool = True, record: bool = False,
            steps: int | None = None):
    """Whole episodes of a fixed learner with fixed partners: one env per entry of `members`.

    Returns team return [N] per episode and, with `record`, per-step traces [N, T]: the
    learner's action, the signals [N, T, 6], the partner's put-down flags and whether
    the learner waited (kept its cell and caused no event but WAIT: STAY, or a
    high-level action with nothing to do, e.g. picking from an empty counter). `steps`
    (default: the kitchen's max_steps, which must then be concrete) is the episode length.
    """
    steps = int(params.env.max_steps) if steps is None else steps
    n = members.shape[0]
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n), params)
    state = state.replace(member=members.astype(jnp.int32))  # the observation is the same

    def body(carry, k):
        state, obs = carry
        k_act, k_env = jax.random.split(k)
        logits, _ = apply_fn(agent_params, obs[:, 0])
        act = jnp.where(greedy, jnp.argmax(logits, -1),
                        jax.random.categorical(k_act, logits)).astype(jnp.int32)
        obs, new, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, n), state, act[:, None], params)
        new = new.replace(member=state.member)  # the partner stays for the whole episode
        if record:
            from .constants import Event

            busy = (info["events"][:, 0] & ~(1 << int(Event.WAIT))) != 0
            idle = (new.env.pos[:, 0] == state.env.pos[:, 0]) & ~busy & ~done
            trace = (act, info["signals"], info["put_down"][:, 1], idle)
        else:
            trace = ()
        return (new, obs), (reward[:, 0], trace)

    _, (rew, trace) = jax.lax.scan(body, (state, obs), jax.random.split(k_run, steps))
    ret = rew.sum(0)
    if not record:
        return ret
    return (ret,) + tuple(jnp.moveaxis(x, 0, 1) for x in trace)
