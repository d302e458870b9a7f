"""The coin game in co-play (D.3): the engine's PoolEnv with the coin game plugged in.

The learner (the ego, seat 0) plays beside a member of the trained ABI population
(seat 1, ``PopulationPartners``: its policy with ability and feint applied). A member
stays for ``partner_switch_episodes`` = 5 episodes in a row, then a new one is drawn
uniformly (D.3); the trust belief is carried across those five episodes and reset at
the switch. The belief is updated at every step (the coin game has no put-down: each
step's move is the partner's evidence), from its last ``belief_window`` = 10 feature
rows (D.3: "the most recent 10-step observation history"), which may span the end of
one episode and the start of the next with the same partner.

The ego's reward is Eq. 2 with its own weights (CoinRunConfig.ego_weights: 1, 1 is the
team reward of D.3, 1, 0 its own reward, the repeated game's default). ``play`` is
the evaluation rollout: fixed learners against fixed members, blocks of five episodes
with the belief carried as in training.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp

from jaxtrust.coins import game, infer, population, stage
from jaxtrust.coins.game import EGO, PARTNER
from jaxtrust.rl import coplay
from jaxtrust.rl.coplay import PoolEnv, PoolParams
from jaxtrust.trust import belief as online_belief

# the records that play also gives per round (``rounds/NAME``) with several rounds
ROUND_KEYS = ("ego", "team", "ego_own", "ego_stole", "partner_own", "partner_stole")


def coin_game(params: game.CoinParams, row) -> coplay.Game:
    """The coin game as a PoolEnv game: the belief's row (`row(info)`,
    stage.belief_row), a belief update at every step, team reward and coin events
    passed on."""
    return coplay.Game(
        game.reset,
        game.step,
        game.obs_dim(params),
        game.NUM_ACTIONS,
        features=row,
        update=lambda info: jnp.bool_(True),
        extra=("team_reward", "r_self", "own_coin", "stole", "round"),
    )


class PopulationPartners:
    """Pool members that are the coin population (``PoolParams.pool`` holds the
    PartnerPopulation: trained policy, ability (Eq. 1) and deceptive opening; or the
    repeated game's RepeatedPopulation of scripted strategies)."""

    def __call__(self, key, state: coplay.PoolState, params: PoolParams) -> jax.Array:
        return population.partner_action(
            params.pool, state.member, key, state.partner_obs, state.env, state.env.t
        )


def ego_params(cfg, g: game.CoinParams) -> game.CoinParams:
    """The game with the ego's Eq. 2 weights (the partner's reward is not used)."""
    alpha, beta = cfg.ego_weights
    return g.replace(
        alpha=jnp.asarray([alpha, 1.0], jnp.float32),
        beta=jnp.asarray([beta, 1.0], jnp.float32),
    )


def belief_hooks(cfg) -> coplay.Belief:
    """The online belief over the partner's 4-number rows, updated at every step.

    Every env updates at every step, so online_belief.step_one (under vmap: the model on
    every env, nothing skipped) is the right form; belief_step's sparse rule would only
    add its gather and loop (measured 1.2 against 0.8 ms per step of 128 envs)."""
    icfg = cfg.inference
    return coplay.Belief(
        init=lambda: online_belief.init_belief(icfg, cfg.coins.belief_features),
        step=lambda m, b, f, p: online_belief.step_one(m, b, f, p, icfg),
        signals=lambda b: online_belief.signals_of(b, icfg),
    )


def env_of(cfg, with_belief: bool) -> PoolEnv:
    """The co-play environment's structure (no arrays): the coin game of cfg's layout,
    the population's partners, the belief hooks if `with_belief`, D.3's switching."""
    g = stage.game_params(cfg.coins)
    return PoolEnv(
        PopulationPartners(),
        belief_hooks(cfg) if with_belief else None,
        game=coin_game(g, stage.belief_row(cfg)),
        switch_episodes=cfg.coins.partner_switch_episodes,
    )


def make_env(cfg, pop, model=None) -> tuple[PoolEnv, PoolParams]:
    """The co-play environment with population `pop` (either kind); with a belief
    `model` (Beta parameters) the ego reads the six ABI signals (TrustPOMDP)."""
    ms = stage.members(cfg)
    params = PoolParams(
        env=ego_params(cfg, pop.game),
        pool=pop,
        net_index=pop.profile,
        greedy=pop.high_ability,
        beta=jnp.full((len(ms),), pop.low_ability_beta, jnp.float32),
        probs=jnp.full((len(ms),), 1.0 / len(ms), jnp.float32),
        model=jnp.zeros(()) if model is None else model,
    )
    return env_of(cfg, model is not None), params


def coin_env(cfg, run_dir: Path, with_belief: bool) -> tuple[PoolEnv, PoolParams]:
    """make_env for trustor.build: the population (and belief model) of `run_dir`."""
    pop = stage.load_partners(cfg, run_dir)
    return make_env(cfg, pop, infer.load(cfg, run_dir) if with_belief else None)


def play(
    env: PoolEnv,
    apply_fn,
    agent_params,
    params: PoolParams,
    key,
    members: jax.Array,
    episodes: int,
    greedy: bool = True,
    max_steps: int | None = None,
) -> dict:
    """Each entry of `members` plays `episodes` episodes in a row beside the learner
    (one env each; the belief carried across them as in training; at most
    episodes * max_steps steps, which always holds them). `max_steps` (default: the
    params', which must then be concrete) is an episode's step limit (all rounds).

    Returns per episode [N, episodes]: ``team`` (team return), ``ego`` (the ego's own
    return: its Table 7 rewards, step costs and time-outs), ``steps``, ``ego_own``,
    ``ego_stole``, ``partner_own``, ``partner_stole`` (coins taken: 0 or 1 a round,
    summed over the rounds), and ``signals`` [N, episodes, 6], the mean ABI signals
    the learner saw during the episode (0.5 and 0 without a belief). With several
    rounds also ``rounds/NAME`` [N, episodes, R] of ego, team and the four coin counts
    per round.
    """
    rounds = params.env.rounds
    horizon = params.env.max_steps * rounds if max_steps is None else max_steps
    steps = episodes * int(horizon)

    def trace(state, new, act, reward, done, info):
        per_step = {
            "team": info["team_reward"],
            "ego": info["r_self"][:, EGO],
            "steps": jnp.ones_like(done),
            "ego_own": info["own_coin"][:, EGO],
            "ego_stole": info["stole"][:, EGO],
            "partner_own": info["own_coin"][:, PARTNER],
            "partner_stole": info["stole"][:, PARTNER],
        }
        return (
            {k: v.astype(jnp.float32) for k, v in per_step.items()},
            state.signals,
            done,
            info["round"],
        )

    _, (rec, seen, done, rnd) = coplay.rollout(
        env,
        apply_fn,
        agent_params,
        params,
        key,
        members,
        greedy=greedy,
        steps=steps,
        trace=trace,
    )
    index = jnp.cumsum(done, 1) - done  # [N, T] the episode each step belongs to
    onehot = jax.nn.one_hot(index, episodes, dtype=jnp.float32)  # [N, T, K]; later: 0
    out = {k: jnp.einsum("nt,ntk->nk", v, onehot) for k, v in rec.items()}
    out["signals"] = (
        jnp.einsum("nts,ntk->nks", seen, onehot)
        / jnp.maximum(out["steps"], 1.0)[..., None]
    )
    if rounds > 1:
        by_round = jax.nn.one_hot(rnd, rounds, dtype=jnp.float32)  # [N, T, R]
        for k in ROUND_KEYS:
            out[f"rounds/{k}"] = jnp.einsum("nt,ntk,ntr->nkr", rec[k], onehot, by_round)
    return out
