"""The jitted routing that reads the shortest-path tables (tables.py): each agent's
nearest target, its intent (the move or interaction a high-level action asks for)
and the resolution of both agents' moves. Arrays carry a trailing env axis B (see
env.py)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtrust.kitchen.constants import NUM_HL_ACTIONS, NUM_ITEMS, Action
from jaxtrust.kitchen.tables import (
    CELL_BITS,
    CELL_MASK,
    FACE_SHIFT,
    NO_TARGET,
    STATION_BITS,
    STEP2_SHIFT,
)


def nearest_target(i: int, action, held, cell, st_item, target_mask, dkey):
    """Agent i: the key dist << STATION_BITS | s of its nearest target, int32 [B].

    A station is a target when the rules, the agent's reach and (for PASS) the
    partner's reach allow it for this action, hand and station content: one bit of
    dynamics.target_masks. Ties go to the lowest index, as with argmin. The result
    is NO_TARGET or more when no target can be reached.
    """
    row = (
        i * NUM_HL_ACTIONS + jnp.minimum(action, NUM_HL_ACTIONS - 1)
    ) * NUM_ITEMS + held
    valid = (target_mask[:, row] >> st_item) & 1  # [S, B]
    return jnp.where(valid != 0, dkey[:, cell], NO_TARGET).min(0)


class Intent(NamedTuple):
    """What one agent tries this step (int32 [B] each)."""

    want: jax.Array  # cell it moves to (its own cell if not moving)
    alt: jax.Array  # the next cell of a shortest path around a partner standing still
    side: jax.Array  # where to step aside when meeting the partner head-on
    station: jax.Array  # station it interacts with, -1 if none
    facing: jax.Array


def intent(i: int, action, state, params) -> Intent:
    """Agent i's intent for its action: a move (primitive, or the next step towards the
    nearest target of a high-level action), an interaction and a facing."""
    cell, facing = state.pos[i], state.facing[i]
    key = nearest_target(
        i, action, state.held[i], cell, state.st_item, params.target_mask, params.dkey
    )
    s = key & ((1 << STATION_BITS) - 1)
    d = key >> STATION_BITS
    is_hl = (action > Action.STAY) & (action < NUM_HL_ACTIONS)
    found = is_hl & (key < NO_TARGET)
    hl_interact = found & (d == 0)
    hl_move = found & (d > 0)
    route = params.route[cell * state.st_item.shape[0] + s]
    step1 = route & CELL_MASK
    step2 = (route >> STEP2_SHIFT) & CELL_MASK
    prim_dir = jnp.clip(action - Action.UP, 0, 3)
    is_move = (action >= Action.UP) & (action <= Action.RIGHT)
    nbr = params.moves[cell * 4 + prim_dir] & CELL_MASK
    front_station = (params.moves[cell * 4 + facing] >> CELL_BITS) - 1
    want = jnp.where(hl_move, step1, jnp.where(is_move, nbr, cell))
    side = jnp.where(hl_move, step2, cell)
    # the way around the partner where it stands now (used only if it blocks `want`)
    n_cells, n_stations = params.cell_static.shape[0], state.st_item.shape[0]
    around = params.avoid[(state.pos[1 - i] * n_cells + cell) * n_stations + s]
    alt = jnp.where(hl_move, around, want)
    facing = jnp.where(
        hl_interact, route >> FACE_SHIFT, jnp.where(is_move, prim_dir, facing)
    )
    station = jnp.where(
        hl_interact, s, jnp.where(action == Action.INTERACT, front_station, -1)
    )
    return Intent(want, alt, side, station, facing)


def resolve_moves(pos, want, alt, side, first):
    """Move both agents; they never share a cell nor pass through each other.

    Beside a partner that stays, an agent walks the shortest path of the grid without
    the partner's cell (`alt`) if there is one, from wherever it is. When the two meet
    head-on, the agent without priority (`first` has it) steps aside, so that corridors
    do not deadlock. In a clash over one free cell the agent with priority moves. Every
    argument is a pair (agent 0, agent 1).
    """
    p0, p1 = pos[0], pos[1]
    w0, w1 = want[0], want[1]
    still0, still1 = w0 == p0, w1 == p1
    # beside a partner that stays put, follow the shortest path around it from afar, not
    # only once it is in the way: a detour taken at the last cell would lead back onto
    # the blocked path next step and oscillate for as long as the partner waits
    w0 = jnp.where(still1 & (alt[0] != p0), alt[0], w0)
    w1 = jnp.where(still0 & (alt[1] != p1), alt[1], w1)
    w0 = jnp.where((w0 == p1) & still1, p0, w0)
    w1 = jnp.where((w1 == p0) & still0, p1, w1)
    swap = (w0 == p1) & (w1 == p0)
    aside0 = jnp.where(side[0] != p1, side[0], p0)
    aside1 = jnp.where(side[1] != p0, side[1], p1)
    w0 = jnp.where(swap & (first == 1), aside0, w0)
    w1 = jnp.where(swap & (first == 0), aside1, w1)
    clash = w0 == w1
    w0 = jnp.where(clash & (first == 1), p0, w0)
    w1 = jnp.where(clash & (first == 0), p1, w1)
    # nobody enters the cell of a partner that stays put
    w0 = jnp.where((w0 == p1) & (w1 == p1), p0, w0)
    w1 = jnp.where((w1 == p0) & (w0 == p0), p1, w1)
    return w0, w1
