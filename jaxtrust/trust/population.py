"""The ABI trustee population (B.2, Tables 1 and 3): profiles, pairings, shaping,
ability.

Five benevolence-integrity profiles are trained per layout, each as a pair of learning
agents: the trustee (agent 1, the partner's seat 'H') and its paired partner (agent 0,
the trustor's seat 'A'). Each trained trustee policy is used twice in the population,
with high ability (greedy) and low ability (Boltzmann over its logits), making ten.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen.constants import NUM_EVENTS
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


def members() -> list[Member]:
    """The ten trustees of B.2, in the paper's order (highA first)."""
    out = []
    for high_a in (True, False):
        for k, prof in enumerate(PROFILES):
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


SHAPING = {
    "resource_asymmetry": _table(wait_bonus=50.0, help_bonus=50.0),
    "resource_asymmetry_easy": _table(wait_bonus=50.0, help_bonus=100.0),
    "divided_room": _table(wait_bonus=500.0, help_bonus=50.0),
    "divided_room_easy": _table(wait_bonus=500.0, help_bonus=50.0),
}
DEFAULT_SHAPING = "resource_asymmetry"  # used for user layouts


def shaping_arrays(layout: str, profile: str) -> tuple[np.ndarray, np.ndarray]:
    """Table 1 rows of one profile as (bonus float32 [2, E], once bool [2, E])."""
    rows = SHAPING.get(layout, SHAPING[DEFAULT_SHAPING])[profile]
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


def _first_time(bonus, once, seat: int, events, value: float) -> None:
    """Give `seat` a first-time-only `value` for each of `events` Table 1 leaves at
    0."""
    for ev in events:
        if bonus[seat, ev] == 0:
            bonus[seat, ev], once[seat, ev] = value, True


def reward_params(layout: str, cfg) -> RewardParams:
    """Stacked RewardParams [len(PROFILES)] for one layout under a TrusteeConfig."""
    rows = []
    for prof in PROFILES:
        b_t, i_t = benevolence_integrity(prof)
        b_p, i_p = benevolence_integrity(PAIRED[prof])
        alpha = [cfg.alpha_high_b if b else cfg.alpha_low_b for b in (b_p, b_t)]
        beta = [cfg.beta_high_b if b else cfg.beta_low_b for b in (b_p, b_t)]
        delta = [cfg.delta_high_i if i else cfg.delta_low_i for i in (i_p, i_t)]
        bonus, once = shaping_arrays(layout, prof)
        solo = getattr(cfg, "solo_bonus", 0.0)
        if solo and prof == "lowB_highI":
            for seat in (0, 1):
                _first_time(bonus, once, seat, SOLO_EVENTS, solo)
        chain = getattr(cfg, "helper_chain_bonus", 0.0)
        if chain and prof == "highB_highI_1":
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
