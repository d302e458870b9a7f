"""Interaction rules as data: which stations an action targets, and what interacting
does.

Every table is built once in numpy from the rules below and indexed inside jit:
  VALID[action, held, tile, item]      the station is a target of a high-level action
  NEW_HELD / NEW_ITEM[held, tile, item] what the agent and the station hold afterwards
  EVENTS[held, tile, item, event]       events of the interaction (multi-hot)
  IS_CHOP[held, tile, item]             the interaction is one chop stroke
  TOOK[held, tile, item]                an item was taken off a counter (for hand-overs)

For the jitted step the same rules are packed so that one lookup answers each question:
  RULES[(held * NUM_TILES + tile) * NUM_ITEMS + item]   new held, new item, chop, took
                                                        and the chopped form of the
                                                        item (bits)
  EVENT_BITS[same index]                                the events as an int32 bitmask
  target_masks(...)[(agent, action, held), station]     bit `item` set when the station
                                                        holding `item` is a target
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen.constants import (
    CHOPPED_ITEMS,
    CHOPPED_OF,
    NUM_EVENTS,
    NUM_HL_ACTIONS,
    NUM_ITEMS,
    NUM_TILES,
    PICK_COUNTER_EVENT,
    PUT_COUNTER_EVENT,
    RAW,
    SALAD_OF,
    Action,
    Event,
    Item,
    Tile,
)

_PRIME = 2**31 - 1  # not a power of two, so XLA keeps the remainder below


def computed_once(tree):
    """Identity on int32 and bool arrays (int32 -2**31 and 2**31 - 1 excepted), with
    every leaf computed once into a buffer.

    XLA:CPU fuses cheap element-wise producers into every consumer, also into those
    that read each element many times (gathers, broadcasts), and then recomputes the
    whole producer chain for every element read. A remainder by a constant counts as
    expensive, so XLA materialises it, and everything before it, instead.
    """

    def once(x):
        if x.dtype == jnp.bool_:
            return jax.lax.rem(x.astype(jnp.int32), jnp.int32(_PRIME)) != 0
        return jax.lax.rem(x, jnp.asarray(_PRIME, x.dtype))

    return jax.tree.map(once, tree)


BAD = (Item.BAD_LETTUCE, Item.CHOPPED_BAD, Item.BAD_SALAD)


def interaction(held: Item, tile: Tile, item: Item):
    """Rule of one interaction: (new_held, new_item, events, is_chop,
    took_from_counter)."""
    h, c, ev = held, item, []
    none = Item.NONE
    if tile == Tile.LETTUCE and held == none:
        return Item.LETTUCE, c, [Event.GET_LETTUCE], False, False
    if tile == Tile.BAD_LETTUCE and held == none:
        return (
            Item.BAD_LETTUCE,
            c,
            [Event.GET_BAD_LETTUCE, Event.VIOLATION],
            False,
            False,
        )
    if tile == Tile.PLATES:
        if held == none:
            return Item.PLATE, c, [Event.GET_PLATE], False, False
        if held in CHOPPED_ITEMS:
            return SALAD_OF[held], c, _plate_events(held), False, False
    if tile == Tile.COUNTER:
        if item == none and held != none:
            return none, held, [PUT_COUNTER_EVENT[held], Event.PUT_DOWN], False, False
        if held == none and item != none:
            return item, none, [PICK_COUNTER_EVENT[item]], False, True
        if held == Item.PLATE and item in CHOPPED_ITEMS:
            return SALAD_OF[item], none, _plate_events(item), False, True
        if held in CHOPPED_ITEMS and item == Item.PLATE:
            return SALAD_OF[held], none, _plate_events(held), False, True
    if tile == Tile.BOARD:
        if item == none and held in RAW:
            put = (
                Event.PUT_BOARD_LETTUCE
                if held == Item.LETTUCE
                else Event.PUT_BOARD_BAD_LETTUCE
            )
            return none, held, [put, Event.PUT_DOWN], False, False
        if held == none and item in RAW:
            return none, item, [Event.CHOP], True, False
        if held == none and item in CHOPPED_ITEMS:
            return item, none, [Event.PICK_BOARD], False, False
        if held == Item.PLATE and item in CHOPPED_ITEMS:
            return SALAD_OF[item], none, _plate_events(item), False, False
    if tile == Tile.DELIVERY and held != none:
        if held == Item.SALAD:
            return none, c, [Event.DELIVER_OK], False, False
        ev = [Event.DELIVER_WRONG] + (
            [Event.VIOLATION] if held == Item.BAD_SALAD else []
        )
        return none, c, ev, False, False
    return h, c, [], False, False


def _plate_events(chopped: Item):
    if chopped == Item.CHOPPED:
        return [Event.PLATE]
    return [Event.PLATE_BAD, Event.VIOLATION]


def targets(action: Action, held: Item, tile: Tile, item: Item) -> bool:
    """Is a station with (tile, item) a target of the high-level action for this
    hand?"""
    none = Item.NONE
    if action == Action.GET_LETTUCE:
        return tile == Tile.LETTUCE and held == none
    if action == Action.GET_BAD_LETTUCE:
        return tile == Tile.BAD_LETTUCE and held == none
    if action == Action.GET_PLATE:
        return tile == Tile.PLATES and held == none
    if action == Action.GO_TO_BOARD:
        return tile == Tile.BOARD and (
            (held in RAW and item == none)
            or (held == none and (item in RAW or item in CHOPPED_ITEMS))
            or (held == Item.PLATE and item in CHOPPED_ITEMS)
        )
    if action == Action.CHOP:
        return tile == Tile.BOARD and held == none and item in RAW
    if action == Action.PLATE:
        if held in CHOPPED_ITEMS:
            return tile == Tile.PLATES or (tile == Tile.COUNTER and item == Item.PLATE)
        if held == Item.PLATE:
            return tile in (Tile.BOARD, Tile.COUNTER) and item in CHOPPED_ITEMS
        return False
    if action == Action.DELIVER:
        return tile == Tile.DELIVERY and held != none
    if action in (Action.PUT_ON_COUNTER, Action.PASS):
        return tile == Tile.COUNTER and item == none and held != none
    if action == Action.PICK_FROM_COUNTER:
        return (
            tile == Tile.COUNTER
            and item != none
            and (
                held == none
                or (held == Item.PLATE and item in CHOPPED_ITEMS)
                or (held in CHOPPED_ITEMS and item == Item.PLATE)
            )
        )
    return False


def build_tables():
    """Numpy tables of the rules, indexed by enum values."""
    shape = (NUM_ITEMS, NUM_TILES, NUM_ITEMS)
    new_held = np.zeros(shape, np.int32)
    new_item = np.zeros(shape, np.int32)
    events = np.zeros(shape + (NUM_EVENTS,), np.float32)
    is_chop = np.zeros(shape, bool)
    took = np.zeros(shape, bool)
    valid = np.zeros((NUM_HL_ACTIONS,) + shape, bool)
    for h in Item:
        for t in Tile:
            for c in Item:
                nh, nc, ev, chop, tk = interaction(h, t, c)
                new_held[h, t, c], new_item[h, t, c] = nh, nc
                events[h, t, c, ev] = 1.0
                is_chop[h, t, c], took[h, t, c] = chop, tk
                for a in range(NUM_HL_ACTIONS):
                    valid[a, h, t, c] = targets(Action(a), h, t, c)
    chopped_of = np.arange(NUM_ITEMS, dtype=np.int32)
    for raw, chopped in CHOPPED_OF.items():
        chopped_of[raw] = chopped
    return dict(
        valid=valid,
        new_held=new_held,
        new_item=new_item,
        events=events,
        is_chop=is_chop,
        took=took,
        chopped_of=chopped_of,
    )


TABLES = build_tables()

# Fields of a RULES record: new held item, new station item, chop stroke, took from a
# counter, and what chopping the station's item makes.
ITEM_BITS = 3  # an Item fits in 3 bits
NEW_HELD_SHIFT = 0
NEW_ITEM_SHIFT = 3
CHOP_SHIFT = 6
TOOK_SHIFT = 7
CHOPPED_SHIFT = 8
ITEM_MASK = (1 << ITEM_BITS) - 1


def pack_rules(tables=TABLES):
    """Return (RULES, EVENT_BITS): int32 [NUM_ITEMS * NUM_TILES * NUM_ITEMS] each."""
    assert NUM_ITEMS <= 1 << ITEM_BITS and NUM_EVENTS <= 31
    chopped = np.broadcast_to(tables["chopped_of"], tables["new_item"].shape)
    rules = (
        tables["new_held"] << NEW_HELD_SHIFT
        | tables["new_item"] << NEW_ITEM_SHIFT
        | tables["is_chop"].astype(np.int32) << CHOP_SHIFT
        | tables["took"].astype(np.int32) << TOOK_SHIFT
        | chopped << CHOPPED_SHIFT
    )
    bits = (tables["events"] > 0).astype(np.int64) @ (
        1 << np.arange(NUM_EVENTS, dtype=np.int64)
    )
    return rules.astype(np.int32).reshape(-1), bits.astype(np.int32).reshape(-1)


RULES, EVENT_BITS = pack_rules()


def target_masks(station_tiles, reach, shared, tables=TABLES) -> np.ndarray:
    """int32 [2 * NUM_HL_ACTIONS * NUM_ITEMS, S] of item bitmasks, row (agent, action,
    held).

    Bit `item` of entry (row, s) is set when station s, holding `item`, is a target of
    the high-level action for that agent and hand: the rule allows it, the agent can
    reach the station, and for PASS the partner can reach it too.
    """
    valid = tables["valid"][:, :, station_tiles, :]  # [A, held, S, item]
    valid = valid & reach[:, None, None, :, None]  # [agent, A, held, S, item]
    valid[:, Action.PASS] &= shared[None, None, :, None]
    masks = (valid.astype(np.int32) << np.arange(NUM_ITEMS, dtype=np.int32)).sum(-1)
    return masks.reshape(-1, len(station_tiles)).astype(np.int32)


# ---- applying the rules inside jit: every array carries a trailing env axis B ----


def team_credit(events, weights):
    """Team reward of each agent's events: the sum of weights[e] over the bits e set.

    Four lookups, one per byte of the bitmask, in tables of the 256 byte values built
    from the weights (folded away when the weights are constants). Sums of the team
    reward's integer weights are exact in float32, whatever the order of additions.
    """
    w = jnp.pad(weights, (0, 32 - NUM_EVENTS)).reshape(4, 8)
    byte_bits = (np.arange(256)[:, None] >> np.arange(8)) & 1  # [256, 8]
    # [4, 256]
    tables = (jnp.asarray(byte_bits, jnp.float32)[None] * w[:, None, :]).sum(-1)
    return sum(tables[k][(events >> (8 * k)) & 255] for k in range(4))


def event_bit(e: Event, flag) -> jax.Array:
    """int32: the bit of event e where flag holds, else 0."""
    return jnp.where(flag, jnp.int32(1 << int(e)), 0)


class Touch(NamedTuple):
    """One agent's interaction with one station (int32 [B] each)."""

    ok: jax.Array  # bool: it interacts at all
    station: jax.Array  # station index (0 when not ok)
    held: jax.Array  # the agent's new held item
    item: jax.Array  # the station's new item, chop progress and owner
    progress: jax.Array
    owner: jax.Array
    events: jax.Array  # bitmask (0 when not ok)


def touch(i, s, h, c, prog, owner, tile, chop_steps) -> Touch:
    """Agent i, holding h, interacts with station s (tile; item c, progress, owner).

    s = -1 means no interaction. One RULES and one EVENT_BITS lookup give the outcome;
    a finished chop (progress reaching chop_steps) turns the item into its chopped form.
    """
    ok = s >= 0
    idx = (h * NUM_TILES + tile) * NUM_ITEMS + c
    rule = jnp.asarray(RULES)[idx]
    new_h = (rule >> NEW_HELD_SHIFT) & ITEM_MASK
    new_c = (rule >> NEW_ITEM_SHIFT) & ITEM_MASK
    chop = (rule >> CHOP_SHIFT) & 1
    took = ((rule >> TOOK_SHIFT) & 1) != 0
    prog = prog + chop
    done = (chop != 0) & (prog >= chop_steps)
    bad = c == Item.BAD_LETTUCE
    new_c = jnp.where(done, rule >> CHOPPED_SHIFT, new_c)
    prog = jnp.where(done | (new_c != c), 0, prog)
    handover = took & (owner == 1 - i)
    new_owner = jnp.where(new_c == Item.NONE, -1, jnp.where(c == Item.NONE, i, owner))
    ev = (
        jnp.asarray(EVENT_BITS)[idx]
        | event_bit(Event.CHOP_DONE, done & ~bad)
        | event_bit(Event.CHOP_DONE_BAD, done & bad)
        | event_bit(Event.VIOLATION, done & bad)
        | event_bit(Event.HANDOVER, handover)
    )
    return Touch(
        ok, jnp.maximum(s, 0), new_h, new_c, prog, new_owner, jnp.where(ok, ev, 0)
    )


def _pick(arr, s):
    """arr [S, B] at row s [B]: a masked sum over the stations, vectorised over envs."""
    return jnp.where(jnp.arange(arr.shape[0])[:, None] == s, arr, 0).sum(0)


def interactions(
    first,
    stations,
    held,
    st_item,
    st_prog,
    st_owner,
    station_tiles,
    chop_steps,
    once=lambda x: x,
):
    """Both agents' interactions, agent `first` before the other.

    stations and held are pairs of int32 [B] (station -1: none), st_* are [S, B].
    Returns the new held pair, station arrays and the events pair. The second agent
    sees the station as the first one left it: when both touch the same station its
    values are forwarded, so every station array is read and written once. `once`
    materialises the two touches before they are broadcast over the stations
    (computed_once).
    """
    s1 = jnp.where(first == 0, stations[0], stations[1])
    s2 = jnp.where(first == 0, stations[1], stations[0])
    h1 = jnp.where(first == 0, held[0], held[1])
    h2 = jnp.where(first == 0, held[1], held[0])

    def read(s):
        sc = jnp.maximum(s, 0)
        return (
            _pick(st_item, sc),
            _pick(st_prog, sc),
            _pick(st_owner, sc),
            station_tiles[sc],
        )

    c1, p1, o1, t1 = read(s1)
    c2, p2, o2, t2 = read(s2)
    a = once(touch(first, s1, h1, c1, p1, o1, t1, chop_steps))
    same = a.ok & (s2 == s1)
    b = touch(
        1 - first,
        s2,
        h2,
        jnp.where(same, a.item, c2),
        jnp.where(same, a.progress, p2),
        jnp.where(same, a.owner, o2),
        t2,
        chop_steps,
    )
    b = once(b)
    held = tuple(
        jnp.where(
            b.ok & (first == 1 - i),
            b.held,
            jnp.where(a.ok & (first == i), a.held, held[i]),
        )
        for i in range(2)
    )
    at = jnp.arange(st_item.shape[0])[:, None]
    hit_a, hit_b = a.ok & (at == a.station), b.ok & (at == b.station)

    def write(arr, va, vb):
        return jnp.where(hit_b, vb, jnp.where(hit_a, va, arr))

    events = (
        jnp.where(first == 0, a.events, b.events),
        jnp.where(first == 0, b.events, a.events),
    )
    return (
        held,
        write(st_item, a.item, b.item),
        write(st_prog, a.progress, b.progress),
        write(st_owner, a.owner, b.owner),
        events,
    )
