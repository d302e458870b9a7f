"""The two-agent lettuce-salad kitchen as pure functions: reset and step.

State and parameters are immutable pytrees of fixed-shape arrays; ``step`` resets
automatically when an episode ends and reports the time limit as ``truncated``.

The step is written once, for arrays with a trailing env axis B (an agent's position
is [2, B], a station array [S, B]): XLA:CPU vectorises a loop along its innermost
axis only, and with the env axis first, where ``jax.vmap`` puts it, that would be
the 2 agents or the S stations. ``step`` is therefore a ``custom_vmap``: one env runs
the core with B = 1; under ``jax.vmap`` the env axis moves last, the core runs once
for all envs, and the results move back. Tables are packed so that each question is
one lookup. docs/PERFORMANCE.md has the measurements.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.custom_batching import custom_vmap

from jaxtrust.kitchen import dynamics, routing, tables
from jaxtrust.kitchen.constants import (
    DIRS,
    NUM_EVENTS,
    NUM_HL_ACTIONS,
    STEP_COST,
    Action,
    Event,
    team_event_weights,
)
from jaxtrust.kitchen.dynamics import computed_once
from jaxtrust.kitchen.layout import Layout, load
from jaxtrust.kitchen.observations import (
    OBS_DIM,
    nearest_rel,
    observe,  # noqa: F401  (re-exported: env.observe)
    observe_soa,
    partner_features,  # noqa: F401  (re-exported: env.partner_features)
    partner_features_soa,
    static_features,
    unseen_quality,
)

_BIT = (1 << np.arange(NUM_EVENTS)).astype(np.int32)  # bit of each event


@struct.dataclass
class EnvParams:
    """A compiled layout and the episode settings (arrays; vmappable over configs)."""

    station_tiles: jax.Array  # int32 [S]
    station_rc: jax.Array  # int32 [S, 2]
    reach: jax.Array  # bool [2, S]
    shared: jax.Array  # bool [S]
    slots: jax.Array  # int32 [MAX_SLOTS], -1 pad
    cell_rc: jax.Array  # int32 [N, 2]
    cell_station: jax.Array  # int32 [N] station index of a cell, -1 if none
    front: jax.Array  # int32 [N, 4] cell in each direction (clipped to the grid)
    nbr: jax.Array  # int32 [N, 4] where a move goes (self if blocked)
    dist: jax.Array  # int32 [N, S] moves to stand next to a station
    step1: jax.Array  # int32 [N, S] next cell on a shortest path
    step2: jax.Array  # int32 [N, S] an alternative next cell
    cell_static: jax.Array  # float32 [N, STATIC_DIM] position-only observation part
    starts: jax.Array  # int32 [2]
    event_reward: jax.Array  # float32 [E] team reward per event (B.1)
    step_cost: jax.Array  # float32 [] team reward per step
    reset_period: jax.Array  # int32 []
    max_steps: jax.Array  # int32 []
    chop_steps: jax.Array  # int32 []
    # bool []: hidden quality, the trustor reads no bad attribute of an item it does
    # not hold (observations.py; kitchen.hidden_quality)
    hide_quality: jax.Array
    # derived from the fields above by make_params, packed for the step (see bfs,
    # dynamics)
    target_mask: jax.Array  # int32 [S, 2 * HL actions * items] item bits of the targets
    dkey: jax.Array  # int32 [S, N] dist << STATION_BITS | s (>= NO_TARGET: unreachable)
    # int32 [N * S] step1 | step2 << CELL_BITS | facing << 2 * CELL_BITS
    route: jax.Array
    avoid: jax.Array  # int32 [N * N * S] next cell around a partner on a cell
    moves: jax.Array  # int32 [N * 4] nbr | (station in front + 1) << CELL_BITS


@struct.dataclass
class EnvState:
    """The kitchen at one step; agent 0 is the trustor, agent 1 the partner."""

    pos: jax.Array  # int32 [2] flat cell
    facing: jax.Array  # int32 [2] direction index (up, down, left, right)
    held: jax.Array  # int32 [2] Item
    st_item: jax.Array  # int32 [S] Item on each station (counters and boards)
    st_progress: jax.Array  # int32 [S] chop strokes done on a board
    st_owner: jax.Array  # int32 [S] agent that put the item there, -1 if none
    # bool [S] the trustor has not seen the item's quality (observations.unseen_quality)
    st_unseen: jax.Array
    t: jax.Array  # int32 [] steps since the episode began


def make_params(
    layout: Layout | str, hide_quality: bool = False, **overrides
) -> EnvParams:
    """Build EnvParams from a Layout (or a layout name/path); settings may be
    overridden. hide_quality: the trustor's observation of item quality (module
    observations)."""
    lay = load(layout) if isinstance(layout, str) else layout
    h, w = lay.height, lay.width
    n = h * w
    cell_rc = np.stack(np.divmod(np.arange(n), w), axis=1).astype(np.int32)
    cell_station = np.full(n, -1, np.int32)
    cell_station[lay.station_cells] = np.arange(len(lay.station_cells))
    front = np.zeros((n, 4), np.int32)
    for d, (dr, dc) in enumerate(DIRS):
        r = np.clip(cell_rc[:, 0] + dr, 0, h - 1)
        c = np.clip(cell_rc[:, 1] + dc, 0, w - 1)
        front[:, d] = r * w + c
    dkey, route = tables.route_tables(
        lay.dist, lay.step1, lay.step2, cell_rc, cell_rc[lay.station_cells]
    )
    targets = dynamics.target_masks(lay.station_tiles, lay.reach, lay.shared)
    moves = lay.nbr | (cell_station[front] + 1) << tables.CELL_BITS
    settings = dict(
        reset_period=lay.reset_period,
        max_steps=lay.max_steps,
        chop_steps=lay.chop_steps,
    )
    settings.update(overrides)
    return EnvParams(
        station_tiles=jnp.asarray(lay.station_tiles),
        station_rc=jnp.asarray(cell_rc[lay.station_cells]),
        reach=jnp.asarray(lay.reach),
        shared=jnp.asarray(lay.shared),
        slots=jnp.asarray(lay.slots),
        cell_rc=jnp.asarray(cell_rc),
        cell_station=jnp.asarray(cell_station),
        front=jnp.asarray(front),
        nbr=jnp.asarray(lay.nbr),
        dist=jnp.asarray(lay.dist),
        step1=jnp.asarray(lay.step1),
        step2=jnp.asarray(lay.step2),
        cell_static=jnp.asarray(
            static_features(
                cell_rc,
                (h, w),
                nearest_rel(lay, cell_rc),
                cell_rc[lay.station_cells[np.maximum(lay.slots, 0)]],
                lay.slots >= 0,
            )
        ),
        starts=jnp.asarray(lay.starts),
        event_reward=jnp.asarray(team_event_weights()),
        step_cost=jnp.float32(STEP_COST),
        hide_quality=jnp.bool_(hide_quality),
        target_mask=jnp.asarray(targets.T),
        dkey=jnp.asarray(dkey),
        route=jnp.asarray(route),
        avoid=jnp.asarray(lay.avoid.reshape(-1)),
        moves=jnp.asarray(moves.astype(np.int32).reshape(-1)),
        **{k: jnp.int32(v) for k, v in settings.items()},
    )


def initial_state(params: EnvParams) -> EnvState:
    """The kitchen as the layout draws it: agents on their starts, hands and stations
    empty."""
    s = params.station_tiles.shape[0]
    return EnvState(
        pos=params.starts,
        facing=jnp.zeros(2, jnp.int32),
        held=jnp.zeros(2, jnp.int32),
        st_item=jnp.zeros(s, jnp.int32),
        st_progress=jnp.zeros(s, jnp.int32),
        st_owner=jnp.full(s, -1, jnp.int32),
        st_unseen=jnp.zeros(s, bool),
        t=jnp.int32(0),
    )


def reset(key: jax.Array, params: EnvParams):
    """Start an episode: (obs float32 [2, OBS_DIM], state). The start is
    deterministic."""
    del key
    state = initial_state(params)
    return observe(state, params), state


# ---- the core: every array carries a trailing env axis B ----------------------------


def _transition_soa(state: EnvState, actions, params: EnvParams):
    """The transition for envs minor: (state, events [2, B]); agents as [B] rows."""
    first = state.t % 2
    # both the moves and the interactions read the intents: compute them once
    ia, ib = computed_once(
        [routing.intent(i, actions[i], state, params) for i in range(2)]
    )
    pos = routing.resolve_moves(
        state.pos, (ia.want, ib.want), (ia.alt, ib.alt), (ia.side, ib.side), first
    )
    held, st_item, st_prog, st_owner, events = dynamics.interactions(
        first,
        (ia.station, ib.station),
        state.held,
        state.st_item,
        state.st_progress,
        state.st_owner,
        params.station_tiles,
        params.chop_steps,
        computed_once,
    )
    events = [
        e | dynamics.event_bit(Event.WAIT, actions[i] == Action.STAY)
        for i, e in enumerate(events)
    ]
    state = state.replace(
        pos=jnp.stack(pos),
        facing=jnp.stack([ia.facing, ib.facing]),
        held=jnp.stack(held),
        st_item=st_item,
        st_progress=st_prog,
        st_owner=st_owner,
        st_unseen=unseen_quality(state.st_item, st_item, state.st_unseen, ib.station),
    )
    return state, jnp.stack(events)


@jax.jit
def _step_soa(state: EnvState, actions, params: EnvParams):
    """``step`` for envs minor: obs [B, 2, OBS_DIM], state, reward [2, B], done [B],
    info.

    Jitted, so that its jaxpr is traced once per batch size and then reused by every
    program that steps the kitchen (a stage's rollouts, evaluations, the next stage's)
    instead of traced again, about 0.2 s each time and twice per program (``step``'s
    custom vmap traces it unbatched and batched); XLA inlines the call, so the compiled
    programs are the same."""
    nxt, events = _transition_soa(state, actions, params)
    events = computed_once(events)  # read by the credit's four lookups and the info
    t = state.t + 1
    credit = dynamics.team_credit(events, params.event_reward)
    team = credit.sum(0) + params.step_cost
    truncated = t >= params.max_steps
    feats = partner_features_soa(nxt, params)
    periodic = (t % params.reset_period) == 0
    # the kitchen restarts every reset_period steps and at every episode's end
    restart = periodic | truncated
    fresh = jax.tree.map(lambda x: x[..., None], initial_state(params))
    nxt = jax.tree.map(lambda a, b: jnp.where(restart, a, b), fresh, nxt)
    # the positions are read by the 2 * 26 gathered static features of the observation
    nxt = nxt.replace(pos=computed_once(nxt.pos), t=jnp.where(truncated, 0, t))
    info = {
        "events": events,
        "r_self": credit,
        "r_other": credit[::-1],
        "r_shared": params.step_cost,
        "violation": (events & (1 << int(Event.VIOLATION))) != 0,
        "put_down": (events & (1 << int(Event.PUT_DOWN))) != 0,
        "partner_features": feats,
        "periodic_reset": periodic & ~truncated,
        "truncated": truncated,
        "terminated": jnp.bool_(False),
    }
    reward = jnp.broadcast_to(team, (2,) + team.shape).astype(jnp.float32)
    return observe_soa(nxt, params), nxt, reward, truncated, info


# ---- the public functions: one env, and all envs at once under jax.vmap -------------

_UNBATCHED_INFO = ("r_shared", "terminated")  # info entries without an env axis
_ENVS_FIRST_INFO = ("partner_features",)  # like obs, already [B, 2, F]


def _envs_last(tree):
    return jax.tree.map(lambda x: jnp.moveaxis(x, 0, -1), tree)


def _one(tree):
    return jax.tree.map(lambda x: x[..., None], tree)


def _public(out, one_env: bool):
    """Core outputs to the public layout: env axis first, or none for one env."""
    obs, state, reward, done, info = out
    first = (lambda x: x[0]) if one_env else (lambda x: x)
    last = (lambda x: x[..., 0]) if one_env else (lambda x: jnp.moveaxis(x, -1, 0))
    info = {
        k: v if k in _UNBATCHED_INFO else first(v) if k in _ENVS_FIRST_INFO else last(v)
        for k, v in info.items()
    }
    return first(obs), jax.tree.map(last, state), last(reward), last(done), info


def transition(key, state: EnvState, actions, params: EnvParams):
    """One step of the kitchen without time limits: (state, event bitmasks int32 [2]).

    Who acts first (interactions, clashes over a cell) alternates with the step's
    parity, so the kitchen is deterministic and costs no random numbers; `key` is
    accepted for the interface.
    """
    del key
    nxt, events = _transition_soa(_one(state), actions[:, None], params)
    return jax.tree.map(lambda x: x[..., 0], nxt), events[:, 0]


def _step_one(key, state: EnvState, actions, params: EnvParams):
    del key
    return _public(_step_soa(_one(state), actions[:, None], params), one_env=True)


@custom_vmap
def step(key, state: EnvState, actions, params: EnvParams):
    """Advance one step: (obs [2, OBS_DIM], state, reward [2], done, info).

    reward is the team reward (B.1) for both agents. info holds the per-agent
    event bitmasks int32 [2] (``event_counts`` unpacks them) and what the trustee
    rewards are built from: r_self [2] (team reward of the events the agent caused),
    r_other [2], r_shared [] (the step cost), violation [2], put_down [2], the partner
    features [2, 6] of the step's end (before any reset), and truncated / terminated
    flags. Under ``jax.vmap`` all envs run as one vectorised step (see the module doc).
    """
    return _step_one(key, state, actions, params)


@step.def_vmap
def _step_vmap(axis_size, in_batched, key, state, actions, params):
    """All envs at once, env axis last. Params batched too (a vmap over layouts or
    settings together with the envs) take the generic vmap of the one-env step."""
    _, state_b, actions_b, params_b = in_batched
    if any(jax.tree.leaves(params_b)):
        axes = jax.tree.map(lambda b: 0 if b else None, tuple(in_batched))
        out = jax.vmap(_step_one, in_axes=axes)(key, state, actions, params)
        return out, jax.tree.map(lambda _: True, out)

    def batched(x, b):
        return x if b else jnp.broadcast_to(x, (axis_size,) + x.shape)

    state, actions = _envs_last(
        (jax.tree.map(batched, state, state_b), batched(actions, actions_b))
    )
    out = _public(_step_soa(state, actions, params), one_env=False)
    flags = jax.tree.map(lambda _: True, out)
    flags[4].update({k: False for k in _UNBATCHED_INFO})
    return out, flags


def event_counts(bits: jax.Array) -> jax.Array:
    """Unpack event bitmasks int32 [...] into 0/1 float32 [..., NUM_EVENTS]."""
    return ((bits[..., None] & _BIT) != 0).astype(jnp.float32)


class KitchenEnv:
    """The kitchen behind the engine's interface: reset/step plus static sizes."""

    num_agents = 2
    obs_dim = OBS_DIM

    def __init__(self, num_actions: int = NUM_HL_ACTIONS):
        self.num_actions = num_actions

    @staticmethod
    def reset(key, params):
        return reset(key, params)

    @staticmethod
    def step(key, state, actions, params):
        return step(key, state, actions, params)
