"""Toy "press the cued button" game implementing the jaxtrust env interface (auto-reset,
time limit).

Each step all A agents see the same cue c in {0..K-1} (one-hot) plus t / max_steps.
Agent i gets ``scale * (0.5 * [a_i == c] + 0.5 * [all agents pressed c])`` (A=1:
``scale * [a_0 == c]``). A uniform-random policy earns per step
``scale * (0.5 / K + 0.5 / K**A)``; the optimum is ``scale``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ToyParams:
    """Env params: reward scale per agent [A] (vmappable for population tests)."""

    reward_scale: jax.Array


@struct.dataclass
class ToyState:
    """Env state: cue int32 [], t int32 []."""

    cue: jax.Array
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class ToyEnv:
    """Cued-button game with num_agents agents, num_cues buttons and a max_steps time
    limit."""

    num_agents: int = 2
    num_cues: int = 3
    max_steps: int = 8

    @property
    def obs_dim(self) -> int:
        return self.num_cues + 1

    @property
    def num_actions(self) -> int:
        return self.num_cues

    def default_params(self, scale: float = 1.0) -> ToyParams:
        return ToyParams(reward_scale=jnp.full((self.num_agents,), scale, jnp.float32))

    def random_step_reward(self) -> float:
        """Expected per-step reward (scale 1) of the uniform-random policy."""
        k, a = self.num_cues, self.num_agents
        return 1.0 / k if a == 1 else 0.5 / k + 0.5 / k**a

    def _obs(self, s: ToyState) -> jax.Array:
        o = jnp.concatenate(
            [jax.nn.one_hot(s.cue, self.num_cues), (s.t / self.max_steps)[None]]
        )
        return jnp.broadcast_to(o, (self.num_agents, self.obs_dim)).astype(jnp.float32)

    def reset(self, key: jax.Array, params: ToyParams):
        s = ToyState(
            cue=jax.random.randint(key, (), 0, self.num_cues),
            t=jnp.zeros((), jnp.int32),
        )
        return self._obs(s), s

    def step(
        self, key: jax.Array, state: ToyState, actions: jax.Array, params: ToyParams
    ):
        hit = actions == state.cue
        if self.num_agents == 1:
            r = hit.astype(jnp.float32)
        else:
            r = 0.5 * hit.astype(jnp.float32) + 0.5 * jnp.all(hit).astype(jnp.float32)
        reward = params.reward_scale * r
        k_next, k_reset = jax.random.split(key)
        nxt = ToyState(
            cue=jax.random.randint(k_next, (), 0, self.num_cues), t=state.t + 1
        )
        done = nxt.t >= self.max_steps
        final_obs = self._obs(nxt)
        reset_obs, reset_state = self.reset(k_reset, params)
        new_state = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset_state, nxt)
        obs = jnp.where(done, reset_obs, final_obs)
        info = {"truncated": done, "final_obs": final_obs}
        return obs, new_state, reward, done, info
