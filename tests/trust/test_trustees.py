"""Trustee rewards (Eqs. 2, 3, Table 1), the population, the stage runner and
train.py."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import eval as eval_cli
import train as train_cli
from jaxtrust.kitchen.constants import NUM_EVENTS
from jaxtrust.kitchen.constants import Event as E
from jaxtrust.pipeline import config, stages
from jaxtrust.rl import checkpoint, runner
from jaxtrust.trust import population
from jaxtrust.trust.rewards import RewardParams, shaped_reward


def _info(events0=(), events1=(), r_self=(0.0, 0.0), violation=(False, False)):
    bits = [sum(1 << int(e) for e in evs) for evs in (events0, events1)]
    return {
        "events": jnp.array(bits, jnp.int32),
        "r_self": jnp.array(r_self),
        "r_other": jnp.array(r_self[::-1]),
        "r_shared": jnp.float32(-1.0),
        "violation": jnp.array(violation),
    }


def test_eq2_eq3_and_first_time_shaping():
    shaping = np.zeros((2, NUM_EVENTS), np.float32)
    shaping[1, E.PUT_COUNTER_LETTUCE] = 50.0  # trustee, first time only
    shaping[0, E.PLATE_BAD] = -20.0  # partner, every time
    once = np.zeros((2, NUM_EVENTS), bool)
    once[1, E.PUT_COUNTER_LETTUCE] = True
    rp = RewardParams(
        alpha=jnp.array([1.0, 0.0]),
        beta=jnp.array([0.0, 0.5]),
        delta=jnp.array([0.0, 30.0]),
        shaping=jnp.asarray(shaping),
        once=jnp.asarray(once),
    )
    seen = jnp.zeros((2, NUM_EVENTS), bool)
    # agent 0 plated (+20 credit) a bad lettuce; agent 1 passed lettuce and violated
    info = _info(
        [E.PLATE_BAD],
        [E.PUT_COUNTER_LETTUCE, E.PUT_DOWN],
        r_self=(20.0, 0.0),
        violation=(False, True),
    )
    r, seen = shaped_reward(info, seen, rp)
    # agent 0: alpha=1 -> 20; shaping -20                         = 0
    # agent 1: 0*0 + 0.5*20 + 0.5*(-1) = 9.5; delta 30; bonus 50   = 89.5
    np.testing.assert_allclose(r, [0.0, 89.5])
    r2, _ = shaped_reward(info, seen, rp)  # the same events again: no second bonus
    np.testing.assert_allclose(r2, [0.0, 39.5])


def test_population_profiles_pairings_and_weights():
    members = population.members()
    assert len(members) == 10 and len({m.name for m in members}) == 10
    assert sum(m.label[0] for m in members) == 5
    assert {m.label[1:] for m in members} == {(1, 1), (1, 0), (0, 1), (0, 0)}
    cfg = config.preset("tiny").trustee
    rp = population.reward_params("divided_room", cfg)
    k = {p: i for i, p in enumerate(population.PROFILES)}
    # trustee (agent 1) alpha follows its own B; the paired partner is always low B
    assert float(rp.alpha[k["highB_lowI"], 1]) == cfg.alpha_high_b
    assert float(rp.alpha[k["lowB_lowI"], 1]) == cfg.alpha_low_b
    assert np.all(np.asarray(rp.alpha[:, 0]) == cfg.alpha_low_b)
    assert float(rp.delta[k["highB_lowI"], 1]) == cfg.delta_low_i
    assert float(rp.delta[k["highB_lowI"], 0]) == cfg.delta_low_i  # paired lowB_lowI
    assert float(rp.delta[k["lowB_highI"], 1]) == cfg.delta_high_i
    # Table 1 (reconstructed): Divided Room pays the waiting partner more
    wait_dr = float(rp.shaping[k["highB_highI_2"], 0, E.WAIT])
    wait_ra = float(
        population.reward_params("resource_asymmetry", cfg).shaping[
            k["highB_highI_2"], 0, E.WAIT
        ]
    )
    assert (
        wait_dr == 500.0
        and wait_ra == 50.0
        and bool(rp.once[k["highB_highI_2"], 0, E.WAIT])
    )


def test_helper_chain_bonus_rewards_only_the_chopping_helper_once():
    # the presets turn it on for Resource Asymmetry only
    assert (
        config.preset("fast", "resource_asymmetry").trustee.helper_chain_bonus == 50.0
    )
    assert config.preset("fast", "divided_room").trustee.helper_chain_bonus == 0.0
    cfg = config.replace(config.preset("tiny").trustee, helper_chain_bonus=0.0)
    k = population.PROFILES.index("highB_highI_1")
    off = population.reward_params("resource_asymmetry", cfg)
    on = population.reward_params(
        "resource_asymmetry", config.replace(cfg, helper_chain_bonus=30.0)
    )
    chain = list(population.HELPER_CHAIN_EVENTS)
    np.testing.assert_array_equal(
        np.asarray(on.shaping[k, 1, chain]), 30.0 * cfg.shaping_scale
    )
    assert np.all(np.asarray(on.once[k, 1, chain]))
    assert np.all(np.asarray(off.shaping[k, 1, chain]) == 0.0)
    # nothing else changes: the other profiles, the partner's seat, Table 1's own rows
    diff = np.asarray(on.shaping) != np.asarray(off.shaping)
    assert diff.sum() == len(chain) and diff[k, 1, chain].all()


def test_ability_greedy_and_boltzmann():
    logits = jnp.array([2.0, 0.0, -1.0, 3.0])
    keys = jax.random.split(jax.random.key(0), 4000)
    act = jax.vmap(population.ability_action, in_axes=(0, None, None, None))
    assert np.all(np.asarray(act(keys, logits, True, 0.3)) == 3)
    low = np.asarray(act(keys, logits, False, 0.3))
    probs = np.asarray(jax.nn.softmax(0.3 * logits), np.float64)
    expected = probs / probs.sum() * len(low)
    observed = np.bincount(low, minlength=4)
    assert stats.chisquare(observed, expected).pvalue > 1e-3
    assert observed.min() > 0.1 * len(low)  # every action stays likely


def test_nan_stops_stage_and_keeps_last_good_checkpoint(tmp_path):
    def init():
        return {"w": jnp.zeros(3)}

    calls = []

    def chunk(carry):
        calls.append(1)
        bad = len(calls) == 2
        m = {"finite": jnp.array([True, not bad]), "x": jnp.zeros(2)}
        return {"w": carry["w"] + 1}, m

    with pytest.raises(runner.StageError, match="update 4 \\(chunk 2\\)"):
        runner.run_stage(
            tmp_path, "s", runner.Program(init, chunk, 3, 10), False, lambda m: ({}, "")
        )
    ckpt = str(tmp_path / "checkpoints" / "s")
    assert checkpoint.latest_step(ckpt) == 1
    assert float(checkpoint.restore(ckpt, 1, init())["w"][0]) == 1.0


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "tiny"
    assert (
        train_cli.main(
            [
                "--preset",
                "tiny",
                "--out",
                str(out),
                "--seed",
                "3",
                "--stages",
                "trustees",
            ]
        )
        == 0
    )
    return out


def test_tiny_run_writes_config_metrics_checkpoints_summary(tiny_run):
    cfg = json.loads((tiny_run / "config.json").read_text())
    assert cfg["preset"] == "tiny" and cfg["seed"] == 3
    assert checkpoint.all_steps(str(tiny_run / "checkpoints" / "trustees")) == [1, 2]
    lines = (tiny_run / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["chunk"] for x in lines] == [1, 2]
    summary = json.loads((tiny_run / "summary.json").read_text())["stages"]["trustees"]
    assert len(summary["digest"]) == 64 and summary["env_steps"] == 5 * 4 * 16 * 16
    assert len(summary["members"]) == 10
    assert (
        summary["stage_wall_s"] > summary["wall_s"] > 0
    )  # + build, init, trait rollouts
    assert cfg["fast_compile"] is True  # the tiny preset compiles without LLVM passes
    assert eval_cli._fast_compile(tiny_run) and not eval_cli._fast_compile(
        tiny_run / "no"
    )


def test_resume_counts_fields_added_since_at_their_defaults(tiny_run, tmp_path, capsys):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(tiny_run, copy)
    args = [
        "--preset",
        "tiny",
        "--out",
        str(copy),
        "--seed",
        "3",
        "--stages",
        "trustees",
        "--resume",
    ]
    cfg = json.loads((copy / "config.json").read_text())
    del cfg[
        "seeds"
    ]  # as if made before the field existed: its default (1) is this run's
    (copy / "config.json").write_text(json.dumps(cfg))
    assert train_cli.main(args) == 0
    err = capsys.readouterr().err
    assert "already done" in err and "written at their defaults: seeds" in err
    # now written, so a later change of the default would be caught, not taken silently
    pinned = json.loads((copy / "config.json").read_text())
    assert pinned["seeds"] == 1 and {**pinned, "seeds": None} == {**cfg, "seeds": None}
    del cfg["fast_compile"]  # its default (False) is not the tiny preset's (True)
    (copy / "config.json").write_text(json.dumps(cfg))
    assert train_cli.main(args) == 2
    assert "fast_compile: False there, True now" in capsys.readouterr().err
    assert (
        json.loads((copy / "config.json").read_text()) == cfg
    )  # refused: left as it was


def test_resume_after_interruption_is_bit_identical(tiny_run, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(tiny_run, copy)
    shutil.rmtree(copy / "checkpoints" / "trustees" / "2")  # as if killed after chunk 1
    shutil.rmtree(copy / "models")
    (copy / "summary.json").unlink()  # the stage had not finished
    assert (
        train_cli.main(
            [
                "--preset",
                "tiny",
                "--out",
                str(copy),
                "--seed",
                "3",
                "--stages",
                "trustees",
                "--resume",
            ]
        )
        == 0
    )
    a = json.loads((tiny_run / "summary.json").read_text())["stages"]["trustees"]
    b = json.loads((copy / "summary.json").read_text())["stages"]["trustees"]
    assert b["resumed_from"] == 1 and a["digest"] == b["digest"]


def test_resume_of_all_layouts_starts_the_layouts_not_begun(tmp_path):
    from jaxtrust.pipeline.cli import UsageError

    args = train_cli.parse_args(
        [
            "--layout",
            "all",
            "--preset",
            "tiny",
            "--out",
            str(tmp_path),
            "--stages",
            "trustees",
            "--resume",
        ]
    )
    runs = train_cli.plan(args)
    first = runs[0][0]
    first.mkdir()
    (first / "stray.txt").write_text("x")  # begun but holds no run: still refused
    with pytest.raises(UsageError, match="holds no run"):
        train_cli.prepare_runs(runs, True, False, start_missing=True)
    (first / "stray.txt").unlink()
    train_cli.prepare_runs(runs, True, False, start_missing=True)
    assert all((out / "config.json").is_file() for out, _, _ in runs)
    # one layout alone: --resume on a directory with no run stays an error
    lone = train_cli.plan(
        train_cli.parse_args(
            ["--preset", "tiny", "--out", str(tmp_path / "lone"), "--resume"]
        )
    )
    with pytest.raises(UsageError, match="holds no run"):
        train_cli.prepare_runs(lone, True, False)


def test_bad_input_exits_2_and_keeps_results(tiny_run, capsys):
    before = (tiny_run / "summary.json").read_text()
    cases = [
        ["--preset", "huge"],
        ["--layout", "no_such_kitchen"],
        ["--stages", "trustees,dancing"],
        ["--set", "trustee.ppo.lr=fast"],
        ["--set", "trustee.nothing=1"],
        ["--preset", "tiny", "--out", str(tiny_run)],  # exists, no --resume
        ["--preset", "tiny", "--out", str(tiny_run), "--resume"],  # other seed
    ]
    for args in cases:
        assert train_cli.main(args) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("error: ") and "Traceback" not in err
    assert (tiny_run / "summary.json").read_text() == before
    assert eval_cli.main(["--run", str(tiny_run / "nothing"), "--trustees"]) == 2


def test_eval_trait_table(tiny_run, capsys):
    assert eval_cli.main(["--run", str(tiny_run), "--trustees", "--episodes", "2"]) == 0
    rows = json.loads((tiny_run / "trustee_traits.json").read_text())["rows"]
    assert [r["name"] for r in rows] == [m.name for m in population.members()]
    for r in rows:  # greedy trustees sample a one-hot distribution ...
        greedy = r["name"].startswith("highA")
        assert (r["trustee_entropy"] == 0.0) == greedy
        if greedy:  # ... and with a greedy partner in a deterministic kitchen, every
            assert r["team_return_std"] == 0.0  # episode is the same
    assert "| highA_highB_highI_1 | 1,1,1 |" in capsys.readouterr().out


def _fake_run(path, cfg, done):
    """A run directory that records `done` as finished (no models: plan_branch reads
    only config.json and summary.json)."""
    path.mkdir(parents=True)
    checkpoint.write_json(str(path / "config.json"), config.to_dict(cfg))
    checkpoint.write_json(str(path / "summary.json"), {"stages": {s: {} for s in done}})
    return path


def test_branch_trains_what_a_change_reaches_and_copies_the_rest(tmp_path, capsys):
    from jaxtrust.pipeline.cli import UsageError, plan_branch

    base = config.replace(config.preset("tiny"), seeds=2)
    src = _fake_run(tmp_path / "src", base, stages.STAGES)
    plan = lambda cfg, names=None: plan_branch(src, base, cfg, names)  # noqa: E731
    noisy = config.apply_overrides(base, ["trustor.gate_noise=0.4"])
    b = plan(noisy)  # only the belief learners read the gate noise
    assert b["train"] == ["trustpomdp", "trustpomdp_continuous"]
    assert b["copy"] == ["trustees", "inference", "pomdp", "fcp", "mep"]
    assert b["changed"] == {"trustor.gate_noise": [0.0, 0.4]} and b["left_out"] == {}
    b = plan(
        noisy, ("trustpomdp",)
    )  # named: the continuous one is left out, not copied
    assert b["train"] == ["trustpomdp"] and "trustpomdp_continuous" not in b["copy"]
    assert b["left_out"] == {"trustpomdp_continuous": ["trustor.gate_noise"]}
    b = plan(config.apply_overrides(base, ["trustee.delta_low_i=40"]))
    assert b["train"] == [
        "trustees",
        "inference",
        "trustpomdp",
        "trustpomdp_continuous",
        "pomdp",
    ] and b["copy"] == ["fcp", "mep"]  # ZSC has no trustees
    b = plan(config.replace(base, seeds=3))  # the learners, not the shared stages
    assert b["copy"] == ["trustees", "inference"]
    b = plan(
        base, ("pomdp",)
    )  # nothing changed: pomdp trains again, the rest is copied
    assert b["train"] == ["pomdp"] and len(b["copy"]) == 6
    with pytest.raises(UsageError, match="changes nothing its trained stages read"):
        plan(
            config.apply_overrides(base, ["trustor.ppo.network=mlp"])
        )  # read by no stage
    with pytest.raises(
        UsageError, match="needs stage trustees, trained with other inputs"
    ):
        plan(config.apply_overrides(base, ["trustee.delta_low_i=40"]), ("pomdp",))
    assert not stages.stage_reads("trustees", "fast_compile")
    assert stages.stage_reads(
        "trustees", "a_field_added_later"
    )  # unknown: trains again
    assert {f.name for f in dataclasses.fields(config.RunConfig)} == (
        set(stages.UNREAD_FIELDS).union(*(s.reads for s in stages.KITCHEN))
    )  # all declared
    half = _fake_run(tmp_path / "half", base, ("trustees",))
    with pytest.raises(UsageError, match="needs stage inference, not finished there"):
        plan_branch(half, base, base, ("trustpomdp",))
    # through the command line: one line and exit 2 before anything is written
    out = tmp_path / "new"
    for args in (
        ["--from", str(src), "--out", str(out), "--resume"],  # not a branch
        ["--from", str(src)],
        ["--from", str(src), "--out", str(src), "--stages", "pomdp"],
        ["--from", str(src), "--out", str(out), "--layout", "divided_room"],
        ["--from", str(tmp_path / "none"), "--out", str(out)],
        ["--from", str(src), "--out", str(out), "--set", "trustor.no=1"],
        ["--from", str(src), "--out", str(out)],
    ):  # nothing changed
        assert train_cli.main(args) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("error: ") and "Traceback" not in err
    assert not out.exists()
