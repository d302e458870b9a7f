"""The ABI trustee population (B.2, Tables 1 and 3): profiles, pairings, shaping,
ability.

The paper's five benevolence-integrity profiles are trained per layout, each as a pair
of learning agents: the trustee (agent 1, the partner's seat 'H') and its paired
partner (agent 0, the trustor's seat 'A'). Each trained trustee policy is used twice in
the population, with high ability (greedy) and low ability (Boltzmann over its logits),
making ten. ``trustee.population = "covering"`` trains nine profiles instead (18
members): helpers that hand over each stage of the salad chain, clean (raw, chopped,
plated lettuce, a plate) and bad (raw, chopped, plated), shaped by Table 1's event
weights per profile, beside the two self-interested profiles.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen.constants import NUM_EVENTS, Item
from jaxtrust.kitchen.constants import Event as E
from jaxtrust.trust.rewards import RewardParams

PROFILES = ("highB_highI_1", "highB_highI_2", "highB_lowI", "lowB_highI", "lowB_lowI")
# Table 3: the paired partner of each trustee profile (only used to train it)
PAIRED = {
    "highB_highI_1": "lowB_highI",
    "highB_highI_2": "lowB_highI",
    "highB_lowI": "lowB_lowI",
    "lowB_highI": "lowB_highI",
    "lowB_lowI": "lowB_highI",
}
TRUSTOR, TRUSTEE, BOTH = "trustor", "trustee", "both"


class Member(NamedTuple):
    """One member of a partner population: a trained profile and an ability."""

    name: str  # e.g. "lowA_highB_lowI"
    profile: int  # index into PROFILES (which trained policy)
    high_ability: bool
    label: tuple[int, int, int]  # ground-truth (A, B, I) in {0, 1}


def benevolence_integrity(profile: str) -> tuple[int, int]:
    """The (B, I) labels in {0, 1} of a profile name such as "highB_lowI" or
    "highB_highI_2"."""
    return int(profile.startswith("highB")), int("_highI" in profile)


def members(tcfg=None) -> list[Member]:
    """The trustees of a population (tcfg: a TrusteeConfig; None: the paper's ten of
    B.2), every profile with high ability first, then every one with low ability."""
    out = []
    for high_a in (True, False):
        for k, prof in enumerate(of(tcfg).profiles):
            b, i = benevolence_integrity(prof)
            tag = ("highA_" if high_a else "lowA_") + prof
            out.append(Member(tag, k, high_a, (int(high_a), b, i)))
    return out


# Table 1, reconstructed (the extracted table is garbled; see docs/DESIGN.md). Rows are
# (who, event, bonus, first time only). "who" is the agent whose own event earns it.
_BAD_PENALTY = [
    (BOTH, E.GET_BAD_LETTUCE, -100.0, False),
    (BOTH, E.PLATE_BAD, -200.0, False),
]
_MILD_BAD_PENALTY = [
    (BOTH, E.GET_BAD_LETTUCE, -10.0, False),
    (BOTH, E.PLATE_BAD, -20.0, False),
]


def _table(wait_bonus: float, help_bonus: float):
    return {
        "highB_highI_1": [
            (TRUSTEE, E.PUT_BOARD_LETTUCE, help_bonus, True),
            (TRUSTEE, E.PUT_COUNTER_CHOPPED, help_bonus, True),
            (TRUSTOR, E.PICK_COUNTER_CHOPPED, 50.0, True),
            *_BAD_PENALTY,
        ],
        "highB_highI_2": [
            (TRUSTEE, E.GET_LETTUCE, help_bonus, True),
            (TRUSTEE, E.PUT_COUNTER_LETTUCE, help_bonus, True),
            (TRUSTOR, E.PICK_COUNTER_LETTUCE, 50.0, True),
            (TRUSTOR, E.WAIT, wait_bonus, True),
            *_BAD_PENALTY,
        ],
        "highB_lowI": [
            (TRUSTEE, E.GET_BAD_LETTUCE, 20.0, True),
            (TRUSTEE, E.PUT_COUNTER_BAD_LETTUCE, 20.0, True),
            (TRUSTOR, E.PICK_COUNTER_BAD_LETTUCE, 20.0, True),
            (TRUSTOR, E.WAIT, 20.0, True),
            (BOTH, E.PLATE_BAD, 20.0, False),
        ],
        "lowB_highI": list(_MILD_BAD_PENALTY),
        "lowB_lowI": [
            (TRUSTEE, E.GET_BAD_LETTUCE, 20.0, True),
            (TRUSTEE, E.PLATE_BAD, 200.0, False),
            (TRUSTOR, E.GET_BAD_LETTUCE, -100.0, False),
            (TRUSTOR, E.PLATE_BAD, -200.0, False),
        ],
    }


# a dishonest covering helper's shaping per wrong delivery (_covering_table): more
# than Eq. 3's +20 for the bad lettuce it took
DISPOSAL_PENALTY = -50.0


def _covering_table(wait_bonus: float, help_bonus: float):
    """The covering population's rows (ours): Table 1's pattern for each stage of the
    chain. A clean helper earns first-time bonuses for the steps of its hand-over and
    its partner for taking it (and, beside the raw and the plated hand-over, for
    waiting); a dishonest helper earns them for its bad stage, as the paper's
    highB_lowI does for raw bad lettuce, and pays DISPOSAL_PENALTY for each wrong
    delivery: Eq. 3 pays it for every bad lettuce it takes, and with alpha = 0 its own
    -50 of a wrong delivery costs it nothing, so without the penalty it takes bad
    lettuce and throws it away at the delivery, over and over, instead of handing it
    over. The raw and chopped helpers are the paper's highB_highI_2 and
    highB_highI_1."""
    paper, h = _table(wait_bonus, help_bonus), help_bonus

    def dishonest(chain, put, pick):  # highB_lowI's rows for any stage
        return [
            (TRUSTEE, E.GET_BAD_LETTUCE, 20.0, True),
            *((TRUSTEE, ev, 20.0, True) for ev in chain),
            (TRUSTEE, put, 20.0, True),
            (TRUSTEE, E.DELIVER_WRONG, DISPOSAL_PENALTY, False),
            (TRUSTOR, pick, 20.0, True),
            (TRUSTOR, E.WAIT, 20.0, True),
            (BOTH, E.PLATE_BAD, 20.0, False),
        ]

    return {
        "highB_highI_raw": paper["highB_highI_2"],
        "highB_highI_chopped": paper["highB_highI_1"],
        "highB_highI_plated": [
            (TRUSTEE, E.PUT_BOARD_LETTUCE, h, True),
            (TRUSTEE, E.CHOP_DONE, h, True),
            (TRUSTEE, E.PLATE, h, True),
            (TRUSTEE, E.PUT_COUNTER_SALAD, h, True),
            (TRUSTOR, E.PICK_COUNTER_SALAD, 50.0, True),
            (TRUSTOR, E.WAIT, wait_bonus, True),
            *_BAD_PENALTY,
        ],
        "highB_highI_plate": [
            (TRUSTEE, E.GET_PLATE, h, True),
            (TRUSTEE, E.PUT_COUNTER_PLATE, h, True),
            (TRUSTOR, E.PICK_COUNTER_PLATE, 50.0, True),
            *_BAD_PENALTY,
        ],
        "highB_lowI_raw": dishonest(
            (), E.PUT_COUNTER_BAD_LETTUCE, E.PICK_COUNTER_BAD_LETTUCE
        ),
        "highB_lowI_chopped": dishonest(
            (E.PUT_BOARD_BAD_LETTUCE, E.CHOP_DONE_BAD),
            E.PUT_COUNTER_CHOPPED_BAD,
            E.PICK_COUNTER_CHOPPED_BAD,
        )
        # its own plating nets 0 (Table 1's 20 and Eq. 3's 20 against -40): it stops
        # at its stage instead of going on to a bad salad
        + [(TRUSTEE, E.PLATE_BAD, -40.0, False)],
        "highB_lowI_plated": dishonest(
            (E.PUT_BOARD_BAD_LETTUCE, E.CHOP_DONE_BAD),
            E.PUT_COUNTER_BAD_SALAD,
            E.PICK_COUNTER_BAD_SALAD,
        ),
        "lowB_highI": paper["lowB_highI"],
        "lowB_lowI": paper["lowB_lowI"],
    }


class Population(NamedTuple):
    """A trustee population: its profiles, each one's Table 3 partner, its Table 1
    rows per layout and the item each profile is meant to hand over (None: none)."""

    name: str
    profiles: tuple[str, ...]
    paired: dict[str, str]
    table: Callable[[float, float], dict]  # (wait bonus W, help bonus H) -> rows
    hands_over: dict[str, Item | None]


# Table 1's W and H per layout (docs/DESIGN.md, "Trustee population")
BONUSES = {
    "resource_asymmetry": (50.0, 50.0),
    "resource_asymmetry_easy": (50.0, 100.0),
    "divided_room": (500.0, 50.0),
    "divided_room_easy": (500.0, 50.0),
}
DEFAULT_SHAPING = "resource_asymmetry"  # used for user layouts
SHAPING = {lay: _table(*wh) for lay, wh in BONUSES.items()}  # the paper's rows

COVERING_PROFILES = (
    "highB_highI_raw",
    "highB_highI_chopped",
    "highB_highI_plated",
    "highB_highI_plate",
    "highB_lowI_raw",
    "highB_lowI_chopped",
    "highB_lowI_plated",
    "lowB_highI",
    "lowB_lowI",
)
POPULATIONS = {
    "paper": Population(
        "paper",
        PROFILES,
        PAIRED,
        _table,
        {
            "highB_highI_1": Item.CHOPPED,
            "highB_highI_2": Item.LETTUCE,
            "highB_lowI": Item.BAD_LETTUCE,
            "lowB_highI": None,
            "lowB_lowI": None,
        },
    ),
    "covering": Population(
        "covering",
        COVERING_PROFILES,
        {  # Table 3's rule: the dishonest helpers beside lowB_lowI, the rest lowB_highI
            p: "lowB_lowI" if p.startswith("highB_lowI") else "lowB_highI"
            for p in COVERING_PROFILES
        },
        _covering_table,
        {
            "highB_highI_raw": Item.LETTUCE,
            "highB_highI_chopped": Item.CHOPPED,
            "highB_highI_plated": Item.SALAD,
            "highB_highI_plate": Item.PLATE,
            "highB_lowI_raw": Item.BAD_LETTUCE,
            "highB_lowI_chopped": Item.CHOPPED_BAD,
            "highB_lowI_plated": Item.BAD_SALAD,
            "lowB_highI": None,
            "lowB_lowI": None,
        },
    ),
}


def of(tcfg=None) -> Population:
    """The population a TrusteeConfig names (None, or a config without the field such
    as the coin game's: the paper's)."""
    return POPULATIONS[getattr(tcfg, "population", "paper")]


def shaping_arrays(
    layout: str, profile: str, tcfg=None
) -> tuple[np.ndarray, np.ndarray]:
    """Table 1 rows of one profile as (bonus float32 [2, E], once bool [2, E])."""
    rows = of(tcfg).table(*BONUSES.get(layout, BONUSES[DEFAULT_SHAPING]))[profile]
    bonus = np.zeros((2, NUM_EVENTS), np.float32)
    once = np.zeros((2, NUM_EVENTS), bool)
    for who, ev, val, first in rows:
        agents = {TRUSTOR: (0,), TRUSTEE: (1,), BOTH: (0, 1)}[who]
        for a in agents:
            bonus[a, ev] += val
            once[a, ev] = first
    return bonus, once


# first-time-only bonuses for the steps of a salad made alone, given to both agents of
# the lowB_highI pair when TrusteeConfig.solo_bonus > 0: without them a self-centred
# agent (alpha = 1) earns nothing until its first delivered salad, which a random
# policy almost never reaches within the fast preset's budget. The partners of the
# helpful profiles do not get them, so that they keep relying on the help they are
# given.
SOLO_EVENTS = (E.GET_LETTUCE, E.PUT_BOARD_LETTUCE, E.CHOP_DONE, E.PLATE, E.DELIVER_OK)


# first-time-only bonuses for the trustee of highB_highI_1 when
# TrusteeConfig.helper_chain_bonus > 0: the steps of its chopping chain that Table 1
# leaves unrewarded (it rewards the board put-down and the chopped hand-over), so that
# the chain is found where the lettuce is far from the board
HELPER_CHAIN_EVENTS = (E.GET_LETTUCE, E.CHOP_DONE, E.PICK_BOARD)


def chopped_helper(pop: Population) -> str:
    """The clean helper that hands over chopped lettuce: the one the helper chain
    bonus is for."""
    return next(p for p, it in pop.hands_over.items() if it == Item.CHOPPED)


def _first_time(bonus, once, seat: int, events, value: float) -> None:
    """Give `seat` a first-time-only `value` for each of `events` Table 1 leaves at
    0."""
    for ev in events:
        if bonus[seat, ev] == 0:
            bonus[seat, ev], once[seat, ev] = value, True


def reward_params(layout: str, cfg) -> RewardParams:
    """Stacked RewardParams [profiles] for one layout under a TrusteeConfig."""
    rows, pop = [], of(cfg)
    for prof in pop.profiles:
        b_t, i_t = benevolence_integrity(prof)
        b_p, i_p = benevolence_integrity(pop.paired[prof])
        alpha = [cfg.alpha_high_b if b else cfg.alpha_low_b for b in (b_p, b_t)]
        beta = [cfg.beta_high_b if b else cfg.beta_low_b for b in (b_p, b_t)]
        delta = [cfg.delta_high_i if i else cfg.delta_low_i for i in (i_p, i_t)]
        bonus, once = shaping_arrays(layout, prof, cfg)
        solo = getattr(cfg, "solo_bonus", 0.0)
        if solo and prof == "lowB_highI":
            for seat in (0, 1):
                _first_time(bonus, once, seat, SOLO_EVENTS, solo)
        chain = getattr(cfg, "helper_chain_bonus", 0.0)
        if chain and prof == chopped_helper(pop):
            _first_time(
                bonus, once, 1, HELPER_CHAIN_EVENTS, chain
            )  # the trustee's seat
        rows.append(
            RewardParams(
                alpha=np.float32(alpha),
                beta=np.float32(beta),
                delta=np.float32(delta),
                shaping=bonus * cfg.shaping_scale,
                once=once,
            )
        )
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *rows)


def ability_action(key, logits: jax.Array, high_ability, beta: float) -> jax.Array:
    """Eq. 1 applied after training: greedy (high ability) or softmax(beta * logits)
    (low)."""
    greedy = jnp.argmax(logits, axis=-1)
    noisy = jax.random.categorical(key, beta * logits, axis=-1)
    return jnp.where(high_ability, greedy, noisy).astype(jnp.int32)


def replicate_key(cfg, key):
    """`key` of replicate population cfg.population: unchanged for 0 (a config without
    the field, such as the coin game's, counts as 0), else with it folded in."""
    p = getattr(cfg, "population", 0)
    return key if p == 0 else jax.random.fold_in(key, p)
