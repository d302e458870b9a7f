"""Replicate populations of the coin game: the pooled evaluation's units, pairs and
tests, and the requests it refuses."""

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats as sps

import eval as eval_cli
import train
from jaxtrust.coins import coplay, evaluate, repeated, replicates
from jaxtrust.coins.config import run_preset

NAMES = [m.name for m in repeated.members()]


def fake_records(rng, seeds, shift, rounds=3, episodes=4):
    """evaluate_method-like records [seeds, 8, episodes]: pomdp ~ N(10, 1) and
    trustpomdp the same draw plus `shift` [8] (0 stays exactly 0) with a little noise
    per learner."""
    base = rng.normal(10.0, 1.0, (seeds, 8, episodes))
    noise = rng.normal(0.0, 0.05, (seeds, 8, 1)) * (shift[None, :, None] != 0)
    out = {}
    for method, add in (("pomdp", 0.0), ("trustpomdp", shift[None, :, None] + noise)):
        rec = {"objective": base + add, "team": 2 * (base + add)}
        for k in coplay.ROUND_KEYS:
            rec[f"rounds/{k}"] = np.ones((seeds, 8, episodes, rounds)) / rounds
        out[method] = rec
    return out


@pytest.fixture()
def fake_set(tmp_path, monkeypatch):
    """A set of three populations whose records are synthetic: TrustPOMDP ahead by
    2 beside the reciprocators and the deceivers, level beside the thieves."""
    rng = np.random.default_rng(0)
    shift = np.array([0.0 if n.endswith("_thief") else 2.0 for n in NAMES])
    cfg = replace(run_preset("tiny"), seeds=4)
    cfg = replace(cfg, coins=replace(cfg.coins, rounds=3))
    runs = [tmp_path / f"p{k}" for k in range(3)]
    for r in runs:
        r.mkdir()
        (r / "config.json").write_text(json.dumps({"env": "coins"}))
    replicates.write_index(tmp_path, runs, [0, 1, 2])
    played = {
        r: (cfg, repeated.members(), 1, fake_records(rng, 4, shift)) for r in runs
    }
    monkeypatch.setattr(evaluate, "play_run", lambda run, episodes=None: played[run])
    monkeypatch.setattr(evaluate, "write_run", lambda *a: None)
    return tmp_path, played


def test_pooled_units_are_population_seed_pairs_with_holm(fake_set):
    out, played = fake_set
    assert eval_cli.main(["--run", str(out)]) == 0
    res = json.loads((out / "replicates.json").read_text())
    obj = res["objective"]
    assert set(obj) == set(NAMES) | {"pooled"}
    for n in NAMES:
        assert obj[n]["n"] == 12  # 3 populations x 4 seeds
    # the pairs: each unit's difference is the shift exactly
    tft = obj["highA_highB_highI_tft"]["difference"]
    assert tft["mean"] == pytest.approx(2.0, abs=0.05) and 1.9 < tft["ci95"][0] < 2
    thief = obj["highA_lowB_highI_thief"]
    assert thief["difference"]["mean"] == pytest.approx(0.0, abs=1e-9)
    assert thief["t_p"] == 1.0
    # the pooled row is over the units' means over all types, against scipy
    a = np.concatenate([p[3]["trustpomdp"]["objective"] for p in played.values()])
    b = np.concatenate([p[3]["pomdp"]["objective"] for p in played.values()])
    want = sps.ttest_rel(a.mean((1, 2)), b.mean((1, 2))).pvalue
    assert obj["pooled"]["t_p"] == pytest.approx(want)
    assert obj["pooled"]["t_p_holm"] >= obj["pooled"]["t_p"]
    exp = res["expectation"]
    assert exp["holds"] and not exp["below"]
    assert set(exp["above"]) == {n for n in NAMES if not n.endswith("_thief")}
    team = res["team"]["highA_highB_highI_tft"]["difference"]["mean"]
    assert team == pytest.approx(2 * tft["mean"])
    rows = (out / "replicates.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 3 * 2 * 4 * 8  # rewards x pops x methods x seeds x 8
    report = (out / "report.md").read_text()
    assert "3 replicate populations x 4 seeds" in report and "Round by round" in report
    assert (out / "figures" / "replicates_objective.png").is_file()


def test_a_set_listing_a_run_that_is_not_a_coin_run_stops(fake_set, capsys):
    out, _ = fake_set
    (out / "p1" / "config.json").write_text(json.dumps({"env": "kitchen"}))
    assert eval_cli.main(["--run", str(out)]) == 2
    assert "not coin runs" in capsys.readouterr().err


@pytest.mark.parametrize(
    "flags, words",
    [
        (["--grid", "trustor.ppo.lr=1e-3,2e-3"], "--grid is for the kitchen"),
        (["--ablation", "gates"], "--ablation is for the kitchen"),
        (["--max-batch", "2"], "--max-batch is for the kitchen"),
        (["--populations", "0"], "--populations must be at least 1"),
    ],
)
def test_coin_runs_refuse_kitchen_sweeps(tmp_path, capsys, flags, words):
    out = tmp_path / "r"
    argv = ["--env", "coins", "--preset", "tiny", "--out", str(out), *flags]
    assert train.main(argv) == 2
    assert words in capsys.readouterr().err
    assert not out.exists()


def test_populations_train_as_runs_of_their_own_and_resume(tmp_path, capsys):
    out = tmp_path / "set"
    base = ["--env", "coins", "--preset", "tiny", "--set", "coins.rounds=2"]
    argv = [*base, "--out", str(out), "--stages", "coin_partners"]
    assert train.main([*argv, "--populations", "2"]) == 0
    index = json.loads((out / "populations.json").read_text())
    assert index == {"populations": ["p0", "p1"], "seeds": [0, 1]}
    seeds = [
        json.loads((out / p / "config.json").read_text())["seed"]
        for p in "p0 p1".split()
    ]
    assert seeds == [0, 1]
    done = (out / "p0" / "summary.json").read_text()
    # a third population on --resume: the first two are skipped, the third starts
    capsys.readouterr()
    assert train.main([*argv, "--populations", "3", "--resume"]) == 0
    err = capsys.readouterr().err
    assert err.count("already done; skipped") == 2
    assert (out / "p2" / "summary.json").is_file()
    assert (out / "p0" / "summary.json").read_text() == done
    assert json.loads((out / "populations.json").read_text())["seeds"] == [0, 1, 2]
    assert replicates.is_replicate_set(out) and evaluate.is_coin_run(out / "p2")


def test_a_runs_expectation_is_its_objectives_and_the_team_rewards_beside_it(tmp_path):
    """With the ego's own reward, meta.expectation judges the objective and
    meta.expectation_team_reward the team reward (synthetic records: TrustPOMDP
    ahead by 2 on the objective beside all but the thieves, behind by 2 on the team
    reward everywhere)."""
    rng = np.random.default_rng(2)
    cfg = replace(run_preset("tiny"), seeds=2)
    cfg = replace(cfg, coins=replace(cfg.coins, rounds=3))
    shift = np.array([0.0 if n.endswith("_thief") else 2.0 for n in NAMES])
    recs = fake_records(rng, 2, shift, episodes=40)
    for method, rec in recs.items():
        rec["team"] = rng.normal(0.0, 0.1, rec["objective"].shape)
        rec["team"] -= 2.0 * (method == "trustpomdp")
        for k in ("ego", "steps", "ego_own", "ego_stole", "partner_own"):
            rec[k] = np.ones_like(rec["team"])
        rec["partner_stole"] = np.zeros_like(rec["team"])
        rec["signals"] = np.full(rec["team"].shape + (6,), 0.5)
    run = tmp_path / "run"
    run.mkdir()
    evaluate.write_run(run, cfg, repeated.members(), 40, recs)
    meta = json.loads((run / "results.json").read_text())["meta"]
    exp, team = meta["expectation"], meta["expectation_team_reward"]
    assert set(exp["clearly_above"]) == set(exp["expected_above"])
    assert exp["expected_above"] == [n for n in NAMES if not n.endswith("_thief")]
    assert exp["holds"] is True  # the thieves' rows are level: at least POMDP
    assert team["clearly_above"] == [] and len(team["significantly_below"]) == 8
