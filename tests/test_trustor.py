"""The trustor's network and the co-play environment: gates, partner draws, belief timing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrust import env as kitchen, inference, partners
from jaxtrust.config import preset
from jaxtrust.coplay import Belief, NetPartners, PoolKitchen, PoolParams, RulePartners
from jaxtrust.networks import ABIGatedExtractor, make_network

OBS = kitchen.OBS_DIM


def _obs(a, b, i, key=0):
    x = jax.random.normal(jax.random.key(key), (OBS,))
    return jnp.concatenate([x, jnp.array([a, b, i, 0.3, 0.6, 0.9])])


@pytest.fixture(scope="module")
def extractor():
    ext = ABIGatedExtractor()
    params = ext.init(jax.random.key(1), _obs(0.7, 0.7, 0.7))
    return ext, params


def test_gated_features_have_the_papers_size(extractor):
    ext, params = extractor
    feat = ext.apply(params, _obs(0.7, 0.2, 0.9))
    assert feat.shape == (6 * 64 + 6,)
    net = make_network("abi_gated", 11, (128, 64), "tanh")
    p = net.init(jax.random.key(0), _obs(0.5, 0.5, 0.5))
    assert p["params"]["actor"]["pi_0"]["kernel"].shape == (390, 128)
    assert p["params"]["critic"]["vf_0"]["kernel"].shape == (390, 128)


def test_flipping_a_binarised_signal_switches_its_streams(extractor):
    ext, params = extractor
    lo = ext.apply(params, _obs(0.7, 0.3, 0.7)).reshape(-1)
    hi = ext.apply(params, _obs(0.7, 0.8, 0.7)).reshape(-1)
    streams = lambda v: v[:384].reshape(6, 64)  # noqa: E731  A+, A-, B+, B-, I+, I-
    f = streams(hi)[2]
    assert float(jnp.abs(f).sum()) > 0  # the backbone feature is not all zero
    np.testing.assert_allclose(streams(lo)[3], f, rtol=1e-6)  # B- carries f when B is low
    assert float(jnp.abs(streams(lo)[2]).sum()) == 0.0  # and B+ is off
    assert float(jnp.abs(streams(hi)[3]).sum()) == 0.0
    for k in (0, 1, 4, 5):  # A and I streams do not move
        np.testing.assert_allclose(streams(lo)[k], streams(hi)[k], rtol=1e-6)
    np.testing.assert_allclose(hi[384:], [0.7, 0.8, 0.7, 0.3, 0.6, 0.9], rtol=1e-6)
    # the same side of 0.5 gives the same gates (binary), unlike the continuous variant
    np.testing.assert_allclose(ext.apply(params, _obs(0.7, 0.9, 0.7))[:384], hi[:384], rtol=1e-6)
    cont = ABIGatedExtractor(gating="continuous")
    c = lambda b: cont.apply(params, _obs(0.7, b, 0.7))[:384].reshape(6, 64)  # noqa: E731
    np.testing.assert_allclose(c(0.8)[2], 0.8 * f, rtol=1e-5)
    np.testing.assert_allclose(c(0.8)[3], 0.2 * f, rtol=1e-5, atol=1e-7)


SHORT = kitchen.make_params("resource_asymmetry", max_steps=12)


def _pool_env():
    net = make_network("mlp", kitchen.NUM_HL_ACTIONS, (16,), "tanh")
    pool = jax.vmap(net.init, in_axes=(0, None))(jax.random.split(jax.random.key(3), 3),
                                                 jnp.zeros(OBS))
    m = 6
    params = PoolParams(env=SHORT, pool=pool, net_index=jnp.arange(m) % 3,
                        greedy=jnp.arange(m) < 3, beta=jnp.full(m, 0.3),
                        probs=jnp.full(m, 1 / m), model=jnp.zeros(()))
    return PoolKitchen(NetPartners(net)), params


def _play(env, params, n_envs, steps, seed=0):
    def one(key):
        k0, k1 = jax.random.split(key)
        _, state = env.reset(k0, params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            a = jax.random.randint(ka, (1,), 0, kitchen.NUM_HL_ACTIONS)
            _, state, _, done, info = env.step(ks, state, a, params)
            return state, (info["member"], state.member, done, info["signals"],
                           info["put_down"][1])

        return jax.lax.scan(body, state, jax.random.split(k1, steps))[1]

    return jax.device_get(jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(seed), n_envs)))


def test_coplay_draws_a_new_partner_at_every_episode_start_only():
    env, params = _pool_env()
    during, after, done, _, _ = _play(env, params, n_envs=16, steps=12 * 6)
    assert done.sum() == 16 * 6  # episodes of 12 steps
    # within an episode the partner never changes
    stay = ~done[:, :-1]
    assert (during[:, 1:][stay] == during[:, :-1][stay]).all()
    # across episodes it is redrawn: with 6 members, most episode boundaries change it
    changed = (after != during)[done]
    assert 0.5 < changed.mean() < 1.0
    assert set(np.unique(during)) == set(range(6))


def test_belief_changes_at_the_partners_put_downs_and_only_then():
    icfg = preset("tiny").inference
    model = inference.init_params(jax.random.key(0), icfg)
    hooks = Belief(lambda: inference.init_belief(icfg),
                   lambda m, b, f, p: inference.belief_step(m, b, f, p, icfg),
                   lambda b: inference.signals_of(b, icfg))
    names = ("pass_lettuce", "make_clean_salad_alone")
    params = PoolParams(env=kitchen.make_params("resource_asymmetry", max_steps=60),
                        pool=jnp.zeros(()), net_index=jnp.arange(2), greedy=jnp.ones(2, bool),
                        beta=jnp.ones(2), probs=jnp.full(2, 0.5), model=model)
    env = PoolKitchen(RulePartners(partners.policy_table(names)), hooks)
    assert env.obs_dim == OBS + 6
    _, _, done, sig, put = _play(env, params, n_envs=4, steps=120)
    prev = np.concatenate([np.repeat(sig[:, :1] * 0 + np.asarray(
        inference.signals_of(inference.init_belief(icfg), icfg)), 1, axis=1), sig[:, :-1]], 1)
    moved = np.abs(sig - prev).max(-1) > 0
    assert put.sum() > 0
    # every change of the signals happens at a put-down or an episode end ...
    assert not (moved & ~put & ~done).any()
    # ... and every put-down inside an episode moves them (fresh evidence, kappa > 0)
    assert moved[put & ~done].all()
