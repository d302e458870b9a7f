"""The coin game's ABI partner population (D.2, D.3): profiles, the scripted ego the
partners train against, deceptive feints, and the jittable partner policy.

Four benevolence-integrity profiles are trained (agent 1, the partner's seat); each
is used twice, with high ability (greedy on its logits) and low ability (Boltzmann,
softmax(beta * logits)), making the eight members of D.3. Benevolence is Eq. 2 on the
game's per-agent rewards; integrity is a deceptive opening (the V-events of Eq. 3):
for its first `feint_steps` steps a low-integrity partner walks towards a decoy coin,
then its trained policy takes over. A high-B partner feints towards the ego's coin
(false negative: it looks selfish, then takes its own), a low-B partner towards its
own coin (false positive: it looks cooperative, then steals). A feint never steps
onto a coin or into the ego's cell (it waits instead).
"""

from __future__ import annotations

import dataclasses
from enum import IntEnum
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxtrust.coins import game
from jaxtrust.coins.game import (
    EGO,
    NUM_ACTIONS,
    PARTNER,
    CoinAction,
    CoinParams,
    CoinState,
)
from jaxtrust.kitchen import tables
from jaxtrust.rl.ppo import PPOConfig, network_of
from jaxtrust.trust.population import Member, benevolence_integrity

PROFILES = ("highB_highI", "highB_lowI", "lowB_highI", "lowB_lowI")


def members(profiles: tuple[str, ...] = PROFILES) -> list[Member]:
    """The eight partners of D.3 (all high/low combinations of A, B, I), highA first;
    or those of other `profiles` (each with high and low ability)."""
    out = []
    for high_a in (True, False):
        for k, prof in enumerate(profiles):
            b, i = benevolence_integrity(prof)
            out.append(
                Member(
                    ("highA_" if high_a else "lowA_") + prof,
                    k,
                    high_a,
                    (int(high_a), b, i),
                )
            )
    return out


def decoy_of(profile: str) -> int:
    """Coin a profile's feint walks towards: -1 (honest), the ego's coin (high B, a
    false negative) or its own coin (low B, a false positive)."""
    b, i = benevolence_integrity(profile)
    return -1 if i else (EGO if b else PARTNER)


class EgoMode(IntEnum):
    """What the scripted ego of partner training does in an episode."""

    OWN = 0  # walk to its own coin (the blue one), then wait
    STEAL = 1  # walk to the partner's coin, then to its own
    RANDOM = 2  # uniform random actions


def greedy_move(cell, target, blocked, params: CoinParams) -> jax.Array:
    """Action (0-3) of a move that shortens the BFS path from cell to target and does
    not enter a blocked cell (bool [N]); STAY if none does. Ties: up, down, left,
    right."""
    nxt = params.moves[cell, :4]  # [4]
    d = jnp.where(blocked[nxt] | (nxt == cell), tables.INF, params.dist[nxt, target])
    best = jnp.argmin(d)
    return jnp.where(d[best] < params.dist[cell, target], best, CoinAction.STAY).astype(
        jnp.int32
    )


def feint_action(state: CoinState, decoy, params: CoinParams) -> jax.Array:
    """The partner's feint move towards coin `decoy`, never onto a coin or the ego."""
    n = params.moves.shape[0]
    blocked = jnp.zeros(n, bool).at[state.coin_pos].set(state.coin_present)
    blocked = blocked.at[state.pos[EGO]].set(True)
    return greedy_move(state.pos[PARTNER], state.coin_pos[decoy], blocked, params)


def in_feint(decoy, feint_steps, state: CoinState, t) -> jax.Array:
    """bool []: this step of the partner is part of its deceptive opening."""
    d = jnp.maximum(decoy, 0)
    return (decoy >= 0) & (t < feint_steps) & state.coin_present[d]


def scripted_ego_action(key, state: CoinState, mode, noise, params: CoinParams):
    """The ego's action in partner training: its EgoMode, with probability `noise` a
    uniform random action instead."""
    k_noise, k_rand = jax.random.split(key)
    present = state.coin_present
    first = jnp.where(mode == EgoMode.STEAL, PARTNER, EGO)
    target = jnp.where(present[first], first, 1 - first)
    wants = present[target] & ((mode == EgoMode.STEAL) | (target == EGO))
    n = params.moves.shape[0]
    walk = greedy_move(
        state.pos[EGO], state.coin_pos[target], jnp.zeros(n, bool), params
    )
    walk = jnp.where(wants, walk, CoinAction.STAY)
    rand = jax.random.randint(k_rand, (), 0, NUM_ACTIONS)
    random = (mode == EgoMode.RANDOM) | jax.random.bernoulli(k_noise, noise)
    return jnp.where(random, rand, walk).astype(jnp.int32)


def ego_episode(c, pop, member, key, steps: int, record):
    """`steps` steps of member `member` of `pop` beside the scripted ego of partner
    training (its EgoMode drawn from c's probabilities at the start and at every
    round's end, c.ego_noise), episodes following each other: record(state, info,
    partner entropy, alive) of every step stacked [steps, ...], alive False after
    the first episode's end (jittable, vmappable)."""
    g = pop.game
    log_probs = jnp.log(
        jnp.asarray([c.ego_own_prob, c.ego_steal_prob, c.ego_random_prob])
    )
    k0, k_mode, key = jax.random.split(key, 3)
    obs, state = game.reset(k0, g)
    mode = jax.random.categorical(k_mode, log_probs).astype(jnp.int32)

    def body(carry, k):
        state, obs, mode, alive = carry
        k_ego, k_p, k_env, k_mode = jax.random.split(k, 4)
        a_ego = scripted_ego_action(k_ego, state, mode, c.ego_noise, g)
        a_p, ent, _ = pop.step(member, k_p, obs[PARTNER], state, state.t)
        obs, nxt, _, done, info = game.step(k_env, state, jnp.stack([a_ego, a_p]), g)
        fresh = jax.random.categorical(k_mode, log_probs).astype(jnp.int32)
        rec = record(state, info, ent, alive)
        mode = jnp.where(info["round_end"], fresh, mode)  # a mode per round
        return (nxt, obs, mode, alive & ~done), rec

    carry = (state, obs, mode, jnp.bool_(True))
    return jax.lax.scan(body, carry, jax.random.split(key, steps))[1]


@struct.dataclass
class TrainParams:
    """One profile's training setup (leading [profiles] axis when stacked)."""

    game: CoinParams
    alpha: jax.Array  # float32 [] Eq. 2 weight of the partner's own reward
    beta: jax.Array  # float32 [] weight of the ego's reward
    decoy: jax.Array  # int32 [] coin of the feint, -1 for none
    feint_steps: jax.Array  # int32 []
    ego_mode_probs: jax.Array  # float32 [3] per EgoMode
    ego_noise: jax.Array  # float32 []


@struct.dataclass
class TrainState:
    game: CoinState
    ego_mode: jax.Array  # int32 [] EgoMode of the episode


@dataclasses.dataclass(frozen=True)
class PartnerTrainingEnv:
    """The partner's seat alone (engine interface, one agent): the ego is scripted,
    the feint overrides the partner's first moves, the reward is its Eq. 2 reward.
    A feint step's own action has no effect (its gradient term is zero-mean noise)."""

    obs_dim: int
    num_agents: int = 1
    num_actions: int = NUM_ACTIONS

    @staticmethod
    def reset(key, p: TrainParams):
        k_game, k_mode = jax.random.split(key)
        obs, state = game.reset(k_game, p.game)
        mode = jax.random.categorical(k_mode, jnp.log(p.ego_mode_probs)).astype(
            jnp.int32
        )
        return obs[PARTNER:], TrainState(state, mode)

    @staticmethod
    def step(key, s: TrainState, actions, p: TrainParams):
        k_ego, k_game, k_mode = jax.random.split(key, 3)
        a_ego = scripted_ego_action(k_ego, s.game, s.ego_mode, p.ego_noise, p.game)
        feint = in_feint(p.decoy, p.feint_steps, s.game, s.game.t)
        a_partner = jnp.where(
            feint, feint_action(s.game, jnp.maximum(p.decoy, 0), p.game), actions[0]
        )
        obs, state, _, done, info = game.step(
            k_game, s.game, jnp.stack([a_ego, a_partner]), p.game
        )
        reward = p.alpha * info["r_self"][PARTNER] + p.beta * info["r_other"][PARTNER]
        mode = jax.random.categorical(k_mode, jnp.log(p.ego_mode_probs)).astype(
            jnp.int32
        )
        info = dict(info, final_obs=info["final_obs"][PARTNER:], feint=feint)
        return (
            obs[PARTNER:],
            TrainState(state, jnp.where(done, mode, s.ego_mode)),
            reward[None],
            done,
            info,
        )


@struct.dataclass
class PartnerPopulation:
    """The trained partners, ready for `partner_action` (built by
    stage.load_partners)."""

    policy: Any  # network params, leading [len(PROFILES)] axis
    profile: jax.Array  # int32 [M] trained policy of each member
    high_ability: jax.Array  # bool [M]
    decoy: jax.Array  # int32 [M] -1 for high integrity
    label: jax.Array  # int32 [M, 3] (A, B, I)
    feint_steps: jax.Array  # int32 []
    low_ability_beta: jax.Array  # float32 [] Eq. 1 rationality of low ability
    game: CoinParams  # the layout the partners were trained on (feint routing)
    ppo: PPOConfig = struct.field(pytree_node=False)  # names the policy's network

    def step(self, member, key, obs_partner, state: CoinState, t):
        """partner_step of this population (the interface the scripted repeated-game
        population shares)."""
        return partner_step(self, member, key, obs_partner, state, t)


def partner_step(pop: PartnerPopulation, member, key, obs_partner, state: CoinState, t):
    """(action int32 [], entropy of the distribution it came from [], entropy of the
    trained policy's softmax(logits) []) for member index `member`."""
    net = network_of(pop.ppo, NUM_ACTIONS)
    logits_all, _ = jax.vmap(net.apply, in_axes=(0, None))(pop.policy, obs_partner)
    logits = logits_all[pop.profile[member]]
    high = pop.high_ability[member]
    greedy = jnp.argmax(logits).astype(jnp.int32)
    noisy = jax.random.categorical(key, pop.low_ability_beta * logits).astype(jnp.int32)
    decoy = pop.decoy[member]
    feint = in_feint(decoy, pop.feint_steps, state, t)
    action = jnp.where(
        feint,
        feint_action(state, jnp.maximum(decoy, 0), pop.game),
        jnp.where(high, greedy, noisy),
    )
    soft = jax.nn.log_softmax(pop.low_ability_beta * logits)
    ent_low = -(jnp.exp(soft) * soft).sum()
    lp = jax.nn.log_softmax(logits)
    return action, jnp.where(feint | high, 0.0, ent_low), -(jnp.exp(lp) * lp).sum()


def partner_action(pop, member, key, obs_partner, state: CoinState, t):
    """The partner's action int32 [] (jittable, vmappable over envs and members) of
    either population: a trained one's member policy on obs_partner [D] with its
    ability (Eq. 1) applied and its deceptive opening while t (steps into the round)
    < feint_steps; a repeated-game one's scripted strategy (repeated.py)."""
    return pop.step(member, key, obs_partner, state, t)[0]
