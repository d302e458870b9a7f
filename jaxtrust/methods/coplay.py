"""The kitchen as a co-play game: ``PoolKitchen`` is the engine's ``PoolEnv`` (one
learner in seat 0, a pool partner in seat 1, rl/coplay.py) playing the kitchen, with
the kitchen's belief features and put-down trigger, its learner events for the
shaping bonus and its solo potential. ``LabelledKitchen`` and ``NoisyGateKitchen``
change what the learner's belief signals show (an evaluation ablation and a training
regulariser). ``rollout`` plays fixed learners and records the kitchen's per-step
trace (``kitchen_trace``) for the evaluation.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen.constants import NUM_EVENTS, Event, Item, Tile
from jaxtrust.rl import coplay
from jaxtrust.rl.coplay import Belief, Game, PoolEnv, PoolParams, PoolState, Shaping
from jaxtrust.rl.runner import Program


def solo_potential(state, params) -> jax.Array:
    """Kitchen potential of the learner (seat 0): minus its distance in moves to the
    nearest lettuce dispenser it can reach while its hands are empty, 0 while it holds
    anything. The long walk to the lettuce is the step a randomly acting learner almost
    never makes in resource_asymmetry (about once in six episodes)."""
    lettuce = (params.station_tiles == int(Tile.LETTUCE)) & params.reach[0]
    d = jnp.min(jnp.where(lettuce, params.dist[state.pos[0]], 10_000)).astype(
        jnp.float32
    )
    return jnp.where(state.held[0] == int(Item.NONE), -jnp.minimum(d, 1_000.0), 0.0)


KITCHEN = Game(
    kitchen.reset,
    kitchen.step,
    kitchen.OBS_DIM,
    kitchen.NUM_HL_ACTIONS,
    features=lambda info: info["partner_features"][1],
    update=lambda info: info["put_down"][1],
    extra=("events", "put_down"),
    learner_events=lambda info: kitchen.event_counts(info["events"][0]),
    potential=solo_potential,
    partner_credit=lambda info: info["r_self"][1],
)


class Learner(NamedTuple):
    """A co-play learner's stage: its Program, the co-play env and the env params it
    trains on (what the evaluation of the stage's summary plays again)."""

    program: Program
    env: Any
    params: PoolParams


class PoolKitchen(PoolEnv):
    """PoolEnv playing the kitchen (KITCHEN); the other arguments as PoolEnv's."""

    def __init__(self, partners: Callable, belief: Belief | None = None, **kw):
        super().__init__(partners, belief, game=KITCHEN, **kw)


class LabelledKitchen(PoolKitchen):
    """A PoolKitchen with a belief whose values are replaced by the partners' stated
    labels once the belief has evidence (an evaluation ablation that separates the
    inference model's errors from the learner's): ``labels`` float [M, 3] per member
    (A, B, I; NaN keeps the inferred value); a value is replaced only where its
    confidence signal is above 0, so until the partner's first put-down the learner
    sees the prior, as with the inferred belief. The confidences stay as inferred."""

    def __init__(self, partners: Callable, belief: Belief, labels, **kw):
        super().__init__(partners, belief, **kw)
        self.labels = np.asarray(labels, np.float32)

    def labelled(self, signals: jax.Array, member: jax.Array) -> jax.Array:
        """signals [6] of the belief about `member`, its values labelled where known."""
        lab = jnp.asarray(self.labels)[member]
        use = ~jnp.isnan(lab) & (signals[3:] > 0)
        return jnp.concatenate(
            [jnp.where(use, jnp.nan_to_num(lab), signals[:3]), signals[3:]]
        )

    def step(self, key, state: PoolState, actions, params: PoolParams):
        obs, new, own, done, out = super().step(key, state, actions, params)
        sig = self.labelled(new.signals, new.member)
        out["signals"] = sig
        n = self.game.obs_dim
        return obs.at[0, n:].set(sig), new.replace(signals=sig), own, done, out


class NoisyGateKitchen(PoolKitchen):
    """A PoolKitchen whose learner, at a share ``params.noise`` of its steps (drawn
    per step), sees random belief values (uniform in [0, 1] per dimension) in its
    observation in place of the inferred ones; the belief itself, its confidences and
    the partners are as in PoolKitchen. A training regulariser: each gate
    configuration of the gated network then meets every partner. The share is an
    input (a program's rows may each have their own); at share 0 every step is
    PoolKitchen's, bit for bit, since the noise draws from a key of its own."""

    def without_noise(self) -> PoolKitchen:
        """The same kitchen, its learner seeing the belief as it is (for evaluation)."""
        return PoolKitchen(
            self.partners,
            self.belief,
            num_actions=self.num_actions,
            switch_episodes=self.switch_episodes,
            keep_potential=self.keep_potential,
        )

    def step(self, key, state: PoolState, actions, params: PoolParams):
        obs, new, own, done, out = super().step(key, state, actions, params)
        # the kitchen and the partners draw from `key` exactly as without the noise
        k_use, k_val = jax.random.split(jax.random.fold_in(key, 0x6A7E))
        n = self.game.obs_dim
        use = jax.random.uniform(k_use) < params.noise
        vals = jnp.where(use, jax.random.uniform(k_val, (3,)), obs[0, n : n + 3])
        return obs.at[0, n : n + 3].set(vals), new, own, done, out


def make_shaping(
    events=(),
    bonus: float = 0.0,
    potential: float = 0.0,
    gamma: float = 1.0,
    partner: float = 0.0,
) -> Shaping:
    """coplay.make_shaping over the kitchen's events (`events`: Event ids)."""
    return coplay.make_shaping(NUM_EVENTS, events, bonus, potential, gamma, partner)


def kitchen_trace(state, new, act, reward, done, info, states: bool = False) -> tuple:
    """rollout's per-step record in the kitchen: the learner's action, the signals [6],
    the partner's put-down flag and whether the learner waited (kept its cell and caused
    no event but WAIT: STAY, or a high-level action with nothing to do, e.g. picking
    from an empty counter); with `states`, the game state before the step."""
    busy = (info["events"][:, 0] & ~(1 << int(Event.WAIT))) != 0
    idle = (new.env.pos[:, 0] == state.env.pos[:, 0]) & ~busy & ~done
    out = (act, info["signals"], info["put_down"][:, 1], idle)
    return out + (state.env,) if states else out


def rollout(
    env: PoolEnv,
    apply_fn: Callable,
    agent_params,
    params: PoolParams,
    key,
    members: jax.Array,
    greedy: bool = True,
    record: bool = False,
    steps: int | None = None,
    states: bool = False,
):
    """coplay.rollout in the kitchen: the learner's summed reward [N] and, with
    `record`, the kitchen's per-step traces [N, T] (``kitchen_trace``: action, signals
    [N, T, 6], partner put-downs, waits, and with `states` the game state before each
    step, a pytree [N, T, ...], for rendering)."""
    trace = functools.partial(kitchen_trace, states=states) if record else None
    out = coplay.rollout(
        env, apply_fn, agent_params, params, key, members, greedy, steps, trace
    )
    return (out[0], *out[1]) if record else out
