"""Coin game co-play (D.3, D.4): partner switching, belief timing, the tiny pipeline.

The co-play tests use untrained partners and an untrained belief model on the tiny
layout (12-step episodes): one compiled scan of random ego actions serves them all.
The pipeline fixture runs train.py --env coins --preset tiny with two seeds, then
eval.py.
"""

import json
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eval as evaluate
import train
from jaxtrust.coins import config as coin_config
from jaxtrust.coins import coplay, game, population, stage
from jaxtrust.eval import results as results_io
from jaxtrust.pipeline.config import from_dict, to_dict
from jaxtrust.rl.ppo import network_of
from jaxtrust.trust import belief as online_belief
from jaxtrust.trust import model as trust_model

CFG = coin_config.run_preset("tiny")
K = CFG.coins.partner_switch_episodes  # 5


@pytest.fixture(scope="module")
def trace():
    """Random ego actions beside untrained partners, belief on: per step [N, T]."""
    g = stage.game_params(CFG.coins)
    net = network_of(CFG.coins.ppo, game.NUM_ACTIONS)
    policy = jax.vmap(net.init, in_axes=(0, None))(
        jax.random.split(jax.random.key(0), len(population.PROFILES)),
        jnp.zeros(game.obs_dim(g)),
    )
    model = trust_model.init_params(
        jax.random.key(1), CFG.inference, "beta", game.PARTNER_FEATURES
    )
    env, params = coplay.make_env(CFG, stage.population(CFG.coins, policy), model)
    assert env.obs_dim == game.obs_dim(g) + 6 and env.switch_episodes == K

    def one(key):
        k0, k1 = jax.random.split(key)
        _, state = env.reset(k0, params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            a = jax.random.randint(ka, (1,), 0, game.NUM_ACTIONS)
            obs, new, _, done, info = env.step(ks, state, a, params)
            return new, dict(
                during=info["member"],
                after=new.member,
                done=done,
                switch=info["switch"],
                sig=info["signals"],
                obs_sig=obs[0, -6:],
                valid=new.belief.valid.sum(),
                evidence=new.belief.alpha + new.belief.beta,
                episodes=new.episodes,
            )

        return jax.lax.scan(body, state, jax.random.split(k1, 12 * K * 4))[1]

    out = jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(2), 16))
    return jax.device_get(out), np.asarray(
        online_belief.signals_of(
            online_belief.init_belief(CFG.inference, game.PARTNER_FEATURES),
            CFG.inference,
        )
    )


def test_partner_switches_every_five_episodes_and_only_then(trace):
    t, _ = trace
    done, switch = t["done"], t["switch"]
    ended = np.cumsum(done, axis=1)  # episodes finished up to and including each step
    assert ended[:, -1].min() >= 2 * K  # every env saw at least two switches
    # a switch is exactly the end of the 5th, 10th, ... episode
    np.testing.assert_array_equal(switch, done & (ended % K == 0))
    # the partner changes only at a switch ...
    changed = t["after"] != t["during"]
    assert not (changed & ~switch).any()
    # ... and there it is drawn afresh (uniform over 8: about 7 in 8 switches change it)
    assert 0.6 < changed[switch].mean() < 1.0
    # the env's own counter: episodes with this partner, 0 right after a switch
    np.testing.assert_array_equal(t["episodes"], np.where(switch, 0, ended % K))


def test_belief_updates_every_step_carries_over_episodes_and_resets_at_a_switch(trace):
    t, prior = trace
    switch, done = t["switch"], t["done"]
    # the learner's observation ends with the belief's six signals
    np.testing.assert_allclose(t["obs_sig"], t["sig"], atol=1e-6)
    # at a switch the belief restarts: empty history, prior signals
    assert (t["valid"][switch] == 0).all()
    np.testing.assert_allclose(
        t["sig"][switch], np.broadcast_to(prior, t["sig"][switch].shape)
    )
    # every other step is an update event: one more history row (up to the window),
    # more evidence (kappa > 0), also across the end of an episode with the same partner
    prev_valid = np.concatenate(
        [np.zeros_like(t["valid"][:, :1]), t["valid"][:, :-1]], 1
    )
    prev_ev = np.concatenate(
        [
            np.full_like(t["evidence"][:, :1], 2 * CFG.inference.prior),
            t["evidence"][:, :-1],
        ],
        1,
    )
    keep = ~switch
    np.testing.assert_array_equal(
        t["valid"][keep], np.minimum(prev_valid[keep] + 1, CFG.inference.window)
    )
    assert (t["evidence"][keep] > prev_ev[keep] + 1e-4).all()
    carried = done & ~switch
    assert carried.sum() > 0 and (t["valid"][carried] > 1).all()  # no reset there


# ---- the tiny pipeline --------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("coins_pipeline") / "run"
    assert (
        train.main(
            [
                "--env",
                "coins",
                "--preset",
                "tiny",
                "--seeds",
                "2",
                "--out",
                str(out),
                "--no-eval",
            ]
        )
        == 0
    )
    return out


@pytest.mark.slow
def test_trustpomdp_trains_through_the_engine(tiny_run):
    summary = json.loads((tiny_run / "summary.json").read_text())["stages"]
    assert set(summary) == set(coin_config.STAGES)
    rows = [
        json.loads(x) for x in (tiny_run / "metrics.jsonl").read_text().splitlines()
    ]
    ppo = CFG.trustor.ppo
    for method in coin_config.METHODS:
        chunks = [r for r in rows if r["stage"] == method]
        assert [r["chunk"] for r in chunks] == [1, 2]
        assert summary[method]["env_steps"] == 2 * ppo.total_steps  # two seeds
        assert summary[method]["seeds"] == 2 and len(summary[method]["digest"]) == 64
        assert np.isfinite(chunks[-1]["ego_return_per_episode"]).all()
        assert set(summary[method]["return_per_member"]) == {
            m.name for m in population.members()
        }
    from jaxtrust.coins import infer, trustor

    cfg = coin_config.load_run(tiny_run)
    _, tp = trustor.load_agents(cfg, tiny_run, "trustpomdp")
    _, pm = trustor.load_agents(cfg, tiny_run, "pomdp")
    # the gated network reads the six signals: 6 streams of 16 backbone features + 6
    kernel = tp["params"]["actor"]["pi_0"]["kernel"]
    assert kernel.shape == (2, 1, 6 * 16 + 6, 16)
    assert not np.array_equal(kernel[0], kernel[1])  # two seeds, two learners
    obs = game.obs_dim(stage.game_params(cfg.coins))
    assert (
        tp["params"]["extractor"]["backbone"]["backbone_0"]["kernel"].shape[-2] == obs
    )
    assert (
        pm["params"]["backbone"]["backbone_0"]["kernel"].shape[-2] == obs
    )  # no signals
    # the belief model reads the coin game's 4-number rows
    proj = infer.load(cfg, tiny_run)["params"]["proj"]["kernel"]
    assert proj.shape == (game.PARTNER_FEATURES, cfg.inference.hidden)


@pytest.mark.slow
def test_eval_writes_a_valid_coin_report(tiny_run):
    assert evaluate.main(["--run", str(tiny_run)]) == 0
    results = results_io.load_results(
        tiny_run / "results.json", methods=coin_config.METHODS
    )
    names = [m.name for m in population.members()]
    assert list(results["layouts"]) == ["tiny"]
    table = results["layouts"]["tiny"]["methods"]
    assert list(table) == ["trustpomdp", "pomdp"]
    for cell in table.values():
        # 2 seeds x 8 partners x 1 block of 5 episodes
        assert cell["n_seeds"] == 2 and cell["n_episodes"] == 2 * 8 * K
        assert set(cell["per_partner"]) == set(names)
    assert results["meta"]["partners"] == names and results["meta"]["env"] == "coins"
    assert len(results["layouts"]["tiny"]["tests"]) == 1
    text = (tiny_run / "report.md").read_text()
    assert "Fig. 20" in text and "Adaptation within a block" in text
    # partner rows carry the member's A,B,I label, not the kitchen's trustworthy flag
    assert "| partner | A,B,I |" in text and "| highA_lowB_lowI | 1,0,0 |" in text
    assert "| ? |" not in text
    assert (tiny_run / "figures" / "coin_team_reward.png").stat().st_size > 1000
    # a resumed run skips every finished stage
    assert (
        train.main(
            [
                "--env",
                "coins",
                "--preset",
                "tiny",
                "--seeds",
                "2",
                "--out",
                str(tiny_run),
                "--resume",
                "--no-eval",
            ]
        )
        == 0
    )


def test_config_round_trip_and_bad_requests(tmp_path, capsys):
    cfg = replace(CFG, seeds=3, ego_beta=0.5)
    assert (
        from_dict(json.loads(json.dumps(to_dict(cfg))), coin_config.CoinRunConfig)
        == cfg
    )
    assert coin_config.run_preset("fast").inference.window == 10  # D.3's 10 steps
    out = str(tmp_path / "r")
    assert (
        train.main(
            ["--env", "coins", "--preset", "tiny", "--out", out, "--stages", "pomdp"]
        )
        == 2
    )
    assert "needs stage coin_partners" in capsys.readouterr().err
    assert train.main(["--env", "coins", "--preset", "nope", "--out", out]) == 2
    assert (
        train.main(
            [
                "--env",
                "coins",
                "--preset",
                "tiny",
                "--out",
                out,
                "--set",
                "inference.window=12",
            ]
        )
        == 2
    )  # must match belief_window
    assert not (tmp_path / "r").exists()
