"""The trustor's network and the co-play environment: gates, partner draws, belief
timing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen import partners
from jaxtrust.methods.coplay import PoolKitchen
from jaxtrust.pipeline.config import preset
from jaxtrust.rl.coplay import Belief, NetPartners, PoolParams, RulePartners
from jaxtrust.rl.networks import ABIGatedExtractor, make_network
from jaxtrust.trust import belief as online_belief
from jaxtrust.trust import model as trust_model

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
    np.testing.assert_allclose(
        streams(lo)[3], f, rtol=1e-6
    )  # B- carries f when B is low
    assert float(jnp.abs(streams(lo)[2]).sum()) == 0.0  # and B+ is off
    assert float(jnp.abs(streams(hi)[3]).sum()) == 0.0
    for k in (0, 1, 4, 5):  # A and I streams do not move
        np.testing.assert_allclose(streams(lo)[k], streams(hi)[k], rtol=1e-6)
    np.testing.assert_allclose(hi[384:], [0.7, 0.8, 0.7, 0.3, 0.6, 0.9], rtol=1e-6)
    # the same side of 0.5 gives the same gates (binary), unlike the continuous variant
    np.testing.assert_allclose(
        ext.apply(params, _obs(0.7, 0.9, 0.7))[:384], hi[:384], rtol=1e-6
    )
    cont = ABIGatedExtractor(gating="continuous")
    c = lambda b: cont.apply(params, _obs(0.7, b, 0.7))[:384].reshape(6, 64)  # noqa: E731
    np.testing.assert_allclose(c(0.8)[2], 0.8 * f, rtol=1e-5)
    np.testing.assert_allclose(c(0.8)[3], 0.2 * f, rtol=1e-5, atol=1e-7)


def test_the_prior_opens_the_minus_gates_unless_gate_prior_is_plus(extractor):
    ext, params = extractor
    streams = lambda e, v: e.apply(params, _obs(0.7, v, 0.7))[:384].reshape(6, 64)  # noqa: E731
    at_prior, low = streams(ext, 0.5), streams(ext, 0.3)
    np.testing.assert_allclose(
        at_prior, low, rtol=1e-6
    )  # PAPER-NOTES: 0.5 gates as low
    plus = ABIGatedExtractor(gate_prior="plus")
    np.testing.assert_allclose(streams(plus, 0.5), streams(ext, 0.8), rtol=1e-6)
    np.testing.assert_allclose(
        streams(plus, 0.3), low, rtol=1e-6
    )  # below 0.5: unchanged
    assert float(jnp.abs(streams(plus, 0.5)[2]).sum()) > 0  # B+ carries the feature


SHORT = kitchen.make_params("resource_asymmetry", max_steps=12)


def _pool_env():
    net = make_network("mlp", kitchen.NUM_HL_ACTIONS, (16,), "tanh")
    pool = jax.vmap(net.init, in_axes=(0, None))(
        jax.random.split(jax.random.key(3), 3), jnp.zeros(OBS)
    )
    m = 6
    params = PoolParams(
        env=SHORT,
        pool=pool,
        net_index=jnp.arange(m) % 3,
        greedy=jnp.arange(m) < 3,
        beta=jnp.full(m, 0.3),
        probs=jnp.full(m, 1 / m),
        model=jnp.zeros(()),
    )
    return PoolKitchen(NetPartners(net)), params


def _play(env, params, n_envs, steps, seed=0):
    def one(key):
        k0, k1 = jax.random.split(key)
        _, state = env.reset(k0, params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            a = jax.random.randint(ka, (1,), 0, kitchen.NUM_HL_ACTIONS)
            _, state, _, done, info = env.step(ks, state, a, params)
            return state, (
                info["member"],
                state.member,
                done,
                info["signals"],
                info["put_down"][1],
            )

        return jax.lax.scan(body, state, jax.random.split(k1, steps))[1]

    return jax.device_get(
        jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(seed), n_envs))
    )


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
    model = trust_model.init_params(jax.random.key(0), icfg)
    hooks = Belief(
        lambda: online_belief.init_belief(icfg),
        lambda m, b, f, p: online_belief.belief_step(m, b, f, p, icfg),
        lambda b: online_belief.signals_of(b, icfg),
    )
    names = ("pass_lettuce", "make_clean_salad_alone")
    params = PoolParams(
        env=kitchen.make_params("resource_asymmetry", max_steps=60),
        pool=jnp.zeros(()),
        net_index=jnp.arange(2),
        greedy=jnp.ones(2, bool),
        beta=jnp.ones(2),
        probs=jnp.full(2, 0.5),
        model=model,
    )
    env = PoolKitchen(RulePartners(partners.policy_table(names)), hooks)
    assert env.obs_dim == OBS + 6
    _, _, done, sig, put = _play(env, params, n_envs=4, steps=120)
    prev = np.concatenate(
        [
            np.repeat(
                sig[:, :1] * 0
                + np.asarray(
                    online_belief.signals_of(online_belief.init_belief(icfg), icfg)
                ),
                1,
                axis=1,
            ),
            sig[:, :-1],
        ],
        1,
    )
    moved = np.abs(sig - prev).max(-1) > 0
    assert put.sum() > 0
    # every change of the signals happens at a put-down or an episode end ...
    assert not (moved & ~put & ~done).any()
    # ... and every put-down inside an episode moves them (fresh evidence, kappa > 0)
    assert moved[put & ~done].all()


def test_learner_bonus_pays_each_solo_event_once_per_episode_and_anneals():
    from jaxtrust.methods.coplay import make_shaping
    from jaxtrust.rl.coplay import shaping_schedule
    from jaxtrust.trust import population

    solo = partners.REGISTRY["make_clean_salad_alone"].policy
    params = PoolParams(
        env=kitchen.make_params("resource_asymmetry", max_steps=150),
        pool=jnp.zeros(()),
        net_index=jnp.zeros(1, jnp.int32),
        greedy=jnp.ones(1, bool),
        beta=jnp.ones(1),
        probs=jnp.ones(1),
        model=jnp.zeros(()),
    )
    sh = make_shaping(population.SOLO_EVENTS, 20.0)
    shaped = params.replace(shaping=sh.replace(scale=jnp.float32(0.5)))
    env = PoolKitchen(RulePartners(partners.policy_table(("pass_lettuce",))))

    def play(p):  # the learner cooks alone by the rule policy, 300 steps = 2 episodes
        _, state = env.reset(jax.random.key(0), p)

        def body(state, k):
            a = solo(k, state.env, p.env, 0)
            _, state, r, done, info = env.step(k, state, jnp.array([a]), p)
            return state, (r[0], info["team_reward"], info["events"][0], done)

        return jax.lax.scan(body, state, jax.random.split(jax.random.key(1), 300))[1]

    r0, team0, ev0, _ = jax.jit(play)(params)
    r1, team1, ev1, done = jax.jit(play)(shaped)
    np.testing.assert_array_equal(ev0, ev1)  # the bonus does not change the kitchen
    np.testing.assert_allclose(r0, team0)
    np.testing.assert_allclose(team1, team0)
    counts = np.asarray(kitchen.event_counts(ev1))  # [T, E]
    episode = np.concatenate([[0], np.cumsum(np.asarray(done))[:-1]])
    want = np.zeros(300)
    for e in population.SOLO_EVENTS:
        for ep in (0, 1):
            hits = np.flatnonzero((counts[:, e] > 0) & (episode == ep))
            assert len(hits) >= 2  # the rule cooks a salad in every 70-step period
            want[hits[0]] += 0.5 * 20.0  # only the first time in each episode
    np.testing.assert_allclose(np.asarray(r1 - r0), want, atol=1e-4)
    sched = shaping_schedule(0.5, 10)  # 1 -> 0 over the first 5 updates
    scales = [float(sched(shaped, jnp.int32(u)).shaping.scale) for u in (0, 2, 5, 9)]
    np.testing.assert_allclose(scales, [1.0, 0.6, 0.0, 0.0])


def test_potential_shaping_telescopes_to_minus_the_start_potential():
    """gamma = 1: the shaping terms of an episode sum to Phi(end) - Phi(start), with
    Phi = 0 after the last step, so they add exactly -Phi(start) = the start's lettuce
    distance (the kitchen's periodic restarts happen inside the episode and telescope
    too)."""
    from jaxtrust.methods.coplay import make_shaping, solo_potential

    p = kitchen.make_params("resource_asymmetry", max_steps=90)
    params = PoolParams(
        env=p,
        pool=jnp.zeros(()),
        net_index=jnp.zeros(1, jnp.int32),
        greedy=jnp.ones(1, bool),
        beta=jnp.ones(1),
        probs=jnp.ones(1),
        model=jnp.zeros(()),
    )
    shaped = params.replace(shaping=make_shaping(potential=2.0, gamma=1.0))
    env = PoolKitchen(RulePartners(partners.policy_table(("pass_lettuce",))))

    def play(par, env=env):
        _, state = env.reset(jax.random.key(0), par)
        phi_start = solo_potential(state.env, p)

        def body(state, k):
            a = jax.random.randint(k, (), 0, 11)
            _, state, r, done, info = env.step(k, state, jnp.array([a]), par)
            return state, (r[0], info["team_reward"], solo_potential(state.env, p))

        return phi_start, jax.lax.scan(
            body, state, jax.random.split(jax.random.key(2), 90)
        )[1]

    phi_start, (r, team, phi) = jax.jit(play)(shaped)
    extra = np.asarray(r - team)
    assert float(phi_start) <= -10  # the learner starts 11 moves from the lettuce
    assert len(np.unique(np.round(extra, 4))) > 2  # the term moves with the learner
    np.testing.assert_allclose(extra.sum(), -2.0 * float(phi_start), atol=1e-3)
    # away from the episode's end each step's term is 2 * (Phi(s') - Phi(s))
    phis = np.concatenate([[float(phi_start)], np.asarray(phi)])
    np.testing.assert_allclose(extra[:-1], 2.0 * np.diff(phis)[:-1], atol=1e-4)
    # annealed away (scale 0) the term is gone, unless the env keeps the potential
    off = shaped.replace(shaping=shaped.shaping.replace(scale=jnp.float32(0.0)))
    _, (r0, team0, _) = jax.jit(play)(off)
    np.testing.assert_allclose(np.asarray(r0), np.asarray(team0))
    kept = PoolKitchen(
        RulePartners(partners.policy_table(("pass_lettuce",))), keep_potential=True
    )
    _, (r1, team1, _) = jax.jit(lambda par: play(par, kept))(off)
    np.testing.assert_allclose(np.asarray(r1 - team1), extra, atol=1e-4)


def test_own_credit_takes_the_partners_part_out_of_the_learners_reward():
    from jaxtrust.methods.coplay import make_shaping

    params = PoolParams(
        env=kitchen.make_params("resource_asymmetry", max_steps=140),
        pool=jnp.zeros(()),
        net_index=jnp.zeros(1, jnp.int32),
        greedy=jnp.ones(1, bool),
        beta=jnp.ones(1),
        probs=jnp.ones(1),
        model=jnp.zeros(()),
    )
    env = PoolKitchen(RulePartners(partners.policy_table(("make_clean_salad_alone",))))

    def play(par):  # the learner stays; the partner cooks and delivers alone
        _, state = env.reset(jax.random.key(0), par)

        def body(state, k):
            _, state, r, done, info = env.step(k, state, jnp.zeros(1, jnp.int32), par)
            return state, (r[0], info["team_reward"])

        return jax.lax.scan(body, state, jax.random.split(jax.random.key(1), 140))[1]

    full = params.replace(shaping=make_shaping(partner=1.0))
    half = params.replace(
        shaping=make_shaping(partner=1.0).replace(scale=jnp.float32(0.5))
    )
    r1, team = jax.jit(play)(full)
    r_half, _ = jax.jit(play)(half)
    assert float(team.sum()) > 0  # the partner's salads pay the team
    np.testing.assert_allclose(r1, -1.0)  # the learner's own credit: the step cost only
    # half of the partner's part (team + 1) stays in
    np.testing.assert_allclose(
        r_half, np.asarray(team) - 0.5 * (np.asarray(team) + 1.0), atol=1e-5
    )


def test_bench_coplay_refuses_bad_input_before_compiling(tmp_path, capsys):
    from jaxtrust.bench import cli as bench

    assert bench.main(["coplay", "--seeds", "0"]) == 2
    assert bench.main(["coplay", "--run", str(tmp_path)]) == 2
    assert bench.main(["coplay", "--learners", "pomdp,trustpomdpp"]) == 2
    assert bench.main(["gated", "--minibatch-size", "0"]) == 2
    assert bench.main(["coplay", "--mesh", "env=3"]) == 2
    assert bench.main(["coplay", "--mesh", "replicate=0"]) == 2
    err = capsys.readouterr().err
    assert "env=3 does not divide num_envs=256 (trustpomdp)" in err
    assert "replicate=0 must be at least 1" in err
    assert "--seeds must be at least 1" in err and "not a run directory" in err
    assert "unknown learner 'trustpomdpp'" in err and "--minibatch-size" in err


def test_tied_gate_init_starts_the_heads_blind_to_the_gates():
    net = make_network("abi_gated", 11, (128, 64), "tanh")
    tied = make_network("abi_gated", 11, (128, 64), "tanh", gate_init="tied")
    x = _obs(0.5, 0.5, 0.5)
    p, pt = net.init(jax.random.key(0), x), tied.init(jax.random.key(0), x)
    for head, layer in (("actor", "pi_0"), ("critic", "vf_0")):
        k, kt = p["params"][head][layer]["kernel"], pt["params"][head][layer]["kernel"]
        for s in range(3):  # minus rows equal plus rows only with the tied init
            plus, minus = (
                slice(128 * s, 128 * s + 64),
                slice(128 * s + 64, 128 * s + 128),
            )
            np.testing.assert_array_equal(kt[minus], kt[plus])
            assert not np.allclose(k[minus], k[plus])
    # a signal just below and just above 0.5 flips all three gates: the tied heads
    # barely notice (only the raw signals differ, by 0.02), the independent ones do
    lo, hi = _obs(0.49, 0.49, 0.49), _obs(0.51, 0.51, 0.51)
    d = lambda n, q: float(jnp.abs(n.apply(q, lo)[0] - n.apply(q, hi)[0]).max())  # noqa: E731
    assert d(tied, pt) < 0.01 * d(net, p)


def test_shared_gate_stream_passes_the_backbone_features_ungated():
    from jaxtrust.rl.networks import ABIGatedExtractor

    ext, shared = ABIGatedExtractor(), ABIGatedExtractor(shared=True)
    lo, hi = _obs(0.2, 0.2, 0.2), _obs(0.9, 0.9, 0.9)
    p = ext.init(jax.random.key(0), lo)
    f_lo, f_hi = shared.apply(p, lo), shared.apply(p, hi)  # the same backbone weights
    assert ext.apply(p, lo).shape[-1] == 390 and f_lo.shape[-1] == 390 + 64
    np.testing.assert_array_equal(f_lo[..., :384], ext.apply(p, lo)[..., :384])
    np.testing.assert_array_equal(f_lo[..., 384:448], f_hi[..., 384:448])  # not gated
    assert not np.allclose(f_lo[..., :384], f_hi[..., :384])  # the streams still are
    # the backbone output itself: with every gate high, the plus streams are f
    np.testing.assert_array_equal(f_hi[..., 384:448], f_hi[..., :64])
    net = make_network("abi_gated", 11, (128, 64), "tanh", gate_shared=True)
    q = net.init(jax.random.key(0), lo)
    assert q["params"]["actor"]["pi_0"]["kernel"].shape == (454, 128)


def test_gate_noise_replaces_only_the_belief_values_at_its_share_of_steps():
    from jaxtrust.methods.coplay import NoisyGateKitchen

    sig = jnp.array([0.9, 0.8, 0.7, 0.5, 0.4, 0.3])
    belief = Belief(
        init=lambda: jnp.zeros(()),
        step=lambda m, b, f, p: (b, sig),
        signals=lambda b: sig,
    )
    params = PoolParams(
        env=kitchen.make_params("resource_asymmetry", max_steps=400),
        pool=jnp.zeros(()),
        net_index=jnp.zeros(1, jnp.int32),
        greedy=jnp.ones(1, bool),
        beta=jnp.ones(1),
        probs=jnp.ones(1),
        model=jnp.zeros(()),
    )
    table = partners.policy_table(("pass_lettuce",))
    plain, noisy = (
        PoolKitchen(RulePartners(table), belief),
        NoisyGateKitchen(RulePartners(table), belief),
    )

    def play(env, noise=None):
        p = params.replace(noise=noise)
        _, state = env.reset(jax.random.key(0), p)

        def body(state, k):
            a = jax.random.randint(k, (), 0, 11)
            obs, state, r, done, _ = env.step(k, state, jnp.array([a]), p)
            return state, (obs[0], r[0])

        return jax.lax.scan(body, state, jax.random.split(jax.random.key(1), 400))[1]

    # the share is an input: one compiled program plays every share
    noisy_play = jax.jit(lambda noise: play(noisy, noise))
    (o0, r0), (o1, r1) = jax.jit(lambda: play(plain))(), noisy_play(jnp.float32(0.3))
    # at share 0 the noisy kitchen is the plain one, bit for bit
    o_zero, r_zero = noisy_play(jnp.float32(0.0))
    np.testing.assert_array_equal(np.asarray(o_zero), np.asarray(o0))
    np.testing.assert_array_equal(np.asarray(r_zero), np.asarray(r0))
    n = kitchen.OBS_DIM
    np.testing.assert_array_equal(np.asarray(r0), np.asarray(r1))  # the same kitchen
    np.testing.assert_array_equal(np.asarray(o0[:, :n]), np.asarray(o1[:, :n]))
    np.testing.assert_array_equal(
        np.asarray(o1[:, n + 3 :]), np.tile(sig[3:], (400, 1))
    )
    changed = np.asarray((o1[:, n : n + 3] != sig[:3]).all(1))
    assert 0.22 < changed.mean() < 0.38  # 0.3 of 400 steps, +-2.5 sd
    assert ((o1[:, n : n + 3] >= 0) & (o1[:, n : n + 3] <= 1)).all()
    np.testing.assert_array_equal(
        np.asarray(o1[~changed, n : n + 3]), np.tile(sig[:3], ((~changed).sum(), 1))
    )
    o2, _ = jax.jit(lambda: play(noisy.without_noise()))()  # what the summary plays
    np.testing.assert_array_equal(np.asarray(o2), np.asarray(o0))
