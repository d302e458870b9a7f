"""Tiny PPO runs on the toy cued-button game: learning, multi-agent, vmap equivalence,
determinism."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

try:
    from toy_env import ToyEnv
except ImportError:  # tests/ imported as a package
    from tests.rl.toy_env import ToyEnv

from jaxtrust.rl.ppo import PPOConfig, make_train_fn

CFG = PPOConfig(
    lr=3e-3,
    num_envs=16,
    num_steps=16,
    num_minibatches=4,
    update_epochs=4,
    hidden=(32, 32),
    total_steps=16 * 16 * 20,
    updates_per_chunk=10,
    bootstrap_truncation=True,
)
STEPS = 8  # toy episode length


@pytest.fixture(scope="module")
def two_agent():
    env = ToyEnv(num_agents=2, max_steps=STEPS)
    train = jax.jit(make_train_fn(CFG, env, env.default_params()))
    rs, metrics = train(jax.random.key(0))
    return env, train, rs, metrics


@pytest.fixture(scope="module")
def one_agent():
    env = ToyEnv(num_agents=1, max_steps=STEPS)
    params = env.default_params()
    train = make_train_fn(CFG, env, params)
    return env, params, train, jax.jit(train)


def test_metrics_shapes_and_finite(two_agent):
    _, _, rs, m = two_agent
    U = CFG.num_chunks * CFG.updates_per_chunk
    assert m["episode_return"].shape == (U, 2)
    assert m["pg_loss"].shape == (U, 2)
    assert m["finite"].shape == (U,) and bool(m["finite"].all())
    for k, v in m.items():
        assert np.isfinite(np.asarray(v, np.float64)).all(), k
    np.testing.assert_array_equal(m["update_step"], np.arange(1, U + 1))
    assert int(rs.update_step) == U
    # episodes end every STEPS steps: each update completes num_envs * num_steps /
    # STEPS episodes
    assert int(m["episode_count"][0]) == CFG.num_envs * CFG.num_steps // STEPS


def test_two_agents_both_learn(two_agent):
    env, _, rs, m = two_agent
    random_return = STEPS * env.random_step_reward()  # 8 * (1/6 + 1/18) = 1.78
    first = np.asarray(m["episode_return"][0])
    final = np.asarray(m["episode_return"][-3:]).mean(0)
    np.testing.assert_array_less(first, random_return + 1.0)  # starts near random
    np.testing.assert_array_less(
        0.8 * STEPS, final
    )  # both agents > 6.4 of optimum 8 (3.6x random)
    # separate params per agent
    k = jax.tree.leaves(rs.agents.params)[0]
    assert k.shape[0] == 2 and not np.allclose(k[0], k[1])


def test_same_seed_identical(two_agent):
    _, train, rs, _ = two_agent
    rs2, _ = train(jax.random.key(0))
    for a, b in zip(
        jax.tree.leaves(rs.agents), jax.tree.leaves(rs2.agents), strict=True
    ):
        np.testing.assert_array_equal(a, b)


def test_single_agent_learns(one_agent):
    env, params, _, train = one_agent
    _, m = train(
        jax.random.key(1), params
    )  # same signature as in the vmap test: one compile
    random_return = STEPS * env.random_step_reward()  # 8/3
    assert m["episode_return"].shape[-1] == 1
    assert float(m["episode_return"][-3:].mean()) > 0.8 * STEPS > 2 * random_return


def test_vmap_over_seeds_and_env_params_matches_single(one_agent):
    env, params, train, train_jit = one_agent
    keys = jax.random.split(jax.random.key(2), 2)
    pop = jax.tree.map(
        lambda x: jnp.stack([x, 2.0 * x]), params
    )  # reward scale 1 and 2
    rs_v, m_v = jax.jit(jax.vmap(train))(keys, pop)
    assert m_v["episode_return"].shape == (2, CFG.num_chunks * CFG.updates_per_chunk, 1)
    for i in range(2):
        p_i = jax.tree.map(lambda x, i=i: x[i], pop)
        rs_i, m_i = train_jit(keys[i], p_i)
        for a, b in zip(
            jax.tree.leaves(rs_i.agents.params),
            jax.tree.leaves(rs_v.agents.params),
            strict=True,
        ):
            # float reassociation in batched matmuls drifts ~1e-5 over 20 updates
            np.testing.assert_allclose(a, b[i], rtol=1e-3, atol=1e-4)
        np.testing.assert_allclose(
            m_i["episode_return"], m_v["episode_return"][i], rtol=1e-3, atol=1e-3
        )
    # the reward-scale-2 member really saw doubled rewards
    assert float(m_v["episode_return"][1, -3:].mean()) > 1.5 * STEPS


def test_reward_scale_undoes_a_scaled_reward(one_agent):
    """Training on rewards x100 with reward_scale 0.01 is training on the rewards: the
    critic's targets and the advantages are the same numbers (up to rounding)."""
    import dataclasses

    env, params, _, run = one_agent
    big = params.replace(reward_scale=params.reward_scale * 100.0)
    scaled = jax.jit(
        make_train_fn(dataclasses.replace(CFG, reward_scale=0.01), env, big)
    )
    rs_a, m_a = run(jax.random.key(3))
    rs_b, m_b = scaled(jax.random.key(3))
    for a, b in zip(
        jax.tree.leaves(rs_a.agents.params),
        jax.tree.leaves(rs_b.agents.params),
        strict=True,
    ):
        np.testing.assert_allclose(a, b, rtol=2e-3, atol=2e-4)
    np.testing.assert_allclose(m_b["v_loss"], m_a["v_loss"], rtol=1e-2, atol=1e-5)
    # the metrics stay in the game's units
    np.testing.assert_allclose(
        m_b["mean_reward"], 100.0 * np.asarray(m_a["mean_reward"]), rtol=1e-2, atol=1e-4
    )
    # and without the scale the larger rewards train a different critic
    plain = jax.jit(make_train_fn(CFG, env, big))
    _, m_c = plain(jax.random.key(3))
    assert float(m_c["v_loss"].mean()) > 100 * float(m_a["v_loss"].mean())


def test_agent_params_like_matches_what_init_builds(two_agent):
    from jaxtrust.rl.ppo import agent_params_like

    env, _, rs, _ = two_agent
    like = agent_params_like(CFG, env.num_actions, env.obs_dim, env.num_agents, (3,))
    got = jax.tree.map(lambda s: (s.shape, s.dtype), like)
    want = jax.tree.map(lambda x: ((3,) + x.shape, x.dtype), rs.agents.params)
    assert jax.tree.structure(got) == jax.tree.structure(want)
    assert jax.tree.leaves(got) == jax.tree.leaves(want)


def test_every_game_and_wrapper_is_an_engine_env():
    from jaxtrust.coins import game as coin_game
    from jaxtrust.coins import population as coin_population
    from jaxtrust.coins.config import run_preset
    from jaxtrust.coins.coplay import env_of
    from jaxtrust.kitchen import env as kitchen
    from jaxtrust.kitchen import partners
    from jaxtrust.methods.coplay import LabelledKitchen, NoisyGateKitchen, PoolKitchen
    from jaxtrust.rl.coplay import RulePartners
    from jaxtrust.rl.ppo import EngineEnv
    from jaxtrust.trust.rewards import ShapedKitchen

    rules = RulePartners(partners.policy_table(("pass_lettuce",)))
    coin_params = coin_game.make_params(coin_game.load("tiny"))
    envs = [
        kitchen.KitchenEnv(),
        ShapedKitchen(),
        PoolKitchen(rules),
        LabelledKitchen(rules, None, [[1.0, 1.0, 1.0]]),
        NoisyGateKitchen(rules, None),
        env_of(run_preset("tiny"), True),
        coin_population.PartnerTrainingEnv(obs_dim=coin_game.obs_dim(coin_params)),
        ToyEnv(),
    ]
    for env in envs:
        assert isinstance(env, EngineEnv), type(env)
    assert envs[4].without_noise().num_actions == envs[4].num_actions
    assert type(envs[4].without_noise()) is PoolKitchen

    class NoStep:
        num_agents, obs_dim, num_actions = 1, 2, 3

        def reset(self, key, params):
            return None

    assert not isinstance(NoStep(), EngineEnv)
