"""The whole tiny pipeline through train.py and eval.py: every stage, two seeds, the
report."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

import eval as evaluate
import train
from jaxtrust.eval import results as results_io
from jaxtrust.kitchen import partners
from jaxtrust.pipeline import provenance
from jaxtrust.pipeline.stages import METHODS, STAGES


def _leaves(run, method):
    from jaxtrust.eval.evaluation import load_agents
    from jaxtrust.pipeline.cli import load_run

    return [
        np.asarray(x)
        for x in jax.tree.leaves(load_agents(load_run(run), run, method)[1])
    ]


@pytest.mark.slow
def test_every_stage_runs_and_records_its_summary(tiny_run):
    summary = json.loads((tiny_run / "summary.json").read_text())["stages"]
    assert set(summary) == set(STAGES)
    for method in METHODS:
        assert summary[method]["seeds"] == 2
        assert len(summary[method]["digest"]) == 64
        leaves = _leaves(tiny_run, method)
        assert all(x.shape[0] == 2 for x in leaves)  # [seeds, 1 agent, ...]
        # the two seeds are different learners
        assert any(not np.array_equal(x[0], x[1]) for x in leaves)


@pytest.mark.slow
def test_a_seed_is_reproducible_in_a_branch(tiny_run, tmp_path):
    """The pomdp stage trained again (train.py --from, the other stages copied from the
    run) gives the same parameters; the copied stages load as they were."""
    again = tmp_path / "again"
    assert (
        train.main(
            [
                "--from",
                str(tiny_run),
                "--out",
                str(again),
                "--stages",
                "pomdp",
                "--no-eval",
            ]
        )
        == 0
    )
    new = json.loads((again / "summary.json").read_text())["stages"]
    old = json.loads((tiny_run / "summary.json").read_text())["stages"]
    assert set(new) == set(STAGES) and new["pomdp"]["digest"] == old["pomdp"]["digest"]
    assert "copied_from" not in new["pomdp"] and new["mep"]["copied_from"] == str(
        tiny_run
    )
    for method in ("trustpomdp", "fcp"):
        for a, b in zip(_leaves(tiny_run, method), _leaves(again, method), strict=True):
            np.testing.assert_array_equal(a, b)
    branch = json.loads((again / "branch.json").read_text())
    assert branch["train"] == ["pomdp"] and branch["changed"] == {}
    assert (again / "models" / "fcp_population").is_dir()  # resumable like the original
    rows = [
        json.loads(r)["stage"]
        for r in (again / "metrics.jsonl").read_text().splitlines()
    ]
    assert "trustees" in rows and "mep_population" in rows and rows[-1] == "pomdp"
    made, first = (
        json.loads((d / "config.json").read_text()) for d in (again, tiny_run)
    )
    assert made.pop("provenance")["date"] and first.pop("provenance")["date"]
    assert made == first  # the same config; each run has its own record
    # the same command with --resume goes on with the branch (here: nothing left), and
    # refuses another config or a directory that is no branch of that run
    branch_args = [
        "--from",
        str(tiny_run),
        "--out",
        str(again),
        "--no-eval",
        "--resume",
    ]
    assert train.main(branch_args) == 0
    assert train.main(branch_args + ["--set", "trustor.gate_noise=0.2"]) == 2
    assert train.main(["--from", str(again), "--out", str(tiny_run), "--resume"]) == 2
    assert json.loads((again / "summary.json").read_text())["stages"] == new


@pytest.mark.slow
def test_two_processes_split_seeds_and_envs_and_train_as_one(tiny_run, tmp_path):
    """A two-point sweep of the trustpomdp stage (the preset's learning rate and
    another, one at a time) trained by two processes on 127.0.0.1, two host devices
    each, under --mesh replicate=2,env=2 (the two seeds over the processes, each
    seed's envs over a process's two devices, the belief's sorted put-downs
    included): both stop by themselves within the time limit, process 0 alone writes
    (one metrics row per chunk), and the preset's point has the one-device run's
    learners up to float rounding, loadable in this one-device process."""
    import os
    import socket
    import subprocess
    import sys

    from jaxtrust.pipeline.cli import load_run

    with socket.socket() as sock:  # a free port for the coordinator
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    again = tmp_path / "split"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    cmd = [sys.executable, "train.py", "--from", str(tiny_run), "--out", str(again)]
    lr = load_run(tiny_run).trustor.ppo.lr
    cmd += ["--stages", "trustpomdp", "--mesh", "replicate=2,env=2", "--max-batch", "1"]
    cmd += ["--grid", f"trustor.ppo.lr={lr},{lr * 3}"]
    cmd += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    procs = [
        subprocess.Popen(
            [*cmd, "--process-id", str(i), "--init-timeout", "60"],
            cwd=Path(train.__file__).parent,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in (0, 1)
    ]
    try:
        outs = [p.communicate(timeout=400)[0] for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0, 0], outs[0][-2000:] + outs[1][-2000:]
    assert len((again / "sweep.csv").read_text().splitlines()) == 1 + 2 * 2
    again, other = again / "points" / "g0", again / "points" / "g1"
    split = json.loads((again / "summary.json").read_text())["stages"]["trustpomdp"]
    one = json.loads((tiny_run / "summary.json").read_text())["stages"]["trustpomdp"]
    assert split["mesh"] == {"replicate": 2, "env": 2} and split["seed_devices"] == 2
    assert one["mesh"] == {"replicate": 1, "env": 1}
    rows = [json.loads(r) for r in (again / "metrics.jsonl").read_text().splitlines()]
    chunks = [r["chunk"] for r in rows if r["stage"] == "trustpomdp"]
    assert chunks == list(range(1, split["chunks"] + 1))
    for a, b in zip(
        _leaves(tiny_run, "trustpomdp"), _leaves(again, "trustpomdp"), strict=True
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)  # seeds not mixed up
    assert any(
        not np.allclose(a, b, rtol=0, atol=1e-5)
        for a, b in zip(
            _leaves(again, "trustpomdp"), _leaves(other, "trustpomdp"), strict=True
        )
    )


def test_bad_process_flags_stop_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["--preset", "tiny", "--out", str(out), "--no-eval"]
    join = ["--coordinator", "127.0.0.1:1234", "--num-processes", "2"]
    for args, says in (
        (["--coordinator", "127.0.0.1:1234"], "go together"),
        ([*join, "--process-id", "2"], "--process-id 2 is not in 0..1"),
        (
            ["--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"],
            "give HOST:PORT",
        ),
        ([*join, "--process-id", "0", "--env", "coins"], "for the kitchen pipeline"),
        (["--num-processes", "2", "--env", "coins"], "for the kitchen pipeline"),
    ):
        assert train.main([*base, *args]) == 2
        err = capsys.readouterr().err
        assert says in err and "Traceback" not in err and len(err.splitlines()) == 1
        assert not out.exists()


def test_bad_mesh_stops_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["--preset", "tiny", "--seeds", "2", "--out", str(out), "--no-eval"]
    for mesh, says in (
        ("replicate=3", "replicate=3 does not divide the 2 learner rows"),
        ("env=3", "env=3 does not divide num_envs="),
        ("replicate=2,env=16", "needs 32 devices"),
        ("batch=2", "give replicate=R and/or env=E"),
    ):
        assert train.main([*base, "--mesh", mesh]) == 2
        err = capsys.readouterr().err
        assert says in err and "Traceback" not in err and len(err.splitlines()) == 1
        assert not out.exists()
    # a sweep's learner programs have a batch's settings x seeds rows
    grid = ["--grid", "trustor.ppo.lr=1e-4,3e-4"]
    assert train.main([*base, *grid, "--mesh", "replicate=3"]) == 2
    assert "replicate=3 does not divide the 4 learner rows (trustpomdp)" in (
        capsys.readouterr().err
    )
    assert not out.exists()


@pytest.mark.slow
def test_eval_writes_a_valid_report(tiny_run, capsys):
    assert evaluate.main(["--run", str(tiny_run), "--episodes", "1"]) == 0
    results = results_io.load_results(tiny_run / "results.json")  # validates the schema
    table = results["layouts"]["resource_asymmetry"]["methods"]
    assert set(table) == set(METHODS)
    for cell in table.values():
        assert cell["n_seeds"] == 2 and cell["n_episodes"] == 2 * 11
    assert len(results["pooled"]["tests"]) == len(METHODS) * (len(METHODS) - 1) // 2
    for method, cell in table.items():  # what the learner did beside each partner
        wait = cell["per_partner_wait"]
        assert list(wait) == list(cell["per_partner"])
        assert all(0.0 <= x <= 1.0 for x in wait.values())
        has_belief = method in ("trustpomdp", "trustpomdp_continuous")
        assert ("per_partner_belief" in cell) == has_belief
        if has_belief:
            assert all(
                len(v) == 3 and all(0.0 < x < 1.0 for x in v)
                for v in cell["per_partner_belief"].values()
            )
    # where the run and the evaluation came from: the training record is config.json's
    trained = json.loads((tiny_run / "config.json").read_text())["provenance"]
    assert set(trained) == set(provenance.FIELDS)
    assert results["provenance"]["runs"] == {"resource_asymmetry": trained}
    assert set(results["provenance"]["evaluation"]) == set(provenance.FIELDS)
    text = (tiny_run / "report.md").read_text()
    assert "Belief dynamics" in text and "What the learners do per partner" in text
    for png in (
        "team_reward.png",
        "belief_dynamics_resource_asymmetry.png",
        "binary_vs_continuous.png",
        "trust_examples_resource_asymmetry.png",
        "training_curves_resource_asymmetry.png",
    ):
        assert (tiny_run / "figures" / png).stat().st_size > 1000
    # the episodes behind it pool into the same statistics, without the models
    cols = results_io.read_episodes(tiny_run / "episodes.csv")
    assert len(cols["team_reward"]) == len(METHODS) * 2 * 11
    pooled = tiny_run.parent / "pooled"
    assert evaluate.main(["--pool", str(tiny_run), "--out", str(pooled)]) == 0
    again = results_io.load_results(pooled / "results.json")
    assert again["pooled"] == results["pooled"]
    assert again["layouts"]["resource_asymmetry"]["methods"] == table  # behaviour kept
    assert "## Sources" in (pooled / "report.md").read_text()
    assert (pooled / "figures" / "team_reward.png").stat().st_size > 1000
    before = (tiny_run / "results.json").read_bytes()
    for bad, says in (
        (["--pool", str(tiny_run), str(pooled)], "is in both"),
        (["--pool", str(tiny_run), "--out", str(tiny_run)], "another directory"),
        (["--run", str(tiny_run), "--out", str(pooled)], "--out is for --pool"),
        (
            [
                "--pool",
                str(pooled),
                "--out",
                str(tiny_run.parent / "x"),
                "--episodes",
                "2",
            ],
            "--episodes is an option",
        ),
        (["--pool", str(pooled), "--out", str(tiny_run)], "its own"),
    ):
        capsys.readouterr()
        assert (
            evaluate.main(
                bad
                + (["--out", str(tiny_run.parent / "y")] if "--out" not in bad else [])
            )
            == 2
        ), bad
        assert says in capsys.readouterr().err, bad
    assert (tiny_run / "results.json").read_bytes() == before


@pytest.mark.slow
def test_eval_with_labelled_beliefs_writes_beside_the_main_results(
    tiny_run, tmp_path, capsys
):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    (run / "results.json").write_text("{}")  # stands for the main results
    assert (
        evaluate.main(["--run", str(run), "--episodes", "1", "--belief", "labels"]) == 0
    )
    assert (run / "results.json").read_text() == "{}"
    results = results_io.load_results(run / "belief_labels" / "results.json")
    assert results["meta"]["belief"] == "labels"
    table = results["layouts"]["resource_asymmetry"]["methods"]
    assert set(table) == set(METHODS)
    for method in (
        "trustpomdp",
        "trustpomdp_continuous",
    ):  # stated B, I where evidenced
        read = table[method]["per_partner_belief"]
        assert read["pass_dirty_lettuce"][1:] == [1.0, 0.0]
        assert read["pass_lettuce"][1:] == [1.0, 1.0]
        assert 0.0 < read["pass_lettuce"][0] < 1.0  # ability as inferred
    assert "Belief from the labels" in (run / "belief_labels" / "report.md").read_text()
    assert evaluate.main(["--run", str(run), "--trustees", "--belief", "labels"]) == 2
    # a config that builds another network than the stored models: one message, exit 2
    before = (run / "belief_labels" / "results.json").read_bytes()
    cfg = json.loads((run / "config.json").read_text())
    cfg["trustor"]["ppo"]["gate_shared"] = True
    (run / "config.json").write_text(json.dumps(cfg))
    assert evaluate.main(["--run", str(run), "--belief", "labels"]) == 2
    assert "does not match what its run's config builds" in capsys.readouterr().err
    assert (run / "belief_labels" / "results.json").read_bytes() == before


@pytest.mark.slow
def test_greedy_episodes_repeat_and_sampled_ones_differ(tiny_run):
    """The evaluation is deterministic for greedy learners (which is why the statistics
    are over cells) and not when the learners sample."""
    from jaxtrust.eval import evaluation
    from jaxtrust.pipeline.cli import load_run

    cfg = load_run(tiny_run)
    greedy = evaluation.evaluate_method(cfg, tiny_run, "pomdp", 3)
    sampled = evaluation.evaluate_method(cfg, tiny_run, "pomdp", 3, greedy=False)
    assert greedy.shape == sampled.shape == (2, 11, 3)
    assert (greedy == greedy[..., :1]).all()
    assert (sampled != sampled[..., :1]).any()
    # recording what the learner did leaves the episodes as they were
    again, beh = evaluation.evaluate_method(cfg, tiny_run, "pomdp", 3, behaviour=True)
    np.testing.assert_array_equal(again, greedy)
    assert beh["belief"] is None and beh["wait"].shape == (2, 11, 3)
    assert ((beh["wait"] >= 0) & (beh["wait"] <= 1)).all()
    _, beh = evaluation.evaluate_method(cfg, tiny_run, "trustpomdp", 1, behaviour=True)
    assert beh["belief"].shape == (2, 11, 1, 3)
    summary = evaluation.behaviour_summary(beh)
    # a partner listed twice in the evaluation set counts once
    assert len(summary["per_partner_belief"]) == len(
        set(evaluation.partners.EVAL_PARTNERS)
    )
    np.testing.assert_allclose(
        summary["per_partner_belief"]["pass_plate"],
        beh["belief"][:, 0].mean((0, 1)),
        atol=1e-4,
    )


@pytest.mark.slow
def test_trust_episodes_render_one_row_per_trained_pair(tiny_run):
    import numpy as np

    from jaxtrust.eval import evaluation
    from jaxtrust.pipeline.config import from_dict

    cfg = from_dict(json.loads((tiny_run / "config.json").read_text()))
    pairs = evaluation.TRUST_EPISODES + (("not_a_method", "pass_lettuce"),)
    rows = evaluation.trust_episodes(cfg, tiny_run, pairs=pairs, frames=3, every=20)
    assert len(rows) == len(evaluation.TRUST_EPISODES)  # untrained methods are left out
    for label, frames in rows.items():
        assert "waits" in label and "team return" in label
        assert len(frames) == 3 and frames[0].size == frames[2].size
        pix = [np.asarray(f) for f in frames]
        assert any((pix[0] != p).any() for p in pix[1:])  # the agents moved


def test_stage_needs_are_checked_before_compiling(tmp_path, capsys):
    code = train.main(
        ["--preset", "tiny", "--out", str(tmp_path / "r"), "--stages", "pomdp"]
    )
    assert code == 2
    assert "needs stage trustees" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    for extra in (
        [],
        ["--env", "coins"],
        ["--from", str(tmp_path / "r")],
    ):  # every path
        capsys.readouterr()
        assert (
            train.main(
                [
                    "--preset",
                    "tiny",
                    "--seeds",
                    "0",
                    "--out",
                    str(tmp_path / "s"),
                    *extra,
                ]
            )
            == 2
        )
        assert "--seeds must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
    assert (
        train.main(["--layout", "all", "--preset", "nope", "--out", str(tmp_path)]) == 2
    )


def test_a_run_exported_to_the_pretrained_format_acts_the_same(tiny_run, tmp_path):
    from jaxtrust import pretrained
    from jaxtrust.eval import evaluation
    from jaxtrust.kitchen import env as kitchen
    from jaxtrust.pipeline.cli import load_run

    shelf = tmp_path / "shelf"
    man = pretrained.export(tiny_run, "tiny", root=shelf)
    assert set(man["methods"]) == set(METHODS)
    copy = pretrained.materialise("tiny", tmp_path / "copy", root=shelf)
    cfg = load_run(copy)
    assert cfg == load_run(tiny_run)
    for method in METHODS:
        net, trained = evaluation.load_agents(cfg, tiny_run, method)
        _, shipped = evaluation.load_agents(cfg, copy, method)
        dim = kitchen.OBS_DIM + (6 if evaluation.uses_belief(method) else 0)
        obs = jax.random.uniform(jax.random.key(3), (64, dim))
        for seed in range(cfg.seeds):

            def pick(tree, seed=seed):
                return jax.tree.map(lambda x: x[seed, 0], tree)

            la = np.asarray(net.apply(pick(trained), obs)[0])
            lb = np.asarray(net.apply(pick(shipped), obs)[0])
            np.testing.assert_array_equal(la, lb)  # the same logits, bit for bit
            np.testing.assert_array_equal(la.argmax(-1), lb.argmax(-1))
            assert np.ptp(la, axis=0).max() > 0  # the observations change the logits


def test_eval_in_another_kitchen_is_a_transfer_beside_the_main_results(
    tiny_run, capsys
):
    main = tiny_run / "results.json"
    before = main.read_bytes() if main.is_file() else None
    assert (
        evaluate.main(
            ["--run", str(tiny_run), "--episodes", "1", "--layout", "divided_room"]
        )
        == 0
    )
    out = tiny_run / "transfer_divided_room"
    results = results_io.load_results(out / "results.json")
    assert list(results["layouts"]) == ["divided_room"]
    assert set(results["layouts"]["divided_room"]["methods"]) == set(METHODS)
    assert results["meta"]["transfer"] == {
        "trained_on": "resource_asymmetry",
        "evaluated_on": "divided_room",
    }
    assert (out / "report.md").is_file()
    assert (main.read_bytes() if main.is_file() else None) == before
    capsys.readouterr()
    for bad, says in (
        (["--layout", "nowhere"], "no such layout"),
        (["--layout", "jaxtrust/layouts/coins/tiny.txt"], "unknown character"),
        (["--layout", "divided_room", "--trustees"], "--layout is an option"),
    ):
        assert evaluate.main(["--run", str(tiny_run), *bad]) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0], (bad, err)


def test_eval_with_a_users_partners_file(tiny_run, tmp_path, capsys):
    import shutil

    from jaxtrust.kitchen import partners

    example = Path(__file__).parents[1] / "data" / "partners_example.py"
    run = tmp_path / "run"  # a copy: this evaluation replaces the run's results.json
    shutil.copytree(tiny_run, run)
    before = dict(partners.REGISTRY)
    try:
        args = ["--run", str(run), "--episodes", "1"]
        own = ["--partners", str(example), "--partners-only"]
        assert evaluate.main([*args, *own]) == 0
        results = results_io.load_results(run / "results.json")
        cell = results["layouts"]["resource_asymmetry"]["methods"]["pomdp"]
        assert list(cell["per_partner"]) == ["lettuce_then_dirty_alone", "never_moves"]
        assert results["meta"]["partners"] == list(cell["per_partner"])
        assert "lettuce_then_dirty_alone" in (run / "report.md").read_text()
        capsys.readouterr()
        assert evaluate.main([*args, "--partners", f"{example}:nope"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "no partner 'nope'" in err[0]
        assert evaluate.main([*args, "--partners-only"]) == 2
    finally:
        partners.REGISTRY.clear()
        partners.REGISTRY.update(before)


def test_eval_inference_reads_the_belief_beside_each_rule_based_partner(tiny_run):
    argv = ["--run", str(tiny_run), "--inference", "--episodes", "1"]
    assert evaluate.main(argv) == 0
    res = json.loads((tiny_run / "inference_report.json").read_text())
    rows = res["rule_partner_belief"]
    assert set(rows) == set(partners.EVAL_PARTNERS) and len(rows) == 9
    stated = partners.belief_labels(list(rows))
    for k, (p, r) in enumerate(rows.items()):
        want = [None if np.isnan(x) else int(x) for x in stated[k, 1:]]
        assert r["label_BI"] == want
        assert all(0.0 <= x <= 1.0 for x in r["belief_ABI"])
        for v, y, read in zip(r["belief_ABI"][1:], want, r["reads"], strict=True):
            assert read == (None if y is None else (v > 0.5) == (y == 1)), p
    assert (
        "beside each rule-based partner"
        in (tiny_run / "inference_report.md").read_text()
    )
