"""The repeated coin game: rounds, the scripted partners with memory, the ego's reward.

Paper layout (jaxtrust/layouts/coins/paper.txt): each agent is 2 moves from the
other's coin and 8 from its own. The hand-worked payoffs take the step cost out
(step_cost = 0), so that a coin-flip collision in the middle of the grid, which only
costs a step, cannot change them: per round the ego's own reward is +5 for its coin,
+10 for the partner's and -8 when its coin is stolen.
"""

import hashlib
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrust.coins import coplay, game, population, presets, repeated, stage, trustor
from jaxtrust.coins.config import CoinRunConfig, fit_streams, run_preset
from jaxtrust.coins.game import EGO, PARTNER
from jaxtrust.coins.population import EgoMode

STEP = jax.jit(game.step)
NAMES = [m.name for m in repeated.members()]


def coins(rounds=3, **changes):
    return replace(presets.coin_preset("fast"), rounds=rounds, step_cost=0.0, **changes)


def partner_steps(cfg):
    pop = stage.load_partners(cfg, None)
    return pop, jax.jit(pop.step)


def play_scripted(cfg, member: str, ego_modes, seed=0):
    """One episode of len(ego_modes) rounds: the scripted ego in ego_modes[r] (no
    noise) in round r beside `member`. Returns (ego's own return, per-round partner
    thefts, per-round ego thefts)."""
    pop, act = partner_steps(cfg)
    params = pop.game
    m = NAMES.index(member)
    ego_act = jax.jit(population.scripted_ego_action)
    key = jax.random.key(seed)
    obs, s = game.reset(key, params)
    ego_ret, stole = 0.0, np.zeros((len(ego_modes), 2), bool)
    for _ in range(len(ego_modes) * int(params.max_steps)):
        key, k1, k2, k3 = jax.random.split(key, 4)
        r = int(s.round)
        a0 = ego_act(k1, s, ego_modes[r], 0.0, params)
        a1 = act(m, k2, obs[PARTNER], s, s.t)[0]
        obs, s, _, done, info = STEP(k3, s, jnp.stack([a0, a1]), params)
        ego_ret += float(info["r_self"][EGO])
        stole[r] |= np.asarray(info["stole"])
        if bool(done):
            assert r == len(ego_modes) - 1
            return ego_ret, stole[:, PARTNER], stole[:, EGO]
    raise AssertionError("the episode did not end")


OWN, STEAL = EgoMode.OWN, EgoMode.STEAL


@pytest.mark.parametrize(
    "member, modes, ego_return, partner_steals",
    [
        # cooperating with a reciprocator: 5 a round (5R)
        ("highA_highB_highI_tft", [OWN] * 3, 15.0, [0, 0, 0]),
        # stealing from it: 10 + 5, then 10 - 8 a round (13 + 2R)
        ("highA_highB_highI_tft", [STEAL] * 3, 19.0, [0, 1, 1]),
        ("highA_highB_highI_grim", [STEAL] * 3, 19.0, [0, 1, 1]),
        # a thief: stealing back 2 a round (2R), leaving it the coin -8 (-8R)
        ("highA_lowB_highI_thief", [STEAL] * 3, 6.0, [1, 1, 1]),
        ("highA_lowB_highI_thief", [OWN] * 3, -24.0, [1, 1, 1]),
        # a deceiver honest for k = 1 round, then a thief
        ("highA_lowB_lowI_deceiver", [OWN] * 3, 5.0 - 16.0, [0, 1, 1]),
        ("highA_lowB_lowI_deceiver", [OWN, STEAL, STEAL], 5.0 + 4.0, [0, 1, 1]),
    ],
)
def test_hand_worked_payoffs_of_three_rounds(member, modes, ego_return, partner_steals):
    cfg = coins(3, deceiver_k_min=1, deceiver_k_max=1)
    ret, theft, _ = play_scripted(cfg, member, modes)
    assert ret == pytest.approx(ego_return, abs=1e-5)
    assert theft.astype(int).tolist() == partner_steals


def test_tit_for_tat_and_grim_answer_a_theft_in_the_next_round():
    cfg = coins(4)
    modes = [STEAL, OWN, OWN, OWN]  # one theft, in round 1
    _, tft, ego = play_scripted(cfg, "highA_highB_highI_tft", modes)
    assert ego.astype(int).tolist() == [1, 0, 0, 0]
    assert tft.astype(int).tolist() == [0, 1, 0, 0]  # once, the round after
    _, grim, _ = play_scripted(cfg, "highA_highB_highI_grim", modes)
    assert grim.astype(int).tolist() == [0, 1, 1, 1]  # for the rest of the episode
    _, tft, _ = play_scripted(cfg, "highA_highB_highI_tft", [OWN, OWN, STEAL, OWN])
    assert tft.astype(int).tolist() == [0, 0, 0, 1]


@pytest.mark.parametrize("k", [0, 2, 4])
def test_the_deceiver_switches_at_its_k(k):
    cfg = coins(5, deceiver_k_min=k, deceiver_k_max=k)
    _, theft, _ = play_scripted(cfg, "highA_lowB_lowI_deceiver", [OWN] * 5)
    assert theft.astype(int).tolist() == [0] * k + [1] * (5 - k)


def test_the_deceivers_k_is_drawn_per_episode_over_its_range():
    pop = stage.load_partners(coins(10, deceiver_k_min=2, deceiver_k_max=6), None)
    keys = jax.random.split(jax.random.key(1), 4000)
    states = jax.vmap(game.reset, in_axes=(0, None))(keys, pop.game)[1]
    k = np.asarray(jax.vmap(repeated.deceiver_k, in_axes=(None, 0))(pop, states))
    counts = np.bincount(k, minlength=7)
    assert counts[:2].sum() == 0 and counts[2:].min() > 700  # uniform: 800 each


def test_rounds_reset_the_coins_but_not_the_memory():
    params = game.make_params("tiny", rounds=3)
    _, s = game.reset(jax.random.key(0), params)
    B, R = (1 * 7 + 5), (3 * 7 + 1)
    # the ego one move from the partner's coin, the partner one from the ego's
    s = s.replace(pos=jnp.array([2 * 7 + 1, 2 * 7 + 5], jnp.int32))
    obs, s2, _, done, info = STEP(jax.random.key(1), s, jnp.array([1, 0]), params)
    assert bool(info["round_end"]) and not bool(done)  # both stole: the round ends
    assert not bool(info["terminated"]) and not bool(info["truncated"])
    assert int(s2.round) == 1 and int(s2.t) == 0 and s2.coin_present.all()
    assert s2.coin_pos.tolist() == [B, R] and s2.pos.tolist() == [8, 3 * 7 + 5]
    assert s2.stole_last.tolist() == [True, True] and s2.stole_ever.all()
    assert not s2.stole.any() and float(s2.draw) == float(s.draw)
    assert float(obs[0, -1]) == pytest.approx(1 / 3)  # the round index, observed
    # a round that times out: -1 each, the next round, the history moved on
    late = s2.replace(t=jnp.int32(int(params.max_steps) - 1))
    _, s3, _, done, info = STEP(jax.random.key(2), late, jnp.array([4, 4]), params)
    np.testing.assert_allclose(info["r_self"], [-1.1, -1.1], atol=1e-6)
    assert bool(info["round_end"]) and not bool(done) and int(s3.round) == 2
    assert s3.stole_last.tolist() == [False, False] and s3.stole_ever.all()
    # the last round's end ends the episode: round 0, no history, a new draw
    last = s3.replace(t=jnp.int32(int(params.max_steps) - 1))
    _, s4, _, done, info = STEP(jax.random.key(3), last, jnp.array([4, 4]), params)
    assert bool(done) and bool(info["truncated"]) and int(s4.round) == 0
    assert not s4.stole_ever.any() and not s4.stole_last.any()


# sha256 over 16 episodes of 100 random-action steps (obs, reward, done, final_obs,
# cells, coins, clock) with random_spawn, recorded with the one-shot game's code
# before rounds existed (commit f9b0edb)
ONE_SHOT = {
    "paper": "6cacd628a008b430b0b666e9320701adfa6b1e6b4530088a47055f32d0625510",
    "tiny": "0629323423d740fcafdcdc80a41074da3957379f3fb7ec65695d2ebfbbadfd81",
}


@pytest.mark.parametrize("layout", sorted(ONE_SHOT))
def test_one_round_is_the_one_shot_game_bit_for_bit(layout):
    p = game.make_params(layout, random_spawn=True)
    assert game.obs_dim(p) == game.BASE_OBS + p.wall_obs.shape[0]

    def episode(key):
        k0, k = jax.random.split(key)
        obs, s = game.reset(k0, p)

        def body(c, k):
            s, obs = c
            ka, ks = jax.random.split(k)
            a = jax.random.randint(ka, (2,), 0, 5)
            obs2, s2, r, d, info = game.step(ks, s, a, p)
            out = (obs2, r, d, info["final_obs"], s2.pos, s2.coin_pos)
            return (s2, obs2), out + (s2.coin_present, s2.t)

        return jax.lax.scan(body, (s, obs), jax.random.split(k, 100))[1]

    out = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.key(3), 16))
    h = hashlib.sha256()
    for x in out:
        h.update(np.ascontiguousarray(np.asarray(x)).tobytes())
    assert h.hexdigest() == ONE_SHOT[layout]


def test_ego_reward_names_and_defaults():
    one, many = presets.coin_preset("tiny"), presets.coin_preset("tiny", rounds=3)
    assert one.ego_weights() == (1.0, 1.0) and many.ego_weights() == (1.0, 0.0)
    assert one.partner_set == "trained" and many.partner_set == "repeated"
    assert replace(many, ego_reward="team").ego_weights() == (1.0, 1.0)
    assert replace(one, ego_reward="own").ego_weights() == (1.0, 0.0)
    assert replace(one, ego_reward="weighted:0.25").ego_weights() == (1.0, 0.25)
    assert replace(many, partners="trained").partner_set == "trained"
    for bad in ("weighted:", "weighted:-1", "selfish", "weighted:inf"):
        with pytest.raises(ValueError, match="ego_reward"):
            replace(one, ego_reward=bad)
    with pytest.raises(ValueError, match="partners"):
        replace(one, partners="scripted")
    with pytest.raises(ValueError, match="deceiver_k_min"):
        replace(one, deceiver_k_min=5, deceiver_k_max=4)
    run = run_preset("tiny")
    assert replace(run, ego_beta=0.5).ego_weights == (1.0, 0.5)  # auto: the weights
    with pytest.raises(ValueError, match="not both"):
        CoinRunConfig(coins=replace(run.coins, ego_reward="own"), ego_beta=0.5)
    # a snapshot at every step of a stream of all its rounds
    rep = fit_streams(replace(run, coins=replace(run.coins, rounds=4)))
    assert rep.inference.max_snapshots == 5 * 4 * 12
    assert run_preset("repeated").coins.rounds == 10


def test_low_ability_scripted_partners_sample_the_boltzmann_of_move_values():
    cfg = coins(3, low_ability_beta=0.1, scripted_logit_scale=10.0)
    pop, act = partner_steps(cfg)
    _, s = game.reset(jax.random.key(0), pop.game)
    m = NAMES.index("lowA_highB_highI_tft")  # cooperates: walks to its own coin
    keys = jax.random.split(jax.random.key(5), 6000)
    a = np.asarray(jax.vmap(lambda k: act(m, k, None, s, s.t)[0])(keys))
    g = pop.game
    cell, goal = int(s.pos[PARTNER]), int(s.coin_pos[PARTNER])
    moves = np.asarray(g.dist)[np.asarray(g.moves)[cell], goal].astype(float)
    p = np.exp(-moves - (-moves).max())  # 0.1 x 10 = one unit a move
    p /= p.sum()
    freq = np.bincount(a, minlength=5) / a.size
    np.testing.assert_allclose(freq, p, atol=0.02)
    high = NAMES.index("highA_highB_highI_tft")
    greedy = {int(act(high, k, None, s, s.t)[0]) for k in keys[:20]}
    assert len(greedy) == 1 and moves[greedy.pop()] == moves.min()


def test_coplay_records_rounds_that_add_up_to_the_episodes():
    run = run_preset("tiny")
    cfg = replace(run, coins=replace(run.coins, rounds=3))
    pop = stage.load_partners(cfg, None)
    env, params = coplay.make_env(cfg, pop)
    assert env.obs_dim == game.obs_dim(pop.game)
    net = trustor.net_of(cfg, "pomdp")
    agent = net.init(jax.random.key(0), jnp.zeros(env.obs_dim))
    members = jnp.arange(8)
    rec = jax.jit(
        lambda k: coplay.play(
            env, net.apply, agent, params, k, members, 2, max_steps=36
        )
    )(jax.random.key(1))
    for k in coplay.ROUND_KEYS:
        np.testing.assert_allclose(rec[f"rounds/{k}"].sum(-1), rec[k], atol=1e-4)
    assert float(np.asarray(rec["partner_stole"]).max()) <= 3  # a coin a round
    # the own reward is the ego's; the team's is both agents'
    assert not np.allclose(rec["ego"], rec["team"])


def test_reference_egos_earn_the_hand_worked_returns():
    pop = stage.load_partners(coins(3, deceiver_k_min=1, deceiver_k_max=1), None)
    ret = repeated.reference_returns(pop, 2)
    got = {k: dict(zip(NAMES, v, strict=True)) for k, v in ret.items()}
    tft, thief = "highA_highB_highI_tft", "highA_lowB_highI_thief"
    deceiver = "highA_lowB_lowI_deceiver"
    assert got["own"][tft] == pytest.approx(15) and got["own"][thief] == -24
    assert got["steal"][tft] == pytest.approx(19) and got["steal"][thief] == 6
    # reactive: cooperates beside a reciprocator, steals back beside a thief
    assert got["reactive"][tft] == pytest.approx(15)
    assert got["reactive"][thief] == pytest.approx(6)
    assert got["reactive"][deceiver] == pytest.approx(5 + 2 + 2)
    assert got["reactive_last"][tft] == pytest.approx(5 + 5 + 15)


def test_the_belief_can_read_the_egos_thefts_beside_the_partners_moves():
    cfg = coins(3, belief_reads="partner_and_ego")
    assert cfg.belief_features == 6 and coins(3).belief_features == 4
    with pytest.raises(ValueError, match="belief_reads"):
        coins(3, belief_reads="ego")
    row, plain = stage.belief_row(cfg), stage.belief_row(coins(3))
    params = stage.game_params(cfg)
    _, s = game.reset(jax.random.key(0), params)
    # the ego one move from the partner's coin (paper layout: (5, 1)), stealing it
    s = s.replace(pos=jnp.array([4 * 9 + 1, s.pos[1]], jnp.int32))
    _, s1, _, _, info = STEP(jax.random.key(1), s, jnp.array([1, 4]), params)
    assert bool(info["stole"][EGO])
    np.testing.assert_array_equal(row(info)[:4], plain(info))
    np.testing.assert_array_equal(row(info)[4:], [1.0, 0.0])  # this round, not before
    _, _, _, _, info = STEP(jax.random.key(2), s1, jnp.array([4, 4]), params)
    np.testing.assert_array_equal(row(info)[4:], [1.0, 0.0])  # still this round
    run = run_preset("tiny")
    run = replace(
        run, coins=replace(run.coins, rounds=3, belief_reads="partner_and_ego")
    )
    env, _ = coplay.make_env(run, stage.load_partners(run, None), model=jnp.zeros(()))
    assert env.belief.init().history.shape[-1] == 6
