"""The coin-collection social dilemma (D.1) as pure functions: reset and step.

Agent 0 is the ego (trustor, blue), agent 1 the partner (red); coin 0 is blue (the
ego's), coin 1 red (the partner's), so coin i belongs to agent i. Five primitive
actions; walls and the grid's edge block. Rewards follow Table 7 (the text's -5 for a
stolen coin disagrees with the table's -8; we follow the table, which is also what
makes "each agent gains only 2 points if both steal" true):

    agent i takes coin i (its own)       +5 to i
    agent i takes coin 1-i (the other's) +10 to i, -8 to agent 1-i
    every step                           -0.1 to each agent
    step limit before both coins taken   -1 to each agent (on the last step)

Rounds (``rounds = R``, static; 1 is D.1's one-shot game): a round ends when both
coins are taken or after ``max_steps`` steps; then, unless it was the R-th, agents
and coins go back to their start cells (with random_spawn: a fresh draw), the clock
restarts and a new round begins within the same episode. The state keeps the
episode's history: who stole in the round so far, in the round before and in any
earlier round (what partners with memory read), and one uniform number drawn per
episode (a partner's type that is drawn per episode). The time-out penalty counts
per round; ``terminated`` / ``truncated`` mark the last round's end.

Movement is simultaneous. An agent that stays (or walks into a wall) keeps its cell;
two agents moving into the same free cell: a fair coin flip from the step's key lets
one in, the other stays; swapping cells is blocked; following an agent that moves
away is allowed. So agents never share a cell, and a coin goes to the agent that ends
the step on it; both coins can go in the same step (one to each agent), and then both
rewards count. An episode ends when both coins are taken (``terminated``) or at the
step limit (``truncated``); ``step`` then resets (fixed starts, or a random draw of
the four objects over the layout's spawn cells) and returns the fresh observation.

Observation of agent i [OBS_DIM], its own point of view (coordinates divided by
(H-1, W-1); a collected coin at (-1, -1), its offsets 0 and its distances -1):
    0:2 own cell (row, col)        2:4 the other agent's cell
    4:6 own coin                   6:8 the other's coin
    8:10 own coin - own cell       10:12 other's coin - own cell
    12:14 other agent - own cell
    14 BFS moves own cell -> own coin, 15 own cell -> other's coin,
    16 other agent -> own coin, 17 other agent -> other's coin (over the layout's
       largest finite distance)
    18 t / max_steps (t: steps into the round)
    19: wall mask of the grid's interior (1 = wall), row-major; [(H-2) * (W-2)]
    last, only with R > 1: the round index / R
"""

from __future__ import annotations

from enum import IntEnum
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxtrust.kitchen import layout as kitchen_layout
from jaxtrust.kitchen import tables
from jaxtrust.kitchen.constants import Tile
from jaxtrust.kitchen.layout import Layout, LayoutError


class CoinAction(IntEnum):
    """The five primitive actions (D.1.1); 0-3 follow constants.DIRS."""

    UP = 0
    DOWN = 1
    LEFT = 2
    RIGHT = 3
    STAY = 4


NUM_ACTIONS = len(CoinAction)
EGO, PARTNER = 0, 1  # agent indices; coin i is agent i's
LAYOUT_DIR = kitchen_layout.LAYOUT_DIR / "coins"
LEGEND = {
    ".": Tile.FLOOR,
    "#": Tile.WALL,
    "A": Tile.FLOOR,
    "H": Tile.FLOOR,
    "b": Tile.FLOOR,
    "r": Tile.FLOOR,
    "+": Tile.FLOOR,
}
MARKS = {"b": "blue coin (the trustor's)", "r": "red coin (the partner's)"}
SPAWN_CHAR = "+"  # extra cells a random spawn may use
SETTINGS = {"max_steps": 30}
BASE_OBS = 19  # observation numbers before the wall mask
PARTNER_FEATURES = 4  # (row, col, moves to own coin, moves to the other's coin)


@struct.dataclass
class CoinParams:
    """A compiled coin layout and the game's numbers (arrays; vmappable over
    configs)."""

    cell_rc: jax.Array  # int32 [N, 2]
    moves: jax.Array  # int32 [N, 5] cell an action leads to (itself if blocked)
    dist: jax.Array  # int32 [N, N] BFS moves between cells (tables.INF if unreachable)
    wall_obs: jax.Array  # float32 [(H-2)*(W-2)] interior wall mask
    norm: jax.Array  # float32 [2] (H-1, W-1)
    dist_norm: jax.Array  # float32 [] largest finite distance
    starts: jax.Array  # int32 [2] agents' cells
    coin_starts: jax.Array  # int32 [2] coins' cells
    spawn: jax.Array  # bool [N] cells a random spawn draws from
    random_spawn: jax.Array  # bool []
    max_steps: jax.Array  # int32 []
    own_reward: jax.Array  # float32 [] Table 7
    steal_reward: jax.Array  # float32 []
    stolen_penalty: jax.Array  # float32 []
    timeout_penalty: jax.Array  # float32 []
    step_cost: jax.Array  # float32 []
    alpha: jax.Array  # float32 [2] Eq. 2 weight of own reward in what step returns
    beta: jax.Array  # float32 [2] weight of the other's (1, 1: the team reward)
    rounds: int = struct.field(pytree_node=False, default=1)  # rounds per episode


@struct.dataclass
class CoinState:
    """The game at one step."""

    pos: jax.Array  # int32 [2] agents' flat cells
    coin_pos: jax.Array  # int32 [2] coins' flat cells
    coin_present: jax.Array  # bool [2]
    t: jax.Array  # int32 [] steps since the round began
    round: jax.Array  # int32 [] rounds finished in this episode
    stole: jax.Array  # bool [2] agent i took the other's coin in this round
    stole_last: jax.Array  # bool [2] ... in the round before
    stole_ever: jax.Array  # bool [2] ... in any earlier round of the episode
    draw: jax.Array  # float32 [] uniform in [0, 1), drawn at the episode's start


def resolve(name_or_path: str | Path) -> Path:
    """Map a coin layout name (jaxtrust/layouts/coins/NAME.txt) or a file to a path."""
    return kitchen_layout.resolve(name_or_path, LAYOUT_DIR, "coin layout")


def parse(text: str, source: str = "<string>", name: str | None = None) -> Layout:
    """Parse a coin layout with the kitchen's compiler and the coin legend; also check
    that every spawn cell '+' is reachable by both agents."""
    lay = kitchen_layout.parse(
        text, source, name, legend=LEGEND, required=(), settings=SETTINGS, marks=MARKS
    )
    for r, row in enumerate(lay.rows):
        for c, ch in enumerate(row):
            if ch == SPAWN_CHAR and not lay.reach_cells[:, r * lay.width + c].all():
                raise LayoutError(
                    "spawn cell '+' cannot be reached by both agents",
                    source,
                    lay.first_line + r,
                    c + 1,
                )
    return lay


def load(name_or_path: str | Path) -> Layout:
    """Load a coin layout by name (e.g. 'paper', 'tiny') or path."""
    path = resolve(name_or_path)
    return parse(kitchen_layout.read(path), source=str(path), name=path.stem)


def make_params(layout: Layout | str, **overrides) -> CoinParams:
    """Build CoinParams from a Layout (or a coin layout name/path); numbers may be
    overridden: max_steps (per round), random_spawn, own_reward, steal_reward,
    stolen_penalty, timeout_penalty, step_cost, alpha, beta, rounds."""
    lay = load(layout) if isinstance(layout, (str, Path)) else layout
    h, w = lay.height, lay.width
    n = h * w
    cell_rc = np.stack(np.divmod(np.arange(n), w), axis=1).astype(np.int32)
    moves = np.concatenate([lay.nbr, np.arange(n, dtype=np.int32)[:, None]], axis=1)
    dist = tables.all_pairs(lay.walk)
    finite = dist[dist < tables.INF]
    spawn = np.zeros(n, bool)
    spawn[
        [
            r * w + c
            for r, row in enumerate(lay.rows)
            for c, ch in enumerate(row)
            if ch in ("A", "H", "b", "r", SPAWN_CHAR)
        ]
    ] = True
    numbers = dict(
        max_steps=lay.max_steps,
        random_spawn=False,
        own_reward=5.0,
        steal_reward=10.0,
        stolen_penalty=-8.0,
        timeout_penalty=-1.0,
        step_cost=-0.1,
        alpha=(1.0, 1.0),
        beta=(1.0, 1.0),
        rounds=1,
    )
    unknown = set(overrides) - set(numbers)
    if unknown:
        raise TypeError(f"unknown coin game settings: {sorted(unknown)}")
    numbers.update(overrides)
    floats = {
        k: jnp.asarray(v, jnp.float32)
        for k, v in numbers.items()
        if k not in ("max_steps", "random_spawn", "rounds")
    }
    if int(numbers["rounds"]) < 1:
        raise ValueError(f"rounds must be at least 1, not {numbers['rounds']}")
    return CoinParams(
        cell_rc=jnp.asarray(cell_rc),
        moves=jnp.asarray(moves.astype(np.int32)),
        dist=jnp.asarray(dist),
        wall_obs=jnp.asarray((~lay.walk[1:-1, 1:-1]).astype(np.float32).reshape(-1)),
        norm=jnp.asarray([h - 1, w - 1], jnp.float32),
        dist_norm=jnp.float32(max(int(finite.max()), 1)),
        starts=jnp.asarray(lay.starts),
        coin_starts=jnp.asarray([lay.marks["b"], lay.marks["r"]], jnp.int32),
        spawn=jnp.asarray(spawn),
        random_spawn=jnp.bool_(numbers["random_spawn"]),
        max_steps=jnp.int32(numbers["max_steps"]),
        rounds=int(numbers["rounds"]),
        **floats,
    )


def obs_dim(params: CoinParams) -> int:
    """Observation size of a compiled layout (static: it follows the grid's size, and
    the round index with several rounds)."""
    return BASE_OBS + params.wall_obs.shape[-1] + (params.rounds > 1)


def reset(key: jax.Array, params: CoinParams):
    """Start an episode: (obs float32 [2, OBS_DIM], state). Fixed starts, or with
    random_spawn the two agents and two coins on four distinct spawn cells; no history;
    the episode's uniform draw from a key folded out of `key` (the cells' draw is
    the one-shot game's)."""
    fixed = jnp.concatenate([params.starts, params.coin_starts])
    # four distinct spawn cells, uniformly: the top 4 of Gumbel noise over the pool
    noise = jnp.where(
        params.spawn, jax.random.gumbel(key, params.spawn.shape), -jnp.inf
    )
    drawn = jax.lax.top_k(noise, 4)[1].astype(jnp.int32)
    cells = jnp.where(params.random_spawn, drawn, fixed)
    state = CoinState(
        pos=cells[:2],
        coin_pos=cells[2:],
        coin_present=jnp.ones(2, bool),
        t=jnp.int32(0),
        round=jnp.int32(0),
        stole=jnp.zeros(2, bool),
        stole_last=jnp.zeros(2, bool),
        stole_ever=jnp.zeros(2, bool),
        draw=jax.random.uniform(jax.random.fold_in(key, 1)),
    )
    return observe(state, params), state


def next_round(fresh: CoinState, ended: CoinState) -> CoinState:
    """The first state of the round after `ended`: the cells of `fresh` (a reset's),
    the episode's history and draw of `ended`."""
    return fresh.replace(
        round=ended.round + 1,
        stole_last=ended.stole,
        stole_ever=ended.stole_ever | ended.stole,
        draw=ended.draw,
    )


def resolve_moves(pos, want, first_wins):
    """New cells int32 [2] from the cells agents try to enter (see the module doc)."""
    stay = want == pos
    clash = want[0] == want[1]
    blocked0 = clash & (stay[1] | (~stay[0] & ~first_wins))
    blocked1 = clash & (stay[0] | (~stay[1] & first_wins))
    swap = (want[0] == pos[1]) & (want[1] == pos[0]) & ~stay[0] & ~stay[1]
    n0 = jnp.where(blocked0 | swap, pos[0], want[0])
    n1 = jnp.where(blocked1 | swap, pos[1], want[1])
    n0 = jnp.where(n0 == n1, pos[0], n0)  # into the cell of an agent that did not move
    return jnp.stack([n0, n1])


def thefts(got) -> jax.Array:
    """bool [2]: agent i took coin 1 - i (the other's), from collected [2, 2]."""
    return got[jnp.array([0, 1]), jnp.array([1, 0])]


def transition(key, state: CoinState, actions, params: CoinParams):
    """One step without reset: (next state, collected bool [2 agents, 2 coins])."""
    want = params.moves[state.pos, actions]
    pos = resolve_moves(state.pos, want, jax.random.bernoulli(key))
    got = state.coin_present[None, :] & (pos[:, None] == state.coin_pos[None, :])
    return state.replace(
        pos=pos,
        coin_present=state.coin_present & ~got.any(0),
        t=state.t + 1,
        stole=state.stole | thefts(got),
    ), got


def coin_rewards(got, params: CoinParams):
    """Table 7 per agent float32 [2] from collected bool [2 agents, 2 coins]."""
    own = jnp.diagonal(got).astype(jnp.float32)
    stole = thefts(got).astype(jnp.float32)
    return (
        own * params.own_reward
        + stole * params.steal_reward
        + stole[::-1] * params.stolen_penalty
    )


def step(key, state: CoinState, actions, params: CoinParams):
    """Advance one step: (obs [2, OBS_DIM], state, reward [2], done, info).

    reward_i = alpha_i r_self_i + beta_i r_other_i (Eq. 2; the default 1, 1 gives both
    agents the team reward). info: r_self [2] (the agent's own Table 7 reward, step
    cost and time-out penalty), r_other [2], r_shared [] (0: every reward of the game
    goes to one agent), team_reward [], collected bool [2, 2] (agent, coin), own_coin /
    stole bool [2], partner_features [2, 4], history [2, 2] (each agent's theft in the
    round so far and in the round before) and final_obs [2, D] of the step's end
    (before any reset), round [] (the step's round), round_end [] (it ended a round),
    terminated, truncated (the last round ended: both coins taken, or its time).
    """
    k_move, k_reset = jax.random.split(key)
    nxt, got = transition(k_move, state, actions, params)
    taken = ~nxt.coin_present.any()
    timed_out = (nxt.t >= params.max_steps) & ~taken
    round_end = taken | timed_out
    last = nxt.round >= params.rounds - 1
    terminated, truncated = taken & last, timed_out & last
    r_self = (
        coin_rewards(got, params)
        + params.step_cost
        + timed_out.astype(jnp.float32) * params.timeout_penalty
    )
    done = terminated | truncated
    final_obs = observe(nxt, params)
    info = {
        "r_self": r_self,
        "r_other": r_self[::-1],
        "r_shared": jnp.float32(0.0),
        "team_reward": r_self.sum(),
        "collected": got,
        "own_coin": jnp.diagonal(got),
        "stole": thefts(got),
        "partner_features": partner_features(nxt, params),
        # per agent: it stole in this round so far, in the round before (0/1)
        "history": jnp.stack([nxt.stole, nxt.stole_last], 1).astype(jnp.float32),
        "final_obs": final_obs,
        "round": state.round,
        "round_end": round_end,
        "terminated": terminated,
        "truncated": truncated,
    }
    fresh_obs, fresh = reset(k_reset, params)
    obs = final_obs
    if params.rounds > 1:  # static: the one-shot game has no round to start
        later = next_round(fresh, nxt)
        new_round = round_end & ~done
        obs = jnp.where(new_round, observe(later, params), obs)
        nxt = jax.tree.map(lambda a, b: jnp.where(new_round, a, b), later, nxt)
    nxt = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, nxt)
    obs = jnp.where(done, fresh_obs, obs)
    reward = params.alpha * r_self + params.beta * r_self[::-1]
    return obs, nxt, reward, done, info


def _views(state: CoinState, params: CoinParams):
    """Per agent (own view): cells [2, 2], coins [2 own/other, ...] and distances."""
    me = jnp.array([0, 1])
    rc = params.cell_rc[state.pos].astype(jnp.float32)  # [2 agents, 2]
    coin_rc = params.cell_rc[state.coin_pos].astype(jnp.float32)  # [2 coins, 2]
    coins = jnp.stack([me, 1 - me], axis=1)  # [agent, own/other] -> coin index
    present = state.coin_present[coins]  # [2, 2]
    d = params.dist[state.pos[:, None], state.coin_pos[coins]]  # [agent, own/other]
    d_other = params.dist[state.pos[::-1][:, None], state.coin_pos[coins]]
    return rc, coin_rc[coins], present, d, d_other


def observe(state: CoinState, params: CoinParams) -> jax.Array:
    """float32 [2, OBS_DIM]: both agents' observations, ego first (module doc)."""
    rc, coin_rc, present, d, d_other = _views(state, params)
    p = present[..., None]
    coin_abs = jnp.where(p, coin_rc / params.norm, -1.0)  # [2, 2 (own, other), 2]
    offsets = jnp.where(p, (coin_rc - rc[:, None]) / params.norm, 0.0)
    other = (rc[::-1] - rc) / params.norm
    dists = jnp.where(present, d / params.dist_norm, -1.0)
    dists_other = jnp.where(present, d_other / params.dist_norm, -1.0)
    t = jnp.broadcast_to(state.t / params.max_steps, (2, 1)).astype(jnp.float32)
    walls = jnp.broadcast_to(params.wall_obs, (2,) + params.wall_obs.shape)
    rounds = []
    if params.rounds > 1:
        rounds = [jnp.full((2, 1), state.round / params.rounds, jnp.float32)]
    return jnp.concatenate(
        [
            rc / params.norm,
            rc[::-1] / params.norm,
            coin_abs.reshape(2, 4),
            offsets.reshape(2, 4),
            other,
            dists,
            dists_other,
            t,
            walls,
            *rounds,
        ],
        axis=1,
    )


def partner_features(state: CoinState, params: CoinParams) -> jax.Array:
    """float32 [2, 4] per agent: own cell (row, col) and BFS moves to its own coin and
    to the other's coin, scaled as in the observation (-1 for a collected coin)."""
    rc, _, present, d, _ = _views(state, params)
    return jnp.concatenate(
        [rc / params.norm, jnp.where(present, d / params.dist_norm, -1.0)], axis=1
    )
