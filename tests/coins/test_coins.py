"""The coin game (appendix D): layouts, Table 7, movement, resets, feints, the engine.

Tiny layout (jaxtrust/layouts/coins/tiny.txt), cells (row, col), flat = 7 * row + col:
    #######
    #A.+.b#     A ego (1,1), blue coin b (1,5): the ego's
    #.#+#.#     walls (2,2), (2,4)
    #r.+.H#     red coin r (3,1): the partner's; partner H (3,5)
    #######
"""

import json
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrust.coins import game, population, presets, stage
from jaxtrust.coins.game import CoinAction as Act
from jaxtrust.kitchen.layout import LayoutError
from jaxtrust.rl import checkpoint
from jaxtrust.rl.ppo import network_of

PARAMS = game.make_params("tiny")
STEP = jax.jit(game.step)
RESET = jax.jit(game.reset)
VSTEP = jax.jit(jax.vmap(game.step, in_axes=(0, 0, 0, None)))
KEY = jax.random.key(0)
B, R = 1 * 7 + 5, 3 * 7 + 1  # coin cells


def cell(r, c):
    return r * 7 + c


def state(p0, p1, present=(True, True), t=0):
    return RESET(KEY, PARAMS)[1].replace(
        pos=jnp.array([cell(*p0), cell(*p1)], jnp.int32),
        coin_pos=jnp.array([B, R], jnp.int32),
        coin_present=jnp.array(present),
        t=jnp.int32(t),
    )


def act(s, a0, a1, key=KEY, params=PARAMS):
    return STEP(key, s, jnp.array([a0, a1], jnp.int32), params)


# ---- layouts ------------------------------------------------------------------------


def test_layouts_compile_with_marks_and_tables():
    for name in ("paper", "tiny"):
        lay = game.load(name)
        assert (
            set(lay.marks) == {"b", "r"}
            and lay.reach_cells[:, list(lay.marks.values())].all()
        )
    paper = game.make_params("paper")
    a, h, b, r = (int(x) for x in (*paper.starts, *paper.coin_starts))
    d = np.asarray(paper.dist)
    # the crossing dilemma: each agent is 2 moves from the other's coin, 8 from its own
    assert (d[a, r], d[h, b], d[a, b], d[h, r]) == (2, 2, 8, 8)
    assert int(paper.max_steps) == 30 and game.obs_dim(paper) == 19 + 5 * 7
    assert int(PARAMS.max_steps) == 12 and float(PARAMS.wall_obs.sum()) == 2.0


GOOD = "#######\n#A.+.b#\n#.#+#.#\n#r.+.H#\n#######\n"


@pytest.mark.parametrize(
    "text, line, col, words",
    [
        (GOOD.replace("#r.", "#rb"), 4, 3, "duplicated blue coin (the trustor's) 'b'"),
        (GOOD.replace("b#", "x#"), 2, 6, "unknown character 'x'"),
        ("\n" + GOOD.replace("#r.+", "r#.+"), 5, 1, "no border"),
        (
            GOOD.replace("#.#+#.#", "###+#.#").replace("#r.+", "#r#+"),
            4,
            2,
            "red coin (the partner's) 'r' cannot be reached by the trustor",
        ),
        (
            "########\n#A.b.r##\n#....#+#\n#..H.###\n########\n",
            3,
            7,
            "spawn cell '+' cannot be reached by both agents",
        ),
        (GOOD + "\nmax_steps = 0\n", 7, 1, "must be positive"),
        (GOOD + "\nchop_steps = 3\n", 7, 1, "unknown setting 'chop_steps'"),
    ],
)
def test_bad_coin_layouts_name_line_and_column(text, line, col, words):
    with pytest.raises(LayoutError) as exc:
        game.parse(text, source="bad.txt")
    assert words in str(exc.value) and str(exc.value).startswith(
        f"bad.txt:{line}:{col}: "
    )
    with pytest.raises(LayoutError, match="missing red coin"):
        game.parse(GOOD.replace("r", "."))


# ---- Table 7 ------------------------------------------------------------------------


def test_own_coin_pays_five_and_leaves_the_other_alone():
    obs, s, rew, done, info = act(state((1, 4), (3, 4)), Act.RIGHT, Act.STAY)
    np.testing.assert_allclose(info["r_self"], [5 - 0.1, -0.1], atol=1e-6)
    np.testing.assert_allclose(rew, [4.8, 4.8], atol=1e-6)  # team reward for both
    assert not bool(done) and s.coin_present.tolist() == [False, True]
    assert info["own_coin"].tolist() == [True, False] and not info["stole"].any()
    np.testing.assert_allclose(obs[0, 4:6], [-1, -1])  # the ego's coin is gone
    np.testing.assert_allclose(obs[1, 6:8], [-1, -1])  # seen from the partner


def test_stolen_coin_pays_ten_and_costs_the_owner_eight():
    _, s, rew, done, info = act(state((1, 1), (2, 5)), Act.STAY, Act.UP)
    np.testing.assert_allclose(info["r_self"], [-8 - 0.1, 10 - 0.1], atol=1e-6)
    assert info["stole"].tolist() == [False, True] and not bool(done)
    assert float(info["team_reward"]) == pytest.approx(1.8)


def test_both_coins_in_one_step_end_the_episode():
    # both steal at once: 10 - 8 - 0.1 = 1.9 each ("2 points if both steal")
    _, s, _, done, info = act(state((2, 1), (2, 5)), Act.DOWN, Act.UP)
    np.testing.assert_allclose(info["r_self"], [1.9, 1.9], atol=1e-6)
    assert bool(done) and bool(info["terminated"]) and not bool(info["truncated"])
    assert s.pos.tolist() == [cell(1, 1), cell(3, 5)] and int(s.t) == 0  # reset
    assert s.coin_present.all()
    # both take their own at once: 5 - 0.1 each
    _, _, _, done, info = act(state((1, 4), (3, 2)), Act.RIGHT, Act.LEFT)
    np.testing.assert_allclose(info["r_self"], [4.9, 4.9], atol=1e-6) and bool(done)


def test_step_cost_and_step_limit():
    _, s, _, done, info = act(state((1, 1), (3, 5), t=3), Act.STAY, Act.STAY)
    np.testing.assert_allclose(info["r_self"], [-0.1, -0.1], atol=1e-6)
    assert int(s.t) == 4 and not bool(done)
    # the 12th step with a coin left: -0.1 - 1 each, truncated, reset
    obs, s, _, done, info = act(
        state((1, 1), (3, 5), (False, True), t=11), Act.STAY, Act.STAY
    )
    np.testing.assert_allclose(info["r_self"], [-1.1, -1.1], atol=1e-6)
    assert bool(done) and bool(info["truncated"]) and not bool(info["terminated"])
    assert float(info["final_obs"][0, 18]) == 1.0 and float(obs[0, 18]) == 0.0
    assert int(s.t) == 0 and s.coin_present.all()
    # taking the last coin on the last step is a finished game: no time-out penalty
    _, _, _, done, info = act(
        state((1, 4), (3, 5), (True, False), t=11), Act.RIGHT, Act.STAY
    )
    np.testing.assert_allclose(info["r_self"], [4.9, -0.1], atol=1e-6)
    assert bool(info["terminated"]) and not bool(info["truncated"])


def test_rewards_follow_eq2_weights_and_config():
    p = replace(
        PARAMS,
        alpha=jnp.array([1.0, 0.5]),
        beta=jnp.array([0.0, 0.5]),
        stolen_penalty=jnp.float32(-5.0),
    )  # the text's -5
    _, _, rew, _, info = act(state((1, 1), (2, 5)), Act.STAY, Act.UP, params=p)
    # ego: own only = -5.1; partner: 0.5 * 9.9 + 0.5 * -5.1 = 2.4
    np.testing.assert_allclose(rew, [-5.1, 2.4], atol=1e-6)


# ---- movement -----------------------------------------------------------------------


def test_walls_and_edges_block():
    s = state((1, 1), (3, 5))
    for a0, a1, want in [
        (Act.UP, Act.RIGHT, [(1, 1), (3, 5)]),  # border walls
        (Act.LEFT, Act.DOWN, [(1, 1), (3, 5)]),
        (Act.RIGHT, Act.LEFT, [(1, 2), (3, 4)]),
    ]:
        _, s2, _, _, _ = act(s, a0, a1)
        assert s2.pos.tolist() == [cell(*w) for w in want]
    _, s3, _, _, _ = act(
        state((1, 2), (3, 4)), Act.DOWN, Act.UP
    )  # inner walls (2,2), (2,4)
    assert s3.pos.tolist() == [cell(1, 2), cell(3, 4)]


def test_contested_cell_swap_follow_and_standing_agent():
    keys = jax.random.split(jax.random.key(1), 16)
    s = state((1, 2), (1, 4))  # both step into (1, 3)
    outs = {tuple(act(s, Act.RIGHT, Act.LEFT, key=k)[1].pos.tolist()) for k in keys}
    assert outs == {
        (cell(1, 3), cell(1, 4)),
        (cell(1, 2), cell(1, 3)),
    }  # one wins, fairly
    cases = [
        ((1, 2), (1, 3), Act.RIGHT, Act.LEFT, [(1, 2), (1, 3)]),  # swap: blocked
        ((1, 2), (1, 3), Act.RIGHT, Act.RIGHT, [(1, 3), (1, 4)]),  # follow: allowed
        (
            (1, 2),
            (1, 3),
            Act.RIGHT,
            Act.STAY,
            [(1, 2), (1, 3)],
        ),  # into a standing agent
        ((1, 2), (1, 3), Act.STAY, Act.LEFT, [(1, 2), (1, 3)]),
    ]
    for p0, p1, a0, a1, want in cases:
        assert act(state(p0, p1), a0, a1)[1].pos.tolist() == [cell(*w) for w in want]


# ---- episodes, jit, vmap ------------------------------------------------------------


def _play(step, params, actions, key):
    _, s = RESET(key, params)
    out = []
    for k, a in zip(jax.random.split(key, len(actions)), actions, strict=True):
        obs, s, rew, done, info = step(k, s, a, params)
        out.append((obs, s.pos, rew, done, info["team_reward"]))
    return out


def test_jit_equals_eager_over_random_episodes():
    p = replace(PARAMS, random_spawn=jnp.bool_(True))
    actions = jnp.asarray(np.random.default_rng(2).integers(0, 5, (13, 2)), jnp.int32)
    eager, jitted = _play(game.step, p, actions, KEY), _play(STEP, p, actions, KEY)
    assert sum(bool(x[3]) for x in jitted) >= 1  # at least one episode ended
    for e, j in zip(eager, jitted, strict=True):
        for a, b in zip(e, j, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-6)


def test_vmap_equals_single_envs_and_random_spawn():
    p = replace(PARAMS, random_spawn=jnp.bool_(True))
    keys = jax.random.split(jax.random.key(3), 6)
    s = jax.tree.map(lambda *x: jnp.stack(x), *[RESET(k, p)[1] for k in keys])
    cells = np.concatenate(
        [np.asarray(s.pos), np.asarray(s.coin_pos)], axis=1
    )  # [6, 4]
    spawn = np.flatnonzero(np.asarray(p.spawn))
    assert all(len(set(row)) == 4 and set(row) <= set(spawn) for row in cells)
    assert len({tuple(row) for row in cells}) > 1  # the draw varies
    actions = jnp.asarray(np.random.default_rng(4).integers(0, 5, (6, 2)), jnp.int32)
    out = VSTEP(keys, s, actions, p)
    for i in range(6):
        one = STEP(keys[i], jax.tree.map(lambda x, i=i: x[i], s), actions[i], p)
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(out), strict=True):
            np.testing.assert_allclose(a, b[i], atol=1e-6)


def test_observation_is_each_agents_own_view():
    obs = game.observe(state((1, 1), (3, 5)), PARAMS)
    assert obs.shape == (2, game.obs_dim(PARAMS))
    np.testing.assert_allclose(
        obs[0, :8], [0.25, 1 / 6, 0.75, 5 / 6, 0.25, 5 / 6, 0.75, 1 / 6]
    )
    np.testing.assert_allclose(
        obs[1, :8], [0.75, 5 / 6, 0.25, 1 / 6, 0.75, 1 / 6, 0.25, 5 / 6]
    )
    # BFS moves / 6: ego to its coin 4, to the partner's 2; partner to the ego's coin 2
    np.testing.assert_allclose(obs[0, 14:18], [4 / 6, 2 / 6, 2 / 6, 4 / 6])
    np.testing.assert_allclose(
        game.partner_features(state((1, 1), (3, 5)), PARAMS)[1],
        [0.75, 5 / 6, 4 / 6, 2 / 6],
    )


# ---- the partner population ---------------------------------------------------------

CFG = presets.coin_preset("tiny")


def test_members_profiles_and_training_rewards():
    ms = population.members()
    assert len(ms) == 8 and {m.label for m in ms} == {
        (a, b, i) for a in (0, 1) for b in (0, 1) for i in (0, 1)
    }
    tp = stage.train_params(CFG)
    k = {p: i for i, p in enumerate(population.PROFILES)}
    assert tp.decoy.tolist() == [-1, 0, -1, 1]  # highB_lowI feints to the ego's coin
    env = population.PartnerTrainingEnv(obs_dim=game.obs_dim(PARAMS))
    s = population.TrainState(
        state((1, 1), (2, 5), t=5), jnp.int32(population.EgoMode.OWN)
    )
    # the partner steals (+10 - 0.1), the ego loses its coin (-8 - 0.1)
    for prof, want in [("lowB_highI", 9.9), ("highB_highI", 0.5 * 9.9 + 0.5 * -8.1)]:
        p = jax.tree.map(lambda x, prof=prof: x[k[prof]], tp).replace(
            ego_noise=jnp.float32(0.0)
        )
        obs, _, rew, _, _ = jax.jit(env.step)(KEY, s, jnp.array([Act.UP]), p)
        assert obs.shape == (1, env.obs_dim)
        np.testing.assert_allclose(rew, [want], atol=1e-5)


def _constant_policy(action: int):
    """Network params whose logits prefer `action` everywhere, one copy per profile."""
    net = network_of(CFG.ppo, game.NUM_ACTIONS)
    shapes = jax.eval_shape(net.init, KEY, jnp.zeros(game.obs_dim(PARAMS)))
    params = jax.tree.map(
        lambda x: jnp.zeros(x.shape, x.dtype), shapes
    )  # logits = bias
    params["params"]["policy_head"]["bias"] = (
        jnp.zeros(game.NUM_ACTIONS).at[action].set(50.0)
    )
    return jax.tree.map(lambda x: jnp.stack([x] * len(population.PROFILES)), params)


PSTEP = jax.jit(population.partner_step)
OBSERVE = jax.jit(game.observe)


def _walk_partner(pop, member, steps=4):
    """The partner's distances (to the ego's coin, to its own) over `steps` moves."""
    s = state((1, 1), (3, 5))
    out = [np.asarray(PARAMS.dist[s.pos[1], s.coin_pos])]
    for t in range(steps):
        obs = OBSERVE(s, PARAMS)
        a, ent, _ = PSTEP(pop, member, jax.random.key(t), obs[1], s, s.t)
        _, s, _, _, _ = act(s, Act.STAY, a)
        out.append(np.asarray(PARAMS.dist[s.pos[1], s.coin_pos]))
    return np.array(out), float(ent)


def test_deceptive_partner_turns():
    names = {m.name: k for k, m in enumerate(population.members())}
    pop = stage.population(CFG, _constant_policy(Act.RIGHT))
    # low B, low I: two steps towards its own coin (a cooperative look), then back
    # towards the ego's coin (the policy's RIGHT): the direction switches
    d, ent = _walk_partner(pop, names["highA_lowB_lowI"])
    assert (np.diff(d[:3, 1]) < 0).all() and (np.diff(d[2:, 1]) > 0).all()
    assert (np.diff(d[2:, 0]) < 0).all() and ent == 0.0
    # the honest one never walks towards its own coin (RIGHT is a wall from H)
    d, _ = _walk_partner(pop, names["highA_lowB_highI"])
    assert (np.diff(d[:, 1]) >= 0).all()
    # high B, low I: up towards the ego's coin, waits short of it, then leaves (DOWN)
    pop = stage.population(CFG, _constant_policy(Act.DOWN))
    d, _ = _walk_partner(pop, names["highA_highB_lowI"], steps=3)
    assert d[:, 0].tolist() == [2, 1, 1, 2] and d[3, 1] < d[2, 1]
    # low ability samples from softmax(0.1 * logits): not deterministic
    _, ent = _walk_partner(pop, names["lowA_highB_highI"], steps=1)
    assert 0.1 < ent < np.log(5)


# ---- the engine ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("coins") / "run"
    cfg = replace(CFG, ppo=replace(CFG.ppo, total_steps=128 * 40, updates_per_chunk=10))
    # the trait check is left out here (its compile would double the test's time);
    # `python -m jaxtrust.coins --preset tiny` runs it
    summary = stage.train_partners(
        cfg, out, resume=False, log=lambda m: None, check_traits=False
    )
    return cfg, out, summary


def test_partners_train_through_the_engine_and_improve(tiny_run):
    cfg, out, summary = tiny_run
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["chunk"] for r in rows] == [1, 2, 3, 4]
    # honest profiles: the first chunk's return (nearly uniform policy: about -0.5 to
    # 0.5) against the last (measured about 2.6 and 4.3)
    for prof in ("highB_highI", "lowB_highI"):
        first, last = (
            rows[0][f"episode_return/{prof}"],
            rows[-1][f"episode_return/{prof}"],
        )
        assert np.isfinite([first, last]).all() and last > first + 1.0, (
            prof,
            first,
            last,
        )
    assert len(summary["digest"]) == 64 and summary["env_steps"] == 4 * 128 * 40
    assert checkpoint.all_steps(str(out / "checkpoints" / stage.STAGE)) == [1, 2, 3, 4]


def test_load_partners_round_trip_and_act(tiny_run):
    cfg, out, summary = tiny_run
    pop = stage.load_partners(cfg, out)
    from jaxtrust.rl.runner import digest

    assert digest(pop.policy) == summary["digest"]
    s = state((1, 1), (3, 5))
    obs = OBSERVE(s, PARAMS)
    acts = [int(PSTEP(pop, m, jax.random.key(m), obs[1], s, s.t)[0]) for m in range(8)]
    assert all(0 <= a < 5 for a in acts)
