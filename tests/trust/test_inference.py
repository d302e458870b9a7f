"""The ABI inference model: Eq. 5 loss, masks, training, Eq. 6 online belief, the
stage."""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import eval as eval_cli
from jaxtrust.pipeline import config
from jaxtrust.rl import checkpoint
from jaxtrust.trust import belief as online_belief
from jaxtrust.trust import inference as inf
from jaxtrust.trust import inference_data, trustees
from jaxtrust.trust import model as trust_model

# small windows, all three different from each other and from T, to exercise the masks
ICFG = config.InferenceConfig(
    window=8, k_a=3, k_b=8, k_i=5, epochs=1, epochs_per_chunk=1
)
PARAMS = trust_model.init_params(jax.random.key(1), ICFG)
RAW = jax.jit(lambda p, x, v: trust_model.make_model(ICFG).apply(p, x, v))
STEP = jax.jit(lambda p, b, f, d: online_belief.belief_step(p, b, f, d, ICFG))
VSTEP = jax.jit(
    jax.vmap(
        lambda p, b, f, d: online_belief.belief_step(p, b, f, d, ICFG),
        in_axes=(None, 0, 0, 0),
    )
)


def test_kl_to_uniform_matches_scipy():
    ab = np.array([(1.0, 1.0), (0.5, 2.0), (3.0, 7.0), (20.0, 0.3), (1e-4 + 0.7, 45.0)])
    got = np.asarray(
        trust_model.kl_uniform(jnp.asarray(ab[:, 0]), jnp.asarray(ab[:, 1]))
    )
    # KL(q || U(0, 1)) = E_q[log q] = -differential entropy of q
    want = [-stats.beta(a, b).entropy() for a, b in ab]
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-5)
    assert got[0] == pytest.approx(0.0, abs=1e-6) and (got[1:] > 0).all()


def test_beta_loss_is_bce_of_the_mean_plus_lambda_kl():
    raw = jnp.array([[[0.3, -1.0], [2.0, 0.5], [0.0, 0.0]]])  # [1, 3, 2]
    y = jnp.array([[1.0, 0.0, 1.0]])
    loss, (bce, kl) = trust_model.beta_loss(raw, y, ICFG)
    a, b = (
        np.log1p(np.exp(np.asarray(raw[0, :, 0]))) + 1e-4,
        np.log1p(np.exp(np.asarray(raw[0, :, 1]))) + 1e-4,
    )
    p = a / (a + b)
    want_bce = -np.where(np.asarray(y[0]) == 1, np.log(p), np.log(1 - p))
    np.testing.assert_allclose(bce, want_bce, rtol=1e-5)
    np.testing.assert_allclose(
        loss, (want_bce + 1e-3 * np.asarray(kl)).sum(), rtol=1e-5
    )


def _snapshot(key, valid_rows):
    x = jax.random.uniform(key, (ICFG.window, 6))
    valid = jnp.arange(ICFG.window) >= ICFG.window - valid_rows
    return jnp.where(valid[:, None], x, 0.0), valid


def test_masks_hide_padding_and_rows_outside_each_window():
    x, valid = _snapshot(jax.random.key(2), 6)  # rows 0, 1 are padding
    base = np.asarray(RAW(PARAMS, x, valid))  # [3, 2]: A (k 3), B (k 8), I (k 5)
    # padding: any values there change nothing, bit for bit
    padded = x.at[:2].set(jax.random.normal(jax.random.key(3), (2, 6)) * 50)
    np.testing.assert_array_equal(RAW(PARAMS, padded, valid), base)
    # row of age 4 (index T-1-4 = 3): outside A's window, inside B's and I's
    old = np.asarray(RAW(PARAMS, x.at[3].add(1.0), valid))
    np.testing.assert_array_equal(old[0], base[0])
    assert np.abs(old[1:] - base[1:]).min(axis=-1).min() > 1e-6
    # row of age 6 (index 1, made valid): only B's window of 8 reaches it
    valid7 = valid.at[1].set(True)
    b7 = np.asarray(RAW(PARAMS, x, valid7))
    older = np.asarray(RAW(PARAMS, x.at[1].add(1.0), valid7))
    np.testing.assert_array_equal(older[[0, 2]], b7[[0, 2]])
    assert np.abs(older[1] - b7[1]).min() > 1e-6
    # the most recent row reaches every dimension
    new = np.asarray(RAW(PARAMS, x.at[-1].add(1.0), valid))
    assert np.abs(new - base).min(axis=-1).min() > 1e-6


def test_literal_variant_lets_old_rows_reach_a_through_the_encoder():
    lit = dataclasses.replace(ICFG, window_in_encoder=False)
    params = trust_model.init_params(jax.random.key(1), lit)
    x, valid = _snapshot(jax.random.key(2), 8)
    fn = trust_model.make_model(lit).apply
    a = np.asarray(fn(params, x, valid))
    b = np.asarray(fn(params, x.at[3].add(1.0), valid))  # outside A's pooling window
    assert np.abs(a[0] - b[0]).max() > 1e-6  # B.3 read literally: context leaks in


@pytest.mark.slow
def test_loss_falls_on_a_visible_synthetic_task():
    icfg = dataclasses.replace(
        ICFG, k_i=8, epochs=40, epochs_per_chunk=40, minibatch=64, lr=3e-3
    )  # two distinct windows: a smaller program
    n = 256
    x = jax.random.uniform(jax.random.key(4), (n, icfg.window, 6))
    valid = jnp.ones((n, icfg.window), bool)
    # A: most recent row's column 0; B: column 1 of the row of age 6; I: column 2, age 1
    y = jnp.stack([x[:, -1, 0] > 0.5, x[:, -7, 1] > 0.5, x[:, -2, 2] > 0.5], -1)
    data = inference_data.Dataset(
        x, valid, y.astype(jnp.float32), jnp.zeros(n, jnp.int32), jnp.ones(n, jnp.int32)
    )
    init, chunk, _ = inf.make_chunk(icfg, n)
    _, m = jax.jit(chunk)(init(jax.random.key(5)), data)
    for v in ("beta", "sigmoid"):
        loss = np.asarray(m[f"loss_{v}"])
        assert loss[:4].mean() > 1.9 and loss[-4:].mean() < 0.6 * loss[:4].mean(), v
    assert (
        np.asarray(m["finite"]).all()
        and np.asarray(m["bce_beta"])[-4:].mean(0).max() < 0.4
    )


def test_eq6_and_signals_on_hand_values():
    a, b = online_belief.smooth(
        jnp.ones(3),
        jnp.ones(3),
        jnp.array([0.8, 0.5, 0.1]),
        jnp.array([2.0, 1.0, 0.5]),
        0.999,
    )
    # alpha = 0.999 + kappa mu, beta = 0.999 + kappa (1 - mu)
    np.testing.assert_allclose(a, [2.599, 1.499, 1.049], rtol=1e-6)
    np.testing.assert_allclose(b, [1.399, 1.499, 1.449], rtol=1e-6)
    sig = online_belief.signals_of(online_belief.Belief(None, None, a, b), ICFG)
    # S = 3.998, 2.998, 2.498; E = S - 2; conf = E / (E + 10)
    np.testing.assert_allclose(
        sig,
        [
            2.599 / 3.998,
            0.5,
            1.049 / 2.498,
            1.998 / 11.998,
            0.998 / 10.998,
            0.498 / 10.498,
        ],
        rtol=1e-5,
    )
    np.testing.assert_allclose(
        online_belief.signals_of(online_belief.init_belief(ICFG)), [0.5] * 3 + [0.0] * 3
    )


def test_belief_changes_only_at_put_downs_and_matches_the_snapshots():
    feats = jax.random.uniform(jax.random.key(6), (12, 6))
    put = np.array([0, 0, 1, 0, 0, 0, 0, 0, 0, 1, 0, 1], bool)
    b, prev = (
        online_belief.init_belief(ICFG),
        np.asarray(online_belief.signals_of(online_belief.init_belief(ICFG), ICFG)),
    )
    snaps = inference_data.episode_snapshots(feats, jnp.asarray(put), ICFG.window, 4)
    j = 0
    for t in range(12):
        old = b
        b, sig = STEP(PARAMS, b, feats[t], put[t])
        sig = np.asarray(sig)
        assert np.array_equal(np.asarray(b.history[-1]), np.asarray(feats[t]))
        if put[t]:  # the belief's history is the training snapshot of this put-down
            np.testing.assert_array_equal(b.valid, snaps.valid[j])
            np.testing.assert_array_equal(
                jnp.where(b.valid[:, None], b.history, 0), snaps.x[j]
            )
            mu, kappa = online_belief.evidence(PARAMS, b.history, b.valid, ICFG)
            want = online_belief.smooth(old.alpha, old.beta, mu, kappa, ICFG.rho)
            np.testing.assert_allclose(b.alpha, want[0], rtol=1e-6)
            assert np.abs(sig - prev)[3:].min() > 0 and (np.asarray(kappa) <= 2.0).all()
            j += 1
        else:
            np.testing.assert_array_equal(sig, prev)
            np.testing.assert_array_equal(b.alpha, old.alpha)
        prev = sig
    assert j == 3 and not bool(snaps.ok[3])
    assert np.asarray(online_belief.reset_belief(b, True, ICFG).valid).sum() == 0


def test_belief_step_static_shapes_vmap_equals_loop():
    n = 4
    beliefs = jax.tree.map(
        lambda x: jnp.broadcast_to(x, (n,) + x.shape), online_belief.init_belief(ICFG)
    )
    feats = jax.random.uniform(jax.random.key(7), (3, n, 6))
    put = jnp.array(
        [
            [True, False, True, False],
            [True, True, False, False],
            [False, True, True, False],
        ]
    )
    singles = [online_belief.init_belief(ICFG) for _ in range(n)]
    for t in range(3):
        beliefs, sig = VSTEP(PARAMS, beliefs, feats[t], put[t])
        assert sig.shape == (n, 6) and beliefs.history.shape == (n, ICFG.window, 6)
        for e in range(n):
            singles[e], s1 = STEP(PARAMS, singles[e], feats[t, e], put[t, e])
            np.testing.assert_allclose(sig[e], s1, rtol=1e-5, atol=1e-6)
    assert beliefs.alpha.dtype == jnp.float32 and np.asarray(sig[3, 3:]).max() == 0.0


@pytest.fixture(scope="module")
def stage_run(tmp_path_factory):
    """A tiny run whose trustee pairs are random networks of the trained pairs' shapes
    (training them, or even jitting PPO's init, would take most of a minute)."""
    cfg = config.preset("tiny")
    cfg = dataclasses.replace(
        cfg,
        seed=3,
        inference=dataclasses.replace(
            cfg.inference, epochs=2, epochs_per_chunk=1, eval_episodes=2
        ),
    )
    run = tmp_path_factory.mktemp("runs") / "tiny"
    run.mkdir()
    checkpoint.write_json(str(run / "config.json"), config.to_dict(cfg))
    shapes = jax.eval_shape(
        lambda: trustees.build(cfg).init().agents.params
    )  # traced only
    rng = np.random.default_rng(0)
    pairs = jax.tree.map(lambda s: rng.normal(0, 0.5, s.shape).astype(s.dtype), shapes)
    checkpoint.save(str(run / "models" / "trustees"), 0, pairs)
    summary = inf.train(cfg, run, resume=False, log=lambda m: None)
    return cfg, run, summary


@pytest.mark.slow
def test_stage_writes_models_and_resumes_bit_identical(stage_run, tmp_path):
    cfg, run, summary = stage_run
    assert checkpoint.all_steps(str(run / "checkpoints" / "inference")) == [1, 2]
    assert summary["snapshots"]["snapshots"] > 0 and len(summary["digest"]) == 64
    assert set(summary["heldout"]) == {"beta", "sigmoid"}
    beta = trust_model.load(cfg, run)
    assert beta["params"]["outputs"]["kernel"].shape == (3, 64, 2)
    assert trust_model.load(cfg, run, "sigmoid")["params"]["outputs"][
        "kernel"
    ].shape == (3, 64, 1)
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    shutil.rmtree(copy / "checkpoints" / "inference" / "2")  # killed after chunk 1
    again = inf.train(cfg, copy, resume=True, log=lambda m: None)
    assert again["resumed_from"] == 1 and again["digest"] == summary["digest"]


@pytest.mark.slow
def test_eval_inference_report(stage_run, capsys):
    cfg, run, _ = stage_run
    assert eval_cli.main(["--run", str(run), "--inference"]) == 0
    res = json.loads((run / "inference_report.json").read_text())
    assert set(res["by_snapshots_seen"]["beta"]) == {"1", "2", "3", "5", "10+"}
    assert len(res["members"]) == 10 and res["data"]["episodes_per_member"] == 2
    for v in ("beta", "sigmoid"):
        m = res["metrics"][v]["B"]
        assert m["n"] == res["data"]["snapshots"] and 0 <= m["brier"] <= 1
    assert "| B | sigmoid |" in capsys.readouterr().out
    assert (run / "inference_report.md").read_text().startswith("ABI inference")


@pytest.mark.slow
def test_eval_inference_on_another_populations_trustees(stage_run, tmp_path, capsys):
    cfg, run, _ = stage_run
    assert eval_cli.main(["--run", str(run), "--inference"]) == 0
    own = json.loads((run / "inference_report.json").read_text())
    # the same population through the option: the same episodes, the same report
    argv = ["--run", str(run), "--inference", "--heldout-from", str(run)]
    assert eval_cli.main(argv) == 0
    same = json.loads((run / f"inference_report_from_{run.name}.json").read_text())
    assert same["metrics"] == own["metrics"] and same["data"] == own["data"]
    assert same["heldout_population"] == str(run) and own["heldout_population"] is None
    # another population: its own trustees (other random pairs) give other episodes
    other = tmp_path / "other"
    shutil.copytree(run, other)
    shutil.rmtree(other / "models" / "trustees")
    rng = np.random.default_rng(1)
    pairs = trustees.load_pairs(cfg, run)
    pairs = jax.tree.map(lambda x: rng.normal(0, 0.5, x.shape).astype(x.dtype), pairs)
    checkpoint.save(str(other / "models" / "trustees"), 0, pairs)
    argv = ["--run", str(run), "--inference", "--heldout-from", str(other)]
    assert eval_cli.main(argv) == 0
    res = json.loads((run / "inference_report_from_other.json").read_text())
    assert res["data"] != own["data"] or res["metrics"] != own["metrics"]
    assert "another population" in (run / "inference_report_from_other.md").read_text()
    capsys.readouterr()
    assert eval_cli.main(["--run", str(run), "--heldout-from", str(other)]) == 2
    assert "an option of --inference" in capsys.readouterr().err
