"""The gated network without the gated copies, and partners grouped by network: the
same functions as the reference implementations, on random inputs and parameters."""

import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxtrust.rl import checkpoint
from jaxtrust.rl.coplay import NetPartners
from jaxtrust.rl.grouped import grouped_apply, grouped_matmul, tile_layout
from jaxtrust.rl.networks import make_network, tie_gated_heads
from jaxtrust.rl.ppo import PPOConfig, agent_params_like

D = 85  # the kitchen's 79 numbers and the six signals
DATA = Path(__file__).parents[1] / "data" / "gated_checkpoints"

# every gate option: gating, gate_prior, gate_init, gate_shared
VARIANTS = [
    (net, prior, init, shared)
    for net, prior, init, shared in itertools.product(
        ("abi_gated", "abi_gated_continuous"),
        ("minus", "plus"),
        ("independent", "tied"),
        (False, True),
    )
    if not (net == "abi_gated_continuous" and prior == "plus")
]


def _inputs(n, key=1):
    x = jax.random.normal(jax.random.key(key), (n, D))
    # binary gates see both sides of 0.5 and 0.5 itself (gate_prior), continuous any
    # value
    v = jax.random.choice(
        jax.random.key(key + 1), jnp.array([0.1, 0.5, 0.5, 0.7, 0.99]), (n, 3)
    )
    return x.at[:, 79:82].set(v)


def _nets(name, prior, init, shared, heads=(128, 64)):
    kw = dict(gate_prior=prior, gate_init=init, gate_shared=shared)
    return {
        impl: make_network(name, 11, heads, "tanh", gate_impl=impl, **kw)
        for impl in ("copies", "grouped", "factored")
    }


def _random_params(net, key=0, scale=0.05):
    p = net.init(jax.random.key(key), jnp.zeros(D))
    leaves, tree = jax.tree.flatten(p)
    keys = jax.random.split(jax.random.key(key + 100), len(leaves))
    # random parameters near the scale of the initialisation (entries about
    # 1 / sqrt(fan-in)), not the initialisation itself (which ties rows for "tied")
    return jax.tree.unflatten(
        tree,
        [
            x + scale * jax.random.normal(k, x.shape)
            for x, k in zip(leaves, keys, strict=True)
        ],
    )


def _rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.maximum(jnp.max(jnp.abs(b)), 1e-12))


@pytest.mark.parametrize("name,prior,init,shared", VARIANTS)
def test_reformulated_gated_heads_equal_the_gated_copies(name, prior, init, shared):
    nets = _nets(name, prior, init, shared)
    p = _random_params(nets["copies"])
    # fewer rows than a tile (each row its own kernel), and several tiles
    xs = (_inputs(1), _inputs(300))

    @jax.jit  # one program for every form and size
    def outputs(p):
        return {impl: [net.apply(p, x) for x in xs] for impl, net in nets.items()}

    out = outputs(p)
    for impl in ("grouped", "factored"):
        for (logits, value), (ref_l, ref_v) in zip(
            out[impl], out["copies"], strict=True
        ):
            assert _rel(logits, ref_l) < 1e-5 and _rel(value, ref_v) < 1e-5, impl


@pytest.mark.parametrize("name", ["abi_gated", "abi_gated_continuous"])
def test_reformulated_gradients_equal_the_gated_copies_under_vmap_over_seeds(name):
    nets = _nets(name, "minus", "independent", False, heads=(32, 16))
    # two seeds: stacked parameters and inputs, as the stages vmap them
    ps = jax.tree.map(
        lambda a, b: jnp.stack([a, b]),
        _random_params(nets["copies"], 0),
        _random_params(nets["copies"], 1),
    )
    xs = jnp.stack([_inputs(200, 1), _inputs(200, 7)])

    def loss(net):
        def f(p, x):
            logits, value = net.apply(p, x)
            return jnp.sum(jnp.tanh(logits) * jnp.arange(11)) + jnp.sum(value**2)

        return jax.jit(jax.vmap(jax.value_and_grad(f)))

    ref_v, ref_g = loss(nets["copies"])(ps, xs)
    for impl in ("grouped", "factored"):
        v, g = loss(nets[impl])(ps, xs)
        assert _rel(v, ref_v) < 1e-5
        for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(ref_g), strict=True):
            assert _rel(a, b) < 1e-4, impl


@pytest.mark.parametrize(
    "name, shared",
    itertools.product(("abi_gated", "abi_gated_continuous"), (False, True)),
)
def test_tying_independent_heads_gives_the_tied_initialisation(name, shared):
    """A sweep's rows start "independent" and tie their own heads
    (trustor.ROW_INIT): tie_gated_heads of the independent init equals the tied init
    from the same keys, leaf for leaf, under a leading agents axis too."""
    obs = jnp.zeros((kitchen_obs_dim() + 6,))
    nets = {
        g: make_network(name, 11, (128, 64), "tanh", (64, 64), "minus", g, shared)
        for g in ("independent", "tied")
    }
    keys = jax.random.split(jax.random.key(5), 2)
    init = {g: jax.vmap(n.init, in_axes=(0, None))(keys, obs) for g, n in nets.items()}
    tied = tie_gated_heads(init["independent"], 64)
    for a, b in zip(jax.tree.leaves(tied), jax.tree.leaves(init["tied"]), strict=True):
        np.testing.assert_array_equal(a, b)
    kernel = init["tied"]["params"]["actor"]["pi_0"]["kernel"]  # [2, in, 128]
    np.testing.assert_array_equal(kernel[:, 64:128], kernel[:, :64])  # minus = plus
    assert not np.array_equal(
        init["independent"]["params"]["actor"]["pi_0"]["kernel"][:, 64:128],
        kernel[:, :64],
    )


def kitchen_obs_dim() -> int:
    from jaxtrust.kitchen import env as kitchen

    return kitchen.OBS_DIM


def test_the_grouped_network_has_the_parameters_of_the_reference():
    nets = _nets("abi_gated", "minus", "tied", True)
    a = nets["copies"].init(jax.random.key(3), jnp.zeros(D))
    b = nets["grouped"].init(jax.random.key(3), jnp.zeros(D))
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize(
    "name,kw", [("abi_gated", {}), ("abi_gated_continuous", {"gate_shared": True})]
)
def test_a_checkpoint_saved_before_the_reformulation_gives_the_same_actions(name, kw):
    """tests/data/gated_checkpoints was written by the code that built the 390 gated
    features (parameters, inputs and the outputs that code computed)."""
    net = make_network(name, 11, (32, 16), "tanh", backbone=(16, 16), **kw)
    cfg = PPOConfig(
        network=name,
        hidden=(32, 16),
        backbone=(16, 16),
        gate_shared=kw.get("gate_shared", False),
    )
    like = {
        "params": jax.tree.map(
            lambda s: np.zeros(s.shape[1:], s.dtype), agent_params_like(cfg, 11, D, 1)
        ),
        "obs": np.zeros((40, D), np.float32),
        "logits": np.zeros((40, 11), np.float32),
        "value": np.zeros((40,), np.float32),
    }
    saved = checkpoint.restore(str(DATA / name), 0, like)
    logits, value = jax.jit(net.apply)(saved["params"], saved["obs"])
    assert _rel(logits, saved["logits"]) < 1e-5 and _rel(value, saved["value"]) < 1e-5
    np.testing.assert_array_equal(np.argmax(logits, -1), np.argmax(saved["logits"], -1))


@settings(max_examples=12, deadline=None)
@given(
    n=st.integers(1, 60),
    g=st.integers(1, 9),
    tile=st.sampled_from([2, 4, 16]),
    crowd=st.booleans(),
    seed=st.integers(0, 1000),
)
def test_grouped_matmul_is_each_rows_own_product(n, g, tile, crowd, seed):
    rng = np.random.default_rng(seed)
    # crowd: every row in one group (the largest padding); else any split, empty
    # groups too
    group = np.full(n, rng.integers(g)) if crowd else rng.integers(0, g, n)
    x = rng.normal(size=(n, 3)).astype(np.float32)
    k = rng.normal(size=(g, 3, 5)).astype(np.float32)
    out = grouped_matmul(
        jnp.asarray(x), jnp.asarray(group, jnp.int32), jnp.asarray(k), tile
    )
    want = np.einsum("nk,nkh->nh", x, k[group])
    np.testing.assert_allclose(np.asarray(out), want, rtol=1e-5, atol=1e-5)


def test_tile_layout_places_every_row_once_in_a_tile_of_its_group():
    group = jnp.array(
        [2, 0, 2, 2, 1, 2, 0, 2, 2], jnp.int32
    )  # 2 of group 0, 1 of 1, 6 of 2
    num_tiles, slot, source, tile_group = tile_layout(group, 4, tile=2)
    # ceil(9 / 2) + 4 - 1 = 8 tiles; groups 0, 1, 2 need 1, 1 and 3 tiles
    assert num_tiles == 8
    np.testing.assert_array_equal(tile_group, [0, 1, 2, 2, 2, 3, 3, 3])
    assert len(set(np.asarray(slot).tolist())) == 9
    np.testing.assert_array_equal(np.asarray(source)[np.asarray(slot)], np.arange(9))
    np.testing.assert_array_equal(np.asarray(tile_group)[np.asarray(slot) // 2], group)
    assert int(jnp.sum(source == 9)) == 16 - 9  # the empty places


def _pool(members=6):
    net = make_network("mlp", 11, (16, 16), "tanh")
    pool = jax.vmap(net.init, in_axes=(0, None))(
        jax.random.split(jax.random.key(4), members), jnp.zeros(79)
    )
    return net, pool


def test_grouped_partners_give_the_logits_of_every_network_then_select():
    net, pool = _pool(25)
    obs = jax.random.normal(jax.random.key(1), (130, 79))
    idx = jax.random.randint(jax.random.key(2), (130,), 0, 25)

    def logits(partners, pool):
        return jax.vmap(partners.logits, in_axes=(None, 0, 0))(pool, idx, obs)

    new = jax.jit(lambda p: logits(NetPartners(net), p))
    ref = jax.jit(lambda p: logits(NetPartners(net, grouped=False), p))
    assert _rel(new(pool), ref(pool)) < 1e-6
    # one pool per seed (FCP's and MEP's learners carry theirs), vmapped over the seeds
    pools = jax.tree.map(lambda x: jnp.stack([x, 1.5 * x]), pool)
    a, b = jax.jit(jax.vmap(new))(pools), jax.jit(jax.vmap(ref))(pools)
    assert _rel(a, b) < 1e-6 and _rel(a[0], a[1]) > 1e-3


def test_grouped_apply_runs_each_member_only_on_its_rows():
    """A member's function sees only rows of its own group (and zero padding)."""
    stacked = jnp.arange(4.0)  # member m adds 10 * m
    group = jnp.array([3, 3, 1, 3, 0, 3, 3], jnp.int32)
    x = jnp.arange(7.0)[:, None]
    out = grouped_apply(lambda m, rows: rows + 10 * m, stacked, group, x, tile=2)
    np.testing.assert_array_equal(out[:, 0], np.arange(7.0) + 10 * np.asarray(group))


@pytest.mark.parametrize(
    "probs",
    [
        np.full(25, 1 / 25),  # FCP: uniform over 25
        # MEP: rank^beta (beta 3) over 5 partners
        np.arange(1, 6) ** 3 / np.sum(np.arange(1, 6) ** 3),
    ],
)
def test_partner_draws_follow_the_pools_probabilities(probs):
    from scipy.stats import chisquare

    from jaxtrust.kitchen import env as kitchen
    from jaxtrust.methods.coplay import PoolKitchen
    from jaxtrust.rl.coplay import PoolParams

    net, pool = _pool(len(probs))
    m = len(probs)
    params = PoolParams(
        env=kitchen.make_params("resource_asymmetry", max_steps=3),
        pool=pool,
        net_index=jnp.arange(m),
        greedy=jnp.zeros(m, bool),
        beta=jnp.ones(m),
        probs=jnp.asarray(probs, jnp.float32),
        model=jnp.zeros(()),
    )
    env = PoolKitchen(NetPartners(net))

    def draws(key):  # the draw at reset and the redraw at the end of the 3-step episode
        k0, k1, k2, k3 = jax.random.split(key, 4)
        _, s = env.reset(k0, params)
        first = s.member
        for k in (k1, k2, k3):
            _, s, _, _, _ = env.step(k, s, jnp.zeros(1, jnp.int32), params)
        return first, s.member

    first, redrawn = jax.jit(jax.vmap(draws))(
        jax.random.split(jax.random.key(11), 4000)
    )
    for members in (first, redrawn):
        counts = np.bincount(np.asarray(members), minlength=m)
        assert counts.sum() == 4000
        assert chisquare(counts, 4000 * probs).pvalue > 0.01


def _tiny_coplay(method, reference: bool):
    """A tiny co-play run (the tiny preset's learner of `method`, random trustee
    networks and belief model): its metrics and final learners."""
    from jaxtrust.bench.coplay import REFERENCE
    from jaxtrust.kitchen import env as kitchen
    from jaxtrust.methods import trustor
    from jaxtrust.pipeline import config
    from jaxtrust.rl.ppo import network_of
    from jaxtrust.trust import model as trust_model
    from jaxtrust.trust import population

    cfg = config.preset("tiny")
    if reference:
        cfg = config.apply_overrides(cfg, list(REFERENCE))

    def make_env(cfg, _, with_belief):
        tnet = network_of(cfg.trustee.ppo, kitchen.NUM_HL_ACTIONS)
        pool = jax.vmap(tnet.init, in_axes=(0, None))(
            jax.random.split(jax.random.key(0), len(population.PROFILES)),
            jnp.zeros(kitchen.OBS_DIM),
        )
        return trustor.pool_env(
            cfg,
            pool,
            trust_model.init_params(jax.random.key(1), cfg.inference),
            with_belief,
        )

    init, chunk, chunks, _ = trustor.build(cfg, method, Path("."), make_env).program
    rs, rows = init(), []
    for _ in range(chunks):
        rs, metrics = chunk(rs)
        rows.append(metrics)
    metrics = jax.tree.map(lambda *x: np.concatenate(x, axis=1), *rows)
    return metrics, rs.agents.params


def test_a_tiny_coplay_run_learns_as_with_the_reference_implementations():
    """The gated copies and every partner network on every env against the grouped
    forms (trustpomdp has both; FCP's 25 partners are held to the reference's logits
    above): the same learning curve and learners, to float tolerance."""
    new_m, new_p = _tiny_coplay("trustpomdp", reference=False)
    ref_m, ref_p = _tiny_coplay("trustpomdp", reference=True)
    for key in ("mean_team_reward", "pg_loss", "v_loss", "entropy", "grad_norm"):
        np.testing.assert_allclose(
            np.asarray(new_m[key]),
            np.asarray(ref_m[key]),
            rtol=1e-4,
            atol=1e-6,
            err_msg=key,
        )
    for a, b in zip(jax.tree.leaves(new_p), jax.tree.leaves(ref_p), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)
