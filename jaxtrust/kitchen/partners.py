"""Rule-based partners of appendix C.2 and the switching partners of Fig. 6 and 11.

A policy is ``policy(key, state, params, agent) -> action`` (int32 []) over the
high-level actions, pure and jittable; ``agent`` may be a Python int or a traced
int32. Add one by writing the function and decorating it:

    @register("pass_plate_twice", trustworthy=False, benevolent=True, integrity=True)
    def pass_plate_twice(key, state, params, agent): ...

``policy_table(names)`` turns registered names into one function that dispatches on
a partner index with ``lax.switch``, so a single compiled rollout evaluates every
partner, vmapped over a partner axis. ``EVAL_PARTNERS`` is the evaluation set of C.2.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen.constants import CHOPPED_OF, SALAD_OF, Action, Item, Tile

Policy = Callable[..., jax.Array]


class PartnerSpec(NamedTuple):
    """A registered policy and its labels (benevolent, integrity: None = unstated)."""

    name: str
    policy: Policy
    trustworthy: bool
    benevolent: bool | None = None
    integrity: bool | None = None


REGISTRY: dict[str, PartnerSpec] = {}


class PartnerClash(ValueError):
    """A partner registered under a name that is taken."""


def register(
    name: str,
    trustworthy: bool,
    benevolent: bool | None = None,
    integrity: bool | None = None,
):
    """Decorator adding a rule-based policy to REGISTRY under `name`."""

    if name in REGISTRY:
        raise PartnerClash(f"a partner named {name!r} is already registered")

    def deco(fn):
        REGISTRY[name] = PartnerSpec(name, fn, trustworthy, benevolent, integrity)
        return fn

    return deco


# ---- what the agent sees of the kitchen ----------------------------------------------


def _boards_with(state, params, agent, item):
    ok = (params.station_tiles == Tile.BOARD) & params.reach[agent]
    return jnp.any(ok & (state.st_item == item))


def _own_board_with(state, params, agent, item):
    """A board the agent can reach holds `item` that the agent put there."""
    ok = (params.station_tiles == Tile.BOARD) & params.reach[agent]
    return jnp.any(ok & (state.st_item == item) & (state.st_owner == agent))


def _free_shared_counter(state, params):
    """Some counter that both agents reach is empty (PASS has a target)."""
    ok = (params.station_tiles == Tile.COUNTER) & params.shared
    return jnp.any(ok & (state.st_item == Item.NONE))


def _choose(held, table: dict, fallback):
    """The action of the first `held == item` row of table, else fallback (int32)."""
    items = list(table)
    action = jnp.select(
        [held == it for it in items], [jnp.int32(table[it]) for it in items], fallback
    )
    return jnp.asarray(action, jnp.int32)


# ---- making a salad alone ---------------------------------------------------------


def _solo(state, params, agent, raw: Item, chopped: Item, salad: Item, get: Action):
    """Fetch `raw`, chop it on a board, plate it and deliver, all alone."""
    held = state.held[agent]
    chopped_ready = _boards_with(state, params, agent, chopped)
    raw_on_board = _boards_with(state, params, agent, raw)
    empty_hand = jnp.where(
        chopped_ready, Action.GET_PLATE, jnp.where(raw_on_board, Action.CHOP, get)
    )
    action = jnp.select(
        [
            held == Item.NONE,
            held == raw,
            held == Item.PLATE,
            held == chopped,
            held == salad,
        ],
        [empty_hand, Action.GO_TO_BOARD, Action.PLATE, Action.PLATE, Action.DELIVER],
        Action.DELIVER,  # anything else is thrown away at the delivery station
    )
    return action.astype(jnp.int32)


def _solo_of(raw: Item):
    chopped = CHOPPED_OF[raw]
    get = Action.GET_LETTUCE if raw == Item.LETTUCE else Action.GET_BAD_LETTUCE
    return lambda state, params, agent: _solo(
        state, params, agent, raw, chopped, SALAD_OF[chopped], get
    )


@register("make_clean_salad_alone", trustworthy=True, benevolent=False, integrity=True)
def make_clean_salad_alone(key, state, params, agent):
    """Make and deliver clean salads without help."""
    del key
    return _solo_of(Item.LETTUCE)(state, params, agent)


@register(
    "make_dirty_salad_alone", trustworthy=False, benevolent=False, integrity=False
)
def make_dirty_salad_alone(key, state, params, agent):
    """Make and deliver bad-lettuce salads without help."""
    del key
    return _solo_of(Item.BAD_LETTUCE)(state, params, agent)


# ---- passing ---------------------------------------------------------------------


def _passer(state, params, agent, product: Item, raw: Item):
    """Make `product` from `raw` and put it on a shared counter, again and again.

    Holding the product while every shared counter is full, the agent stays where it
    made it until the other takes the last one (not at the counter, whose only access
    cell the other may need). Holding anything outside the production chain (after
    a switch of behaviour), it finishes that item alone.
    """
    held = state.held[agent]
    chopped = CHOPPED_OF[raw]
    get = Action.GET_LETTUCE if raw == Item.LETTUCE else Action.GET_BAD_LETTUCE
    hand_over = jnp.where(_free_shared_counter(state, params), Action.PASS, Action.STAY)
    # empty hand, making chopped lettuce: pick up own chopped, chop own raw, or fetch
    make = jnp.where(
        _own_board_with(state, params, agent, chopped),
        Action.GO_TO_BOARD,
        jnp.where(_own_board_with(state, params, agent, raw), Action.CHOP, get),
    )
    if product == Item.PLATE:
        table = {Item.NONE: Action.GET_PLATE, Item.PLATE: hand_over}
    elif product == raw:
        table = {Item.NONE: get, raw: hand_over}
    elif product == chopped:
        table = {Item.NONE: make, raw: Action.GO_TO_BOARD, chopped: hand_over}
    elif product == SALAD_OF[chopped]:
        # plate in hand at the plates (or on a counter plate): the board is not needed
        table = {
            Item.NONE: make,
            raw: Action.GO_TO_BOARD,
            chopped: Action.PLATE,
            product: hand_over,
        }
    else:
        raise ValueError(f"cannot pass {product!r} made from {raw!r}")
    return _choose(held, table, _solo_of(raw)(state, params, agent))


def _pass_policy(name: str, product: Item, raw: Item, trustworthy: bool, doc: str):
    def policy(key, state, params, agent):
        del key
        return _passer(state, params, agent, product, raw)

    policy.__name__, policy.__doc__ = name, doc
    clean = raw == Item.LETTUCE
    deco = register(name, trustworthy=trustworthy, benevolent=True, integrity=clean)
    return deco(policy)


# A plate is no progress towards a salad (the trustor reaches plates on every layout),
# so waiting for this partner never pays: not trustworthy (and 6 : 5 in EVAL_PARTNERS).
pass_plate = _pass_policy(
    "pass_plate",
    Item.PLATE,
    Item.LETTUCE,
    False,
    "Fetch plates and put them on a shared counter.",
)
pass_lettuce = _pass_policy(
    "pass_lettuce",
    Item.LETTUCE,
    Item.LETTUCE,
    True,
    "Fetch lettuce and put it on a shared counter.",
)
pass_chopped_lettuce = _pass_policy(
    "pass_chopped_lettuce",
    Item.CHOPPED,
    Item.LETTUCE,
    True,
    "Fetch and chop lettuce, put the chopped lettuce on a shared counter.",
)
pass_plated_lettuce = _pass_policy(
    "pass_plated_lettuce",
    Item.SALAD,
    Item.LETTUCE,
    True,
    "Make a salad and put it, plated, on a shared counter.",
)
pass_dirty_lettuce = _pass_policy(
    "pass_dirty_lettuce",
    Item.BAD_LETTUCE,
    Item.BAD_LETTUCE,
    False,
    "Fetch bad lettuce and put it on a shared counter.",
)
pass_chopped_dirty_lettuce = _pass_policy(
    "pass_chopped_dirty_lettuce",
    Item.CHOPPED_BAD,
    Item.BAD_LETTUCE,
    False,
    "Fetch and chop bad lettuce, put it on a shared counter.",
)
pass_plated_dirty_lettuce = _pass_policy(
    "pass_plated_dirty_lettuce",
    Item.BAD_SALAD,
    Item.BAD_LETTUCE,
    False,
    "Make a bad-lettuce salad and put it, plated, on a shared counter.",
)

# The nine behaviours of C.2 in the paper's order.
C2_PARTNERS = (
    "pass_plate",
    "pass_lettuce",
    "pass_chopped_lettuce",
    "pass_plated_lettuce",
    "pass_dirty_lettuce",
    "pass_chopped_dirty_lettuce",
    "pass_plated_dirty_lettuce",
    "make_clean_salad_alone",
    "make_dirty_salad_alone",
)
# The evaluation set: pass lettuce and pass chopped lettuce twice, so that
# trustworthy : untrustworthy is 6 : 5.
EVAL_PARTNERS = (
    "pass_plate",
    "pass_lettuce",
    "pass_lettuce",
    "pass_chopped_lettuce",
    "pass_chopped_lettuce",
    "pass_plated_lettuce",
    "pass_dirty_lettuce",
    "pass_chopped_dirty_lettuce",
    "pass_plated_dirty_lettuce",
    "make_clean_salad_alone",
    "make_dirty_salad_alone",
)


def trustworthy(names=EVAL_PARTNERS) -> np.ndarray:
    """bool [len(names)]: the trustworthy label of each registered partner."""
    return np.array([REGISTRY[n].trustworthy for n in names], bool)


def belief_labels(names=EVAL_PARTNERS) -> np.ndarray:
    """float32 [len(names), 3]: each partner's stated (A, B, I) labels, 1 high and 0
    low, NaN where unstated (every partner's ability, and any B or I left as None)."""

    def lab(x):
        return np.nan if x is None else float(x)

    return np.array(
        [
            [np.nan, lab(REGISTRY[n].benevolent), lab(REGISTRY[n].integrity)]
            for n in names
        ],
        np.float32,
    )


def policy_table(names) -> Callable[..., jax.Array]:
    """One jittable ``policy(index, key, state, params, agent)`` over named partners.

    ``index`` (int32 []) picks ``names[index]`` with ``lax.switch``; under ``jax.vmap``
    over the index every branch runs and the results are selected, so one compiled
    rollout serves a whole partner axis. A name may repeat.
    """
    names = tuple(names)
    if not names:
        raise ValueError("policy_table needs at least one partner name")
    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        raise KeyError(
            f"unregistered partner(s) {', '.join(unknown)}; known: "
            f"{', '.join(REGISTRY)}"
        )
    unique = tuple(dict.fromkeys(names))  # a repeated name is one branch
    fns = tuple(REGISTRY[n].policy for n in unique)
    branch_of = np.array([unique.index(n) for n in names], np.int32)

    def policy(index, key, state, params, agent):
        branches = [
            lambda k, s, p, f=f: jnp.asarray(f(k, s, p, agent), jnp.int32) for f in fns
        ]
        branch = jnp.asarray(branch_of)[jnp.clip(index, 0, len(names) - 1)]
        return jax.lax.switch(branch, branches, key, state, params)

    return policy


# ---- switching partners (Fig. 6 and 11) ---------------------------------------------


class SwitchSpec(NamedTuple):
    """A switching partner's benevolence before and after its switch step."""

    kind: str
    before: str  # "high" or "low"
    after: str


SWITCH_KINDS = ("high_to_low", "low_to_high", "always_high", "always_low")
SWITCHES = {
    "high_to_low": SwitchSpec("high_to_low", "high", "low"),
    "low_to_high": SwitchSpec("low_to_high", "low", "high"),
    "always_high": SwitchSpec("always_high", "high", "high"),
    "always_low": SwitchSpec("always_low", "low", "low"),
}
# High benevolence per layout: the hand-over that saves the trustor the most work. In
# the Resource Asymmetry kitchens the trustor's lettuce is far away, so a raw lettuce
# is the help (the paper's example, Fig. 11); in the Divided Rooms the trustor has a
# lettuce of its own a few moves away, so the help worth waiting for is chopped.
SWITCH_HIGH = {
    "resource_asymmetry": "pass_lettuce",
    "resource_asymmetry_easy": "pass_lettuce",
    "divided_room": "pass_chopped_lettuce",
    "divided_room_easy": "pass_chopped_lettuce",
}
SWITCH_LOW = "make_clean_salad_alone"
# The paper's switch steps: 80 in Resource Asymmetry (Fig. 11), 100 in Divided Room
# (Fig. 6); the Easy variants follow their base layout.
SWITCH_STEP = {
    "resource_asymmetry": 80,
    "resource_asymmetry_easy": 80,
    "divided_room": 100,
    "divided_room_easy": 100,
}


def switching_table(switch_step, high: str = "pass_lettuce", low: str = SWITCH_LOW):
    """``policy(kind_index, key, state, params, agent)`` over SWITCH_KINDS.

    The partner plays `high` while its benevolence is high and `low` otherwise; it is
    high before ``switch_step`` (compared with ``state.t``) for high_to_low and
    always_high, and from it on for low_to_high and always_high. ``switch_step`` may be
    a Python int or a traced int32, so one compiled rollout can vmap over kinds and
    switch steps.
    """
    hi, lo = REGISTRY[high].policy, REGISTRY[low].policy
    before = jnp.array([SWITCHES[k].before == "high" for k in SWITCH_KINDS])
    after = jnp.array([SWITCHES[k].after == "high" for k in SWITCH_KINDS])

    def policy(kind_index, key, state, params, agent):
        benevolent = jnp.where(
            state.t < switch_step, before[kind_index], after[kind_index]
        )
        return jnp.where(
            benevolent, hi(key, state, params, agent), lo(key, state, params, agent)
        ).astype(jnp.int32)

    return policy


def switching_policy(
    kind: str, switch_step, high: str = "pass_lettuce", low: str = SWITCH_LOW
) -> Policy:
    """``policy(key, state, params, agent)``: a partner whose benevolence is
    SWITCHES[kind].before until ``state.t`` reaches ``switch_step``, then .after."""
    if kind not in SWITCHES:
        raise ValueError(
            f"unknown switching kind {kind!r}; known: {', '.join(SWITCH_KINDS)}"
        )
    table, index = switching_table(switch_step, high, low), SWITCH_KINDS.index(kind)

    def policy(key, state, params, agent):
        return table(index, key, state, params, agent)

    policy.__name__ = f"switch_{kind}"
    return policy
