"""Trustee rewards from the kitchen's events: Eq. 2 (benevolence), Eq. 3 (integrity)
and Table 1 shaping, as an environment wrapper that the PPO engine trains on.

For agent i with events e_i (0/1 per Event) and the step's credits r_self, r_other,
r_shared (see env.step):
    R_i = alpha_i r_self + beta_i r_other + (1 - alpha_i - beta_i) r_shared     (Eq. 2)
        + delta_i * violation_i                                                (Eq. 3)
        + sum_e shaping_i[e] * e_i[e] * (first time in the episode if once_i[e])
Everything is data in RewardParams, so a population of profiles is one stacked
RewardParams and trains in one vmapped program.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen.constants import NUM_EVENTS


@struct.dataclass
class RewardParams:
    """Per-agent reward weights; agent axis first (0: trustor role, 1: trustee role)."""

    alpha: jax.Array  # float32 [2] weight of own credit
    beta: jax.Array  # float32 [2] weight of the partner's credit
    delta: jax.Array  # float32 [2] reward per norm violation (Eq. 3)
    shaping: jax.Array  # float32 [2, E] bonus per own event
    once: jax.Array  # bool [2, E] the bonus counts only the first time in an episode


@struct.dataclass
class ShapedParams:
    """Kitchen parameters plus the reward weights of one trustee-partner pair."""

    env: kitchen.EnvParams
    reward: RewardParams


@struct.dataclass
class ShapedState:
    env: kitchen.EnvState
    seen: jax.Array  # bool [2, E] events already rewarded as 'first time only'


def team_reward_params() -> RewardParams:
    """Weights under which both agents get exactly the team reward."""
    z = jnp.zeros(2, jnp.float32)
    return RewardParams(
        alpha=jnp.ones(2),
        beta=jnp.ones(2),
        delta=z,
        shaping=jnp.zeros((2, NUM_EVENTS)),
        once=jnp.zeros((2, NUM_EVENTS), bool),
    )


def shaped_reward(info: dict, seen: jax.Array, rp: RewardParams):
    """Per-agent reward [2] of one step and the updated first-time flags."""
    counts = kitchen.event_counts(info["events"])  # [2, E]
    shared = info["r_shared"]
    base = (
        rp.alpha * info["r_self"]
        + rp.beta * info["r_other"]
        + (1.0 - rp.alpha - rp.beta) * shared
    )
    integrity = rp.delta * info["violation"].astype(jnp.float32)
    fresh = jnp.where(rp.once, counts * (~seen), counts)
    shaping = (fresh * rp.shaping).sum(-1)
    return base + integrity + shaping, seen | (counts > 0)


class ShapedKitchen:
    """The kitchen whose reward [2] is each agent's trustee reward (engine
    interface)."""

    num_agents = 2
    obs_dim = kitchen.OBS_DIM

    def __init__(self, num_actions: int = kitchen.NUM_HL_ACTIONS):
        self.num_actions = num_actions

    @staticmethod
    def reset(key, params: ShapedParams):
        obs, state = kitchen.reset(key, params.env)
        return obs, ShapedState(state, jnp.zeros((2, NUM_EVENTS), bool))

    @staticmethod
    def step(key, state: ShapedState, actions, params: ShapedParams):
        obs, env_state, team, done, info = kitchen.step(
            key, state.env, actions, params.env
        )
        reward, seen = shaped_reward(info, state.seen, params.reward)
        seen = jnp.where(done, False, seen)
        info = dict(info, team_reward=team[0])
        return obs, ShapedState(env_state, seen), reward, done, info
