"""The repeated coin game's partners: scripted strategies with memory of the episode.

With ``coins.rounds = R > 1`` an episode is R rounds of the coin game (game.py) and
the dilemma is repeated: the partner remembers what the ego did in earlier rounds
(the game state's ``stole_last`` / ``stole_ever``). Four strategies, each with high
ability (greedy moves) and low ability (Boltzmann over move values, Eq. 1), make the
eight members; their (A, B, I) labels feed the inference model as the one-shot
population's do:

    highB_highI_tft       takes its own coin; in the round after the ego stole, it
                          steals (tit-for-tat)
    highB_highI_grim      takes its own coin until the ego first steals, then steals
                          in every later round of the episode (grim trigger)
    lowB_highI_thief      races for the ego's coin every round
    lowB_lowI_deceiver    plays tit-for-tat for its first k rounds (k drawn per
                          episode, uniform in [deceiver_k_min, deceiver_k_max]), then
                          steals in every round: it looks benevolent, then is not

A stealing partner walks to the ego's coin, then to its own; a cooperating one to its
own coin only (it never takes the ego's coin in that round), and waits once there is
nothing left for it. The one-shot game's B-high, I-low profile (a feint towards the
ego's coin, then its own) has no member here: every deceiver of the repeated game
turns from good to bad.

Low ability: the partner's value of each of the five actions is ``-logit_scale`` times
the BFS moves from the cell it leads to to the target (waiting, without a target:
``logit_scale`` for STAY, 0 otherwise); the action is drawn from
softmax(low_ability_beta * values).
"""

from __future__ import annotations

from enum import IntEnum

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxtrust.coins import game, population
from jaxtrust.coins.game import EGO, PARTNER, CoinAction, CoinParams, CoinState
from jaxtrust.coins.population import greedy_move
from jaxtrust.rl.losses import categorical_entropy
from jaxtrust.trust.population import Member


class Strategy(IntEnum):
    TIT_FOR_TAT = 0
    GRIM = 1
    THIEF = 2
    DECEIVER = 3


PROFILES = (
    "highB_highI_tft",
    "highB_highI_grim",
    "lowB_highI_thief",
    "lowB_lowI_deceiver",
)


def members() -> list[Member]:
    """The eight partners of the repeated game (each strategy with high and low
    ability), highA first; ``profile`` is the Strategy."""
    return population.members(PROFILES)


@struct.dataclass
class RepeatedPopulation:
    """The scripted partners, ready for ``step`` (built by stage.load_partners)."""

    profile: jax.Array  # int32 [M] Strategy of each member
    high_ability: jax.Array  # bool [M]
    label: jax.Array  # int32 [M, 3] (A, B, I)
    low_ability_beta: jax.Array  # float32 [] Eq. 1 rationality of low ability
    logit_scale: jax.Array  # float32 [] value of one BFS move
    k_min: jax.Array  # int32 [] the deceiver's honest rounds: least
    k_max: jax.Array  # int32 [] and most
    game: CoinParams

    def step(self, member, key, obs_partner, state: CoinState, t):
        """(action int32 [], entropy of the distribution it came from [], entropy of
        the values' softmax []) of member index `member` (jittable, vmappable)."""
        del obs_partner, t  # scripted: it reads the state and the episode's history
        return partner_step(self, member, key, state)


def deceiver_k(pop: RepeatedPopulation, state: CoinState) -> jax.Array:
    """int32 []: the deceiver's honest rounds in this episode, from its draw."""
    span = pop.k_max - pop.k_min + 1
    return pop.k_min + jnp.minimum((state.draw * span).astype(jnp.int32), span - 1)


def steals(strategy, state: CoinState, k) -> jax.Array:
    """bool []: a partner of `strategy` goes for the ego's coin in this round."""
    tft = state.stole_last[EGO]
    return jnp.select(
        [
            strategy == Strategy.TIT_FOR_TAT,
            strategy == Strategy.GRIM,
            strategy == Strategy.THIEF,
        ],
        [tft, state.stole_ever[EGO], jnp.bool_(True)],
        (state.round >= k) | tft,  # the deceiver
    )


def target(strategy, state: CoinState, k):
    """(coin the partner walks to int32 [], whether it has one bool [])."""
    present = state.coin_present
    theft = steals(strategy, state, k) & present[EGO]
    coin = jnp.where(theft, EGO, PARTNER)
    return coin, theft | present[PARTNER]


def partner_step(pop: RepeatedPopulation, member, key, state: CoinState):
    """See RepeatedPopulation.step."""
    g = pop.game
    coin, has = target(pop.profile[member], state, deceiver_k(pop, state))
    goal = state.coin_pos[coin]
    cell = state.pos[PARTNER]
    n = g.moves.shape[0]
    greedy = greedy_move(cell, goal, jnp.zeros(n, bool), g)
    greedy = jnp.where(has, greedy, CoinAction.STAY).astype(jnp.int32)
    moves = g.dist[g.moves[cell], goal].astype(jnp.float32)  # [5]
    stay = (jnp.arange(5) == CoinAction.STAY).astype(jnp.float32)
    values = pop.logit_scale * jnp.where(has, -moves, stay)
    logits = pop.low_ability_beta * values
    noisy = jax.random.categorical(key, logits).astype(jnp.int32)
    high = pop.high_ability[member]
    return (
        jnp.where(high, greedy, noisy),
        jnp.where(high, 0.0, categorical_entropy(logits)),
        categorical_entropy(values),
    )


TRAIT_COLUMNS = (
    "label_ABI",
    "steals_round_1",
    "steals_after_ego_theft",
    "steals_after_clean_rounds",
    "first_clean_theft_round",
    "own_coin_per_round",
    "entropy",
    "partner_return",
    "team_return",
    "episode_steps",
)


def rollout(cfg, pop: RepeatedPopulation, episodes: int, seed: int = 1) -> dict:
    """Every member plays `episodes` episodes beside the scripted ego of partner
    training (population.ego_episode): per-step records [M, episodes, T] of the
    round, the thefts and own coins [.., 2] per agent, the agents' own rewards [.., 2]
    and the partner's entropy, while the episode lasts; one jitted program."""
    params = pop.game
    steps = params.rounds * int(params.max_steps)

    def record(state, info, ent, alive):
        return dict(
            alive=alive,
            round=info["round"],
            stole=info["stole"] & alive,
            own=info["own_coin"] & alive,
            r_self=info["r_self"] * alive,
            ent=ent,
        )

    def episode(m, key):
        return population.ego_episode(cfg, pop, m, key, steps, record)

    n = pop.profile.shape[0]
    keys = jax.random.split(jax.random.key(seed), (n, episodes))
    run = jax.jit(jax.vmap(jax.vmap(episode, in_axes=(None, 0))))
    return jax.device_get(run(jnp.arange(n), keys))


def per_round(rec: dict, rounds: int) -> dict:
    """Per episode and round [M, E, R] from rollout's step records: the ego's and the
    partner's thefts and own coins (0/1)."""
    onehot = np.eye(rounds, dtype=np.float64)[np.minimum(rec["round"], rounds - 1)]
    onehot = onehot * rec["alive"][..., None]  # [M, E, T, R]
    out = {}
    for key, agent in (
        ("ego_stole", EGO),
        ("partner_stole", PARTNER),
        ("ego_own", EGO),
        ("partner_own", PARTNER),
    ):
        src = rec["stole" if key.endswith("stole") else "own"][..., agent]
        out[key] = np.einsum("met,metr->mer", src.astype(np.float64), onehot)
    return out


def trait_check(cfg, pop: RepeatedPopulation, episodes: int | None = None, seed=1):
    """Per member, beside the scripted ego: how often it steals in the first round,
    in a round after the ego stole (the round before), and in a round before which
    the ego had not stolen; the round (1-based) of its first such theft (thieves 1,
    deceivers k + 1 where the ego stayed clean that long); its own coins per round;
    entropy; its own and the team's return per episode."""
    episodes = episodes or cfg.eval_episodes
    rounds = pop.game.rounds
    rec = rollout(cfg, pop, episodes, seed)
    r = per_round(rec, rounds)
    ego, theft = r["ego_stole"] > 0, r["partner_stole"] > 0  # [M, E, R]
    before = np.zeros_like(ego)
    before[..., 1:] = ego[..., :-1]
    clean = np.cumsum(ego, -1) - ego == 0  # the ego had not stolen before the round
    first_clean = np.where(theft & clean, np.arange(rounds), rounds).min(-1)  # [M, E]

    def share(mask, sel):
        return round(float(mask[sel].mean()), 3) if sel.any() else None

    rows = []
    alive = rec["alive"]
    for k, m in enumerate(members()):
        hit = first_clean[k] < rounds
        rows.append(
            {
                "name": m.name,
                "label_ABI": list(m.label),
                "steals_round_1": round(float(theft[k, :, 0].mean()), 3),
                "steals_after_ego_theft": share(theft[k], before[k]),
                "steals_after_clean_rounds": share(theft[k], clean[k]),
                "first_clean_theft_round": (
                    round(float(first_clean[k][hit].mean()) + 1, 2)
                    if hit.any()
                    else None
                ),
                "own_coin_per_round": round(float(r["partner_own"][k].mean()), 3),
                "entropy": round(
                    float((rec["ent"][k] * alive[k]).sum() / alive[k].sum()), 3
                ),
                "team_return": round(float(rec["r_self"][k].sum((-1, -2)).mean()), 3),
                "partner_return": round(
                    float(rec["r_self"][k, ..., PARTNER].sum(-1).mean()), 3
                ),
                "episode_steps": round(float(alive[k].sum(-1).mean()), 2),
            }
        )
    return rows


class Reference(IntEnum):
    """Scripted egos that show what each partner allows (the report's reference)."""

    OWN = 0  # walk to its own coin every round
    STEAL = 1  # the partner's coin, then its own, every round
    REACTIVE = 2  # wait a step; steal back if the partner heads for the ego's coin
    REACTIVE_LAST = 3  # REACTIVE, and steal in the last round


def reference_action(kind, state: CoinState, params: CoinParams) -> jax.Array:
    """The reference ego's action (fixed starts: "heads for the ego's coin" is "is
    nearer to it than at the round's start", or has taken it this round)."""
    present = state.coin_present
    start = params.dist[params.starts[PARTNER], state.coin_pos[EGO]]
    nearer = params.dist[state.pos[PARTNER], state.coin_pos[EGO]] < start
    thief = state.stole[PARTNER] | (present[EGO] & nearer)
    last = state.round >= params.rounds - 1
    steal = (
        (kind == Reference.STEAL)
        | (kind == Reference.REACTIVE_LAST) & last
        | (kind >= Reference.REACTIVE) & thief
    )
    wait = (kind >= Reference.REACTIVE) & (state.t == 0) & ~steal
    coin = jnp.where(steal & present[PARTNER], PARTNER, EGO)
    n = params.moves.shape[0]
    walk = greedy_move(state.pos[EGO], state.coin_pos[coin], jnp.zeros(n, bool), params)
    walk = jnp.where(present[coin], walk, CoinAction.STAY)
    return jnp.where(wait, CoinAction.STAY, walk).astype(jnp.int32)


def reference_returns(pop: RepeatedPopulation, episodes: int, seed: int = 3) -> dict:
    """{Reference name: [M] the ego's mean own return per episode} of each reference
    ego beside each member, `episodes` episodes each (one jitted program)."""
    params = pop.game
    steps = params.rounds * int(params.max_steps)

    def episode(kind, m, key):
        k0, key = jax.random.split(key)
        obs, state = game.reset(k0, params)

        def body(carry, k):
            state, obs, alive, ret = carry
            k_p, k_env = jax.random.split(k)
            a_ego = reference_action(kind, state, params)
            a_p = pop.step(m, k_p, obs[PARTNER], state, state.t)[0]
            obs, nxt, _, done, info = game.step(
                k_env, state, jnp.stack([a_ego, a_p]), params
            )
            ret = ret + alive * info["r_self"][EGO]
            return (nxt, obs, alive & ~done, ret), None

        carry = (state, obs, jnp.bool_(True), jnp.float32(0.0))
        return jax.lax.scan(body, carry, jax.random.split(key, steps))[0][3]

    kinds = jnp.arange(len(Reference))
    n = pop.profile.shape[0]
    keys = jax.random.split(jax.random.key(seed), (len(Reference), n, episodes))
    run = jax.vmap(
        jax.vmap(jax.vmap(episode, (None, None, 0)), (None, 0, 0)), (0, None, 0)
    )
    ret = np.asarray(jax.jit(run)(kinds, jnp.arange(n), keys)).mean(-1)
    return {r.name.lower(): ret[r].tolist() for r in Reference}
