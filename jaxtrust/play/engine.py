"""The play server's games: a human in the partner seat (agent 1, start 'H') beside one
method's trained learner in the trustor seat (agent 0).

A ``Pool`` is one method's fixed set of live games (slots). Its step is one compiled
call over all slots (``jax.vmap``): the learner's greedy action, the human's action
(``human_action``), the kitchen's step and, for TrustPOMDP, the online belief update;
only the slots in the call's mask move, the others keep their state. The co-play
environment is the evaluation's (``evaluation.rule_env``: the run's kitchen and, for a
belief method, its belief hooks and model) with ``HumanPartner`` in seat 1, so the
learner sees what it saw in training, belief signals included. Everything is compiled
in ``Pool.__init__`` (``jit(...).lower(...).compile()``): a call with other shapes is an
error, never a compile.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.eval.evaluation import load_agents, rule_env, uses_belief
from jaxtrust.kitchen.constants import Action
from jaxtrust.kitchen.tables import CELL_BITS
from jaxtrust.methods.coplay import PoolKitchen
from jaxtrust.rl.coplay import PoolState

# what a player may send: the kitchen's primitive moves and STAY (wait)
KEYS = {
    "up": Action.UP,
    "down": Action.DOWN,
    "left": Action.LEFT,
    "right": Action.RIGHT,
    "stay": Action.STAY,
}
STILL = "still"  # the introduction's teammate, which never moves (C.8)


class HumanPartner:
    """Seat 1 played by a person: the pool params' ``pool`` entry is the human's
    action of the step (the engine puts it there per slot)."""

    def __call__(self, key, state: PoolState, params) -> jax.Array:
        return jnp.asarray(params.pool, jnp.int32)


def human_action(env_state, env_params, action):
    """(kitchen action, state) of the human's key: an arrow towards a station turns
    agent 1 to face it and interacts (INTERACT), since the page has arrows only; any
    other key is the kitchen's primitive move or STAY as it is."""
    d = jnp.clip(action - Action.UP, 0, 3)
    is_move = (action >= Action.UP) & (action <= Action.RIGHT)
    # env.make_params packs the station in front of each (cell, direction) above the
    # move's target cell
    front = (env_params.moves[env_state.pos[1] * 4 + d] >> CELL_BITS) - 1
    hit = is_move & (front >= 0)
    facing = env_state.facing.at[1].set(jnp.where(hit, d, env_state.facing[1]))
    return (
        jnp.where(hit, Action.INTERACT, action).astype(jnp.int32),
        env_state.replace(facing=facing),
    )


class StepOut(NamedTuple):
    """One pool step, per slot [slots]: the learner's and the human's kitchen actions,
    their event bitmasks [slots, 2], the team reward, the belief signals [slots, 6]
    after the step (A, B, I values then confidences; 0.5 without a belief) and the
    Beta parameters alpha, beta [slots, 3] behind them (1 without a belief)."""

    action_agent: jax.Array
    action_human: jax.Array
    events: jax.Array
    reward: jax.Array
    signals: jax.Array
    alpha: jax.Array
    beta: jax.Array


def make_step(env, apply_fn, policy: str):
    """step(agent, params, state, obs, mask, keys, key, count) over the pool's slots:
    `keys` the humans' actions [slots], `mask` bool [slots] the slots that move, the
    kitchen's key the pool's key folded with the call's count."""

    def one(agent, params, state, obs, key, k):
        if policy == STILL:
            act = jnp.int32(Action.STAY)
        else:
            act = jnp.argmax(apply_fn(agent, obs[0])[0]).astype(jnp.int32)
        human, env_state = human_action(state.env, params.env, k)
        obs2, new, _, _, info = env.step(
            key, state.replace(env=env_state), act[None], params.replace(pool=human)
        )
        # a belief method's state carries the Beta belief, the others a dummy array
        ab = (
            (new.belief.alpha, new.belief.beta)
            if env.belief is not None
            else (jnp.ones(3), jnp.ones(3))
        )
        out = StepOut(
            act, human, info["events"], info["team_reward"], info["signals"], *ab
        )
        return new, obs2, out

    def step(agent, params, state, obs, mask, keys, key, count):
        n = mask.shape[0]
        k_step = jax.random.split(jax.random.fold_in(key, count), n)
        new, obs2, out = jax.vmap(one, in_axes=(None, None, 0, 0, 0, 0))(
            agent, params, state, obs, k_step, keys
        )
        keep = lambda a, b: jnp.where(  # noqa: E731
            mask.reshape((n,) + (1,) * (a.ndim - 1)), a, b
        )
        return jax.tree.map(keep, new, state), keep(obs2, obs), out

    return step


def make_reset(env):
    """reset(params, state, obs, mask): the masked slots start a fresh game."""

    def reset(params, state, obs, mask):
        n = mask.shape[0]
        obs0, fresh = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(jax.random.key(0), n), params
        )
        fresh = fresh.replace(member=jnp.zeros(n, jnp.int32))
        keep = lambda a, b: jnp.where(  # noqa: E731
            mask.reshape((n,) + (1,) * (a.ndim - 1)), a, b
        )
        return jax.tree.map(keep, fresh, state), keep(obs0, obs)

    return reset


class Pool:
    """The live games of one method (or the still teammate) in `slots` slots."""

    def __init__(self, cfg, run_dir: Path, method: str, slots: int, seed: int = 0):
        # the still teammate needs a run's kitchen only: a method without a belief
        source = "pomdp" if method == STILL else method
        base, params = rule_env(cfg, run_dir, source, None, 1)
        self.env = PoolKitchen(HumanPartner(), base.belief)
        self.method, self.slots = method, slots
        self.belief = method != STILL and uses_belief(method)
        if method == STILL:
            self.agent, apply_fn = jnp.zeros(()), None
        else:
            net, agents = load_agents(cfg, run_dir, method)
            # the run's first seed plays (one trained partner per method, as in 6.1)
            self.agent = jax.tree.map(lambda x: jnp.asarray(x[0, 0]), agents)
            apply_fn = net.apply
        self.params = params.replace(pool=jnp.zeros((), jnp.int32))
        mask = jnp.ones(slots, bool)
        obs, state = jax.vmap(self.env.reset, in_axes=(0, None))(
            jax.random.split(jax.random.key(0), slots), self.params
        )
        self.state, self.obs = state, obs
        self._key = jax.random.key(seed)
        self._calls = 0
        self._reset = (
            jax.jit(make_reset(self.env)).lower(self.params, state, obs, mask).compile()
        )
        self._step = (
            jax.jit(make_step(self.env, apply_fn, STILL if method == STILL else ""))
            .lower(
                self.agent,
                self.params,
                state,
                obs,
                mask,
                jnp.zeros(slots, jnp.int32),
                self._key,
                np.int32(0),
            )
            .compile()
        )

    def _mask(self, slots) -> jax.Array:
        m = np.zeros(self.slots, bool)
        m[list(slots)] = True
        return m  # host arrays go to the compiled call as they are (no jnp op)

    def reset(self, slot: int):
        """A fresh game in `slot` (the start of a round)."""
        self.state, self.obs = self._reset(
            self.params, self.state, self.obs, self._mask([slot])
        )

    def step(self, actions: dict[int, int]) -> dict[int, dict]:
        """One step of the slots in `actions` ({slot: the human's Action}); the
        others keep their state. Returns {slot: the step's record (host values)}."""
        keys = np.zeros(self.slots, np.int32)
        for s, a in actions.items():
            keys[s] = int(a)
        self._calls += 1
        self.state, self.obs, out = self._step(
            self.agent,
            self.params,
            self.state,
            self.obs,
            self._mask(actions),
            keys,
            self._key,
            np.int32(self._calls),
        )
        out = jax.device_get(out)
        return {
            s: {
                "action_agent": int(out.action_agent[s]),
                "action_human": int(out.action_human[s]),
                "events": (int(out.events[s, 0]), int(out.events[s, 1])),
                "reward": float(out.reward[s]),
                "belief": tuple(float(x) for x in out.signals[s, :3])
                if self.belief
                else None,
                # the belief's confidences and Beta parameters (the demo panel)
                "confidence": out.signals[s, 3:].tolist() if self.belief else None,
                "beta": (out.alpha[s].tolist(), out.beta[s].tolist())
                if self.belief
                else None,
            }
            for s in actions
        }

    def frame(self, slot: int) -> dict:
        """What the page draws of `slot`: both agents' cells, facings and held items,
        each station's item and chop progress (host lists)."""
        # the whole pool to the host and the slot's row there (an eager slice on the
        # device would compile a program)
        st = jax.device_get(self.state.env)
        fields = ("pos", "facing", "held", "st_item", "st_progress")
        return {f: np.asarray(getattr(st, f))[slot].tolist() for f in fields}
