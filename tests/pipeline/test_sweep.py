"""Sweeps (train.py --grid, pipeline.sweep): every setting of a stage through one
compiled program, each grid point a run directory equal to its standalone run, and bad
grids refused before anything is written."""

import csv
import json
from unittest.mock import ANY

import jax
import numpy as np
import pytest

import train
from jaxtrust.methods import trustor
from jaxtrust.pipeline import config
from jaxtrust.pipeline import sweep as sweeps
from jaxtrust.pipeline.cli import load_run, stage_done
from jaxtrust.pipeline.config import apply_overrides
from jaxtrust.rl import checkpoint
from jaxtrust.trust import trustees


def _leaves(run, stage):
    tree = checkpoint.restore_raw(str(run / "models" / stage), 0)
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _pomdp_from(src, out, *args) -> int:
    base = ["--from", str(src), "--out", str(out), "--stages", "pomdp", "--no-eval"]
    return train.main(base + list(args))


@pytest.mark.parametrize(
    "args, says",
    [
        (["--grid", "trustor.ppo.lr="], "no values"),
        (["--grid", "trustor.ppo.num_envs=8,16"], "not sweepable"),
        (["--grid", "trustor.ppo.nope=1,2"], "unknown config field"),
        (["--grid", "trustor.ppo.lr=fast,slow"], "not a valid float"),
        (["--grid", "trustor.ppo.lr=-1,1"], "out of range"),
        (["--grid", "trustor.ppo.lr=1e-3,1e-3"], "a value given twice"),
        (["--grid", "trustor.ppo.lr=1,2", "--grid", "trustor.ppo.lr=3"], "twice"),
        (["--max-batch", "2"], "an option of --grid"),
        (["--ablation", "nope"], "one of gates, abi, baselines"),
        (["--grid", "trustor.ppo.lr=1e-3,3e-4", "--max-batch", "0"], "at least 1"),
        (
            ["--grid", "trustor.ppo.lr=1e-3,3e-4", "--stages", "pomdp"],
            "needs stage trustees",
        ),
    ],
)
def test_a_bad_grid_exits_2_with_one_line_before_anything_is_written(
    tmp_path, capsys, args, says
):
    out = tmp_path / "sweep"
    base = ["--preset", "tiny", "--out", str(out), "--no-eval"]
    assert train.main(base + args) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_the_points_and_the_settings_each_stage_trains():
    cfg = config.preset("tiny")
    grid = sweeps.parse_grid(
        ["trustor.ppo.lr=1e-3,3e-4", "zsc.learner_ppo.ent_coef=0.0,0.1"], cfg
    )
    pts = sweeps.points(cfg, grid)
    assert [p.name for p in pts] == ["g0", "g1", "g2", "g3"]
    assert pts[1].values == {"trustor.ppo.lr": 1e-3, "zsc.learner_ppo.ent_coef": 0.1}
    assert pts[1].cfg == apply_overrides(
        cfg, ["trustor.ppo.lr=1e-3", "zsc.learner_ppo.ent_coef=0.1"]
    )
    # the co-play learners read trustor.ppo, FCP and MEP zsc.learner_ppo, trustees
    # neither: 2, 2 and 1 settings
    assert sweeps.settings("pomdp", pts, grid.fields) == [[0, 1], [2, 3]]
    assert sweeps.settings("fcp", pts, grid.fields) == [[0, 2], [1, 3]]
    assert sweeps.settings("trustees", pts, grid.fields) == [[0, 1, 2, 3]]
    hyp = sweeps.stage_hypers("fcp", [pts[0].cfg, pts[1].cfg])
    np.testing.assert_array_equal(hyp.ent_coef, np.float32([0.0, 0.1]))


@pytest.mark.parametrize(
    "name, settings",
    [
        ("gates", {"trustpomdp": 6, "trustpomdp_continuous": 6, "pomdp": 1}),
        ("abi", {"trustees": 27, "inference": 27, "pomdp": 27, "fcp": 1}),
        ("baselines", {"fcp": 9, "mep": 9, "trustpomdp": 1, "trustees": 1}),
    ],
)
def test_each_named_ablation_is_a_valid_grid_that_reaches_its_stages(name, settings):
    cfg = config.preset("tiny")
    ablation = sweeps.ABLATIONS[name]
    grid = sweeps.parse_grid(list(ablation.grid), cfg)
    pts = sweeps.points(cfg, grid)
    for stage, n in settings.items():
        assert len(sweeps.settings(stage, pts, grid.fields)) == n
    if name == "abi":  # Eq. 1's beta acts after training: 9 trustee trainings
        assert len(sweeps.settings("trustees", pts, grid.fields, program=True)) == 9
    if name == "gates":  # the noise and the heads' initialisation are inputs
        for stage in ("trustpomdp", "trustpomdp_continuous"):
            groups = sweeps.settings(stage, pts, grid.fields)
            other, programs, _ = sweeps.batching(stage, pts, groups, grid.fields, None)
            assert other == [] and len(programs) == 1
    # the stages it trains are those its fields reach, with what they need
    for stage in ablation.stages:
        assert all(need in ablation.stages for need in sweeps.KITCHEN[stage].needs)


def test_a_sweep_trains_every_setting_in_one_compilation_and_its_points_are_runs(
    tiny_run, tmp_path, monkeypatch, capsys
):
    traces = []
    make_train = trustor.make_train

    def counting(*a, **kw):
        init, chunk = make_train(*a, **kw)

        def traced(rs, hyper=None):
            traces.append(1)  # runs once per trace of the program's chunk
            return chunk(rs, hyper)

        return init, traced

    monkeypatch.setattr(trustor, "make_train", counting)
    out = tmp_path / "sweep"
    args = ["--from", str(tiny_run), "--out", str(out), "--stages", "pomdp"]
    grid = [
        "--grid",
        "trustor.ppo.lr=1e-3,3e-4",
        "--grid",
        "trustor.ppo.ent_coef=0,0.05",
    ]
    assert train.main(args + grid + ["--max-batch", "1", "--no-eval"]) == 0
    assert len(traces) == 1  # four settings, four runs, one compilation
    record = json.loads((out / "sweep.json").read_text())
    assert [p["name"] for p in record["points"]] == ["g0", "g1", "g2", "g3"]
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8  # points x seeds
    assert len({r["pomdp_digest"] for r in rows}) == 8
    for p in record["points"]:
        run = out / "points" / p["name"]
        cfg = load_run(run)
        assert cfg.trustor.ppo.lr == p["values"]["trustor.ppo.lr"]
        # the stage the grid does not reach is the source run's
        mine, source = _leaves(run, "trustees"), _leaves(tiny_run, "trustees")
        for a, b in zip(mine, source, strict=True):
            np.testing.assert_array_equal(a, b)
    # --resume skips what is done: no training, no compilation
    traces.clear()
    again = args + grid + ["--max-batch", "1", "--no-eval", "--resume"]
    assert train.main(again) == 0 and not traces
    assert "pomdp: done in every point; skipped" in capsys.readouterr().err
    # a sweep made before a config field existed resumes, that field at its default
    # (here the kitchen section), and its record gets the field
    record = json.loads((out / "sweep.json").read_text())
    for where in [out / "sweep.json"] + [
        out / "points" / g / "config.json" for g in ("g0", "g1", "g2", "g3")
    ]:
        held = json.loads(where.read_text())
        (held["base"] if where.name == "sweep.json" else held).pop("kitchen")
        where.write_text(json.dumps(held))
    assert train.main(again) == 0 and not traces
    assert json.loads((out / "sweep.json").read_text()) == record
    capsys.readouterr()
    # a stage done in every point is skipped however its batches were made
    other = args + grid + ["--max-batch", "2", "--no-eval", "--resume"]
    assert train.main(other) == 0 and not traces
    assert "pomdp: done in every point; skipped" in capsys.readouterr().err
    # a resume of a stage cut before its last batch (here g3's) that batches
    # otherwise stops at the first batch, naming it, and leaves what was trained
    for where, name in (
        (out / "points" / "g3", "pomdp"),
        (out / "stages" / "pomdp", "pomdp_b3"),
    ):
        rec = json.loads((where / "summary.json").read_text())
        del rec["stages"][name]
        (where / "summary.json").write_text(json.dumps(rec))
    before = _leaves(out / "points" / "g1", "pomdp")
    assert train.main(other) == 2 and not traces
    err = capsys.readouterr().err.strip().splitlines()
    assert "records batch pomdp_b0 as the points [[0]]" in err[-1]
    for a, b in zip(before, _leaves(out / "points" / "g1", "pomdp"), strict=True):
        np.testing.assert_array_equal(a, b)
    # with the batching that started it, the resume skips the three done batches
    # and finishes the cut one from its last checkpoint (nothing left to train)
    g3 = _leaves(out / "points" / "g3", "pomdp")
    assert train.main(again) == 0 and not traces
    err = capsys.readouterr().err
    assert err.count("already done; skipped") == 3
    assert "[pomdp_b3] resumed from checkpoint" in err
    assert stage_done(out / "points" / "g3", "pomdp")
    for a, b in zip(g3, _leaves(out / "points" / "g3", "pomdp"), strict=True):
        np.testing.assert_array_equal(a, b)

    # a point is its standalone run, bit for bit (one setting at a time: the
    # standalone program's shapes)
    alone = tmp_path / "alone"
    sets = ["--set", "trustor.ppo.lr=3e-4", "--set", "trustor.ppo.ent_coef=0.05"]
    assert _pomdp_from(tiny_run, alone, *sets) == 0
    point = out / "points" / "g3"
    assert load_run(point) == load_run(alone)
    for a, b in zip(_leaves(point, "pomdp"), _leaves(alone, "pomdp"), strict=True):
        np.testing.assert_array_equal(a, b)

    # all settings side by side in one vmapped program: the same learners up to the
    # float rounding of the larger batch
    wide = tmp_path / "wide"
    assert _pomdp_from(tiny_run, wide, *grid) == 0
    for name in ("g0", "g3"):
        for a, b in zip(
            _leaves(wide / "points" / name, "pomdp"),
            _leaves(out / "points" / name, "pomdp"),
            strict=True,
        ):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)

    # the sweep's evaluation: every point in one rollout, per point the replicates
    import eval as evaluate
    from jaxtrust.eval import evaluation

    assert evaluate.main(["--run", str(out), "--episodes", "1"]) == 0
    grid = json.loads((out / "results.json").read_text())["grid"]
    rows = grid["methods"]["pomdp"]
    assert [r["point"] for r in rows] == ["g0", "g1", "g2", "g3"]
    assert sorted(r["rank"] for r in rows) == [1, 2, 3, 4]
    assert grid["reference"] == "g0" and "vs_reference" not in rows[0]
    for r in rows[1:]:
        assert r["vs_reference"]["p_holm"] >= r["vs_reference"]["p"]
    # a point's replicates are its learners evaluated as a run of their own
    g3 = out / "points" / "g3"
    alone = evaluation.evaluate_method(load_run(g3), g3, "pomdp", 1)
    np.testing.assert_allclose(
        rows[3]["per_replicate"], alone.mean(axis=(1, 2)), atol=1e-3
    )
    figs = sorted(p.name for p in (out / "figures").iterdir())
    assert figs == [
        "sweep_pomdp_trustor.ppo.lr_trustor.ppo.ent_coef.png",
        "sweep_trustor.ppo.ent_coef.png",
        "sweep_trustor.ppo.lr.png",
    ]
    assert "| g3 |" in (out / "sweep.md").read_text()
    assert evaluate.main(["--run", str(out), "--reference", "trustor.ppo.lr=1"]) == 2


def _count_traces(monkeypatch, module):
    """A list that grows by one every time a program built by module.make_train
    traces its chunk."""
    traces = []
    make_train = module.make_train

    def counting(*a, **kw):
        init, chunk = make_train(*a, **kw)

        def traced(rs, hyper=None):
            traces.append(1)
            return chunk(rs, hyper)

        return init, traced

    monkeypatch.setattr(module, "make_train", counting)
    return traces


def test_gate_noise_shaping_and_gate_init_are_inputs_of_one_program(
    tiny_run, tmp_path, monkeypatch
):
    """trustor.ROW_INPUTS and ROW_INIT enter the learner's program as arrays (the
    init's per-row env params and tie flags): eight settings of gate noise x the solo
    potential's weight x the heads' initialisation, one compilation, and the point
    with none of them (whose standalone run has no noise and no shaping at all) and
    the one with all three are their standalone runs bit for bit."""
    traces = _count_traces(monkeypatch, trustor)
    out = tmp_path / "rows"
    args = ["--from", str(tiny_run), "--out", str(out), "--stages", "trustpomdp"]
    args += ["--set", "trustor.own_credit=0"]
    grid = ["--grid", "trustor.gate_noise=0,0.3"]
    grid += ["--grid", "trustor.solo_potential=0,1"]
    grid += ["--grid", "trustor.ppo.gate_init=independent,tied"]
    assert train.main(args + grid + ["--max-batch", "1", "--no-eval"]) == 0
    assert len(traces) == 1  # eight settings, eight runs, one compilation
    names = [f"g{k}" for k in range(8)]
    digests = {
        json.loads((out / "points" / g / "summary.json").read_text())["stages"][
            "trustpomdp"
        ]["digest"]
        for g in names
    }
    assert len(digests) == 8
    for point, sets in (
        ("g0", ["gate_noise=0", "solo_potential=0", "ppo.gate_init=independent"]),
        ("g7", ["gate_noise=0.3", "solo_potential=1", "ppo.gate_init=tied"]),
    ):
        alone = tmp_path / f"alone_{point}"
        base = ["--from", str(tiny_run), "--out", str(alone), "--no-eval"]
        sets = [f"trustor.{v}" for v in sets + ["own_credit=0"]]
        extra = [x for v in sets for x in ("--set", v)]
        assert train.main(base + ["--stages", "trustpomdp"] + extra) == 0
        mine = _leaves(out / "points" / point, "trustpomdp")
        for a, b in zip(mine, _leaves(alone, "trustpomdp"), strict=True):
            np.testing.assert_array_equal(a, b)


def test_replicate_populations_are_new_trustees_each_a_standalone_run(
    tiny_run, tmp_path, monkeypatch
):
    traces = _count_traces(monkeypatch, trustees)
    out = tmp_path / "pops"
    args = ["--preset", "tiny", "--seeds", "2", "--out", str(out), "--no-eval"]
    stages = ["--stages", "trustees,pomdp"]
    # one population at a time: the standalone program's shapes
    assert train.main(args + stages + ["--populations", "2", "--max-batch", "1"]) == 0
    assert len(traces) == 1  # the two populations' trustees: one compilation
    g0, g1 = out / "points" / "g0", out / "points" / "g1"
    assert load_run(g1).population == 1 and load_run(g0).population == 0
    # population 0 is the single population of a run without --populations
    for a, b in zip(
        _leaves(g0, "trustees"), _leaves(tiny_run, "trustees"), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    # population 1: other trustees, and those of a standalone run with population=1
    assert any(
        not np.array_equal(a, b)
        for a, b in zip(_leaves(g0, "trustees"), _leaves(g1, "trustees"), strict=True)
    )
    alone = tmp_path / "alone"
    assert (
        train.main(
            ["--preset", "tiny", "--seeds", "2", "--out", str(alone), "--no-eval"]
            + ["--stages", "trustees,pomdp", "--set", "population=1"]
        )
        == 0
    )
    for stage in ("trustees", "pomdp"):  # pomdp: one setting per population's batch
        mine, theirs = _leaves(g1, stage), _leaves(alone, stage)
        for a, b in zip(mine, theirs, strict=True):
            np.testing.assert_array_equal(a, b)
    # each population's learners trained beside its own trustees
    summ = [json.loads((g / "summary.json").read_text())["stages"] for g in (g0, g1)]
    assert summ[0]["pomdp"]["digest"] != summ[1]["pomdp"]["digest"]
    # the trait report sets the two populations' members side by side
    import eval as evaluate

    assert evaluate.main(["--run", str(out), "--trustees"]) == 0
    pop = json.loads((out / "trustee_traits.json").read_text())["populations"]
    assert pop["populations"] == [0, 1] and len(pop["members"]) == 10
    name = summ[1]["trustees"]["members"][6]["name"]
    mine = [s["trustees"]["members"][6]["trustee_entropy"] for s in summ]
    assert pop["members"][name]["trustee_entropy"]["values"] == mine
    assert summ[1]["trustees"]["last_metrics"] == json.loads(
        (alone / "summary.json").read_text()
    )["stages"]["trustees"]["last_metrics"] | {"wall_s": ANY}
    # the evaluation pools the populations: one setting, population x seed replicates
    assert evaluate.main(["--run", str(out), "--episodes", "1"]) == 0
    (row,) = json.loads((out / "results.json").read_text())["grid"]["methods"]["pomdp"]
    assert row["point"] == "g0,g1" and len(row["per_replicate"]) == 4
    assert set(row["per_population"]) == {"0", "1"}
    assert train.main(args + ["--populations", "0"]) == 2


def test_trustee_settings_train_as_rows_of_one_program_and_share_what_eq1_reads(
    tiny_run, tmp_path, monkeypatch
):
    """The ABI weights are the trustee program's inputs: the settings of a grid train
    side by side in one compilation; Eq. 1's beta acts after training, so points that
    differ only in it share one training and each is saved with its own beta."""
    traces = _count_traces(monkeypatch, trustees)
    out = tmp_path / "abi"
    grid = ["--grid", "trustee.alpha_high_b=0,0.5"]
    grid += ["--grid", "trustee.low_ability_beta=0.1,1"]
    args = ["--preset", "tiny", "--out", str(out), "--stages", "trustees", "--no-eval"]
    assert train.main(args + grid) == 0
    assert len(traces) == 1
    runs = [out / "points" / f"g{k}" for k in range(4)]
    summ = [json.loads((r / "summary.json").read_text())["stages"] for r in runs]
    assert [s["trustees"]["sweep"] for s in summ] == [
        {"stage_rows": 10, "setting": k} for k in (0, 0, 1, 1)
    ]
    digests = [s["trustees"]["digest"] for s in summ]
    assert digests[0] == digests[1] != digests[2] == digests[3]
    assert [load_run(r).trustee.low_ability_beta for r in runs] == [0.1, 1, 0.1, 1]
    # alpha 0 is the default: the tiny run's trustees, to the float rounding of the
    # larger batch
    for a, b in zip(
        _leaves(runs[0], "trustees"), _leaves(tiny_run, "trustees"), strict=True
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)
    # each point's metrics are its setting's rows, at its own steps
    lines = (runs[2] / "metrics.jsonl").read_text().splitlines()
    last = json.loads(lines[-1])
    assert (
        last["stage"] == "trustees"
        and last["env_steps"] == summ[2]["trustees"]["env_steps"]
    )
    assert last == summ[2]["trustees"]["last_metrics"]
    assert last != summ[0]["trustees"]["last_metrics"]

    # the sweep's trait report: every point's members, and per governed field a row
    import eval as evaluate

    assert evaluate.main(["--run", str(out), "--trustees"]) == 0
    with open(out / "trustee_traits.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 10 and rows[0]["trustee.low_ability_beta"] == "0.1"
    report = json.loads((out / "trustee_traits.json").read_text())["fields"]
    assert [r["field"] for r in report] == [
        "trustee.alpha_high_b",
        "trustee.low_ability_beta",
    ]
    assert report[0]["values"] == [0.0, 0.5] and len(report[0]["per_member"]) == 6
    assert evaluate.main(["--run", str(out), "--trustees", "--inference"]) == 2


def test_the_trait_report_sets_replicate_populations_side_by_side():
    from jaxtrust.pipeline import sweep_traits

    pts = [(0, 1e-4), (0, 3e-4), (1, 1e-4), (1, 3e-4)]
    record = {
        "fields": ["population", "trustor.ppo.lr"],
        "points": [
            {"name": f"g{k}", "values": {"population": p, "trustor.ppo.lr": lr}}
            for k, (p, lr) in enumerate(pts)
        ],
    }
    row = dict.fromkeys(sweep_traits.POPULATION_TRAITS, 0.0)
    traits = {
        f"g{k}": [dict(row, name="lowA_lowB_lowI", trustee_bad_lettuce=5.0 + 3 * p)]
        for k, (p, _) in enumerate(pts)
    }
    pop = sweep_traits.populations(record, traits)
    bad = pop["members"]["lowA_lowB_lowI"]["trustee_bad_lettuce"]
    assert pop["populations"] == [0, 1] and bad == {"values": [5.0, 8.0], "spread": 3.0}
    assert sweep_traits.summarise(record, traits) == []  # no field an equation governs
    assert (
        sweep_traits.populations(dict(record, fields=["trustor.ppo.lr"]), traits)
        is None
    )


def test_the_trait_report_says_whether_each_trait_moves_as_its_equation_says():
    from jaxtrust.pipeline import sweep_traits

    record = {
        "fields": ["trustee.delta_low_i", "trustee.shaping_scale"],
        "points": [
            {
                "name": f"g{k}",
                "values": {"trustee.delta_low_i": d, "trustee.shaping_scale": s},
            }
            for k, (d, s) in enumerate(
                [(0, 1), (0, 2), (20, 1), (20, 2), (40, 1), (40, 2)]
            )
        ],
    }

    def members(bad):  # a low-integrity member and one that the field leaves alone
        return [
            {"name": "highA_highB_lowI", "trustee_bad_lettuce": bad},
            {"name": "highA_highB_highI_1", "trustee_bad_lettuce": 100.0},
        ]

    rising = {
        p["name"]: members(p["values"]["trustee.delta_low_i"] / 10)
        for p in record["points"]
    }
    (row,) = sweep_traits.summarise(record, rising)
    assert row["mean"] == [0.0, 2.0, 4.0] and row["as_expected"] and row["monotone"]
    assert list(row["per_member"]) == ["highA_highB_lowI"]
    bumpy = dict(rising, g2=members(9.0), g3=members(9.0))
    (row,) = sweep_traits.summarise(record, bumpy)
    assert row["as_expected"] and not row["monotone"]
    falling = {k: members(-v[0]["trustee_bad_lettuce"]) for k, v in rising.items()}
    (row,) = sweep_traits.summarise(record, falling)
    assert not row["as_expected"]


def test_a_sweep_report_over_named_options_draws_and_tabulates_them(tmp_path):
    """gate_init's values are names: the table, the reference and the figures take
    them as they are (no training: a record and rewards made up here)."""
    from jaxtrust.pipeline import sweep_report

    record = {
        "fields": ["trustor.gate_noise", "trustor.ppo.gate_init"],
        "grid": {},
        "points": [
            {
                "name": f"g{k}",
                "values": {"trustor.gate_noise": n, "trustor.ppo.gate_init": i},
            }
            for k, (n, i) in enumerate(
                [
                    (0.0, "independent"),
                    (0.0, "tied"),
                    (0.2, "independent"),
                    (0.2, "tied"),
                ]
            )
        ],
    }
    record["grid"] = {f: [] for f in record["fields"]}
    rewards = {"trustpomdp": np.arange(4 * 3 * 2 * 1, dtype=float).reshape(4, 3, 2, 1)}
    ref = sweep_report.reference_of(
        record, "trustor.gate_noise=0.2,trustor.ppo.gate_init=tied"
    )
    assert ref == "g3"
    grid = sweep_report.summarise(record, rewards, ref)
    assert [r["rank"] for r in grid["methods"]["trustpomdp"]] == [4, 3, 2, 1]
    assert "| g1 | 0 | tied |" in sweep_report.markdown(grid, 1)
    paths = sweep_report.draw(grid, tmp_path)
    assert {p.name for p in paths} == {
        "sweep_trustor.gate_noise.png",
        "sweep_trustor.ppo.gate_init.png",
        "sweep_trustpomdp_trustor.gate_noise_trustor.ppo.gate_init.png",
    }


def test_a_sweep_report_pools_replicate_populations_per_setting():
    """With population swept, a setting's replicates are population x seed, paired
    with the reference's by (population, seed) (rewards made up here)."""
    from scipy import stats as sps

    from jaxtrust.pipeline import sweep_report

    combos = [(0, 0.0), (0, 0.2), (1, 0.0), (1, 0.2)]
    record = {
        "fields": ["population", "trustor.gate_noise"],
        "grid": {"population": [0, 1], "trustor.gate_noise": [0.0, 0.2]},
        "points": [
            {"name": f"g{k}", "values": {"population": p, "trustor.gate_noise": n}}
            for k, (p, n) in enumerate(combos)
        ],
    }
    rng = np.random.default_rng(0)
    rew = rng.normal(100, 10, (4, 3, 2, 1))  # points, seeds, partners, episodes
    ref = sweep_report.reference_of(record, "trustor.gate_noise=0")
    assert ref == "g0"  # the setting's first population
    grid = sweep_report.summarise(record, {"pomdp": rew}, ref)
    assert grid["fields"] == ["trustor.gate_noise"] and grid["populations"] == [0, 1]
    rows = grid["methods"]["pomdp"]
    assert [r["point"] for r in rows] == ["g0,g2", "g1,g3"]
    reps = rew.mean(axis=(2, 3))
    mine, base = np.r_[reps[1], reps[3]], np.r_[reps[0], reps[2]]
    np.testing.assert_allclose(rows[1]["per_replicate"], mine, atol=1e-3)
    assert rows[1]["per_population"] == {
        "0": round(float(reps[1].mean()), 3),
        "1": round(float(reps[3].mean()), 3),
    }
    vs = rows[1]["vs_reference"]
    assert vs["paired"] == 6
    np.testing.assert_allclose(vs["mean_diff"], (mine - base).mean(), atol=1e-3)
    np.testing.assert_allclose(vs["p"], sps.ttest_rel(mine, base).pvalue)
    text = sweep_report.markdown(grid, 1)
    assert "| g1,g3 | 0.2 |" in text and "Populations 0, 1, pooled" in text
    with pytest.raises(sweep_report.UsageError, match="matches 0 points"):
        sweep_report.reference_of(record, "trustor.gate_noise=0.4")


def test_points_share_a_rollout_only_with_one_network_kitchen_and_belief(tmp_path):
    from jaxtrust.pipeline import sweep_report

    base = config.preset("tiny")
    hidden = config.apply_overrides(base, ["kitchen.hidden_quality=true"])
    runs = []
    for k, digest in enumerate(("a", "a", "b")):
        run = tmp_path / f"g{k}"
        run.mkdir()
        summary = {"stages": {"inference": {"digest": digest}}}
        (run / "summary.json").write_text(json.dumps(summary))
        runs.append(run)
    key = sweep_report.rollout_key
    assert key(base, runs[0], "trustpomdp") == key(base, runs[1], "trustpomdp")
    # another population's belief model, or another kitchen: a rollout of its own
    assert key(base, runs[0], "trustpomdp") != key(base, runs[2], "trustpomdp")
    assert key(base, runs[0], "pomdp") == key(base, runs[2], "pomdp")
    assert key(base, runs[0], "pomdp") != key(hidden, runs[0], "pomdp")


def test_a_sweep_report_compares_the_methods_per_setting_over_replicates():
    """The verdict's table: each method against TrustPOMDP, paired over (population,
    seed) replicates, Holm over the methods (rewards made up here)."""
    from scipy import stats as sps

    from jaxtrust.eval import stats
    from jaxtrust.pipeline import sweep_report

    record = {
        "fields": ["population"],
        "grid": {"population": [0, 1]},
        "points": [{"name": f"g{p}", "values": {"population": p}} for p in (0, 1)],
    }
    rng = np.random.default_rng(1)
    shape = (2, 4, 3, 2)  # points, seeds, partners, episodes
    rew = {
        m: rng.normal(mu, 20, shape)
        for m, mu in (("trustpomdp", 100), ("pomdp", 90), ("fcp", 60))
    }
    (c,) = sweep_report.compare_methods(record, rew)
    assert c["setting"] == "g0,g1" and [r["method"] for r in c["methods"]] == [
        "pomdp",
        "fcp",
    ]
    base = rew["trustpomdp"].mean(axis=(2, 3)).ravel()
    ps = []
    for r in c["methods"]:
        mine = rew[r["method"]].mean(axis=(2, 3)).ravel()
        d = mine - base
        assert r["replicates"] == 8
        np.testing.assert_allclose(r["mean_diff"], d.mean(), atol=1e-3)
        np.testing.assert_allclose(r["t_p"], sps.ttest_rel(mine, base).pvalue)
        np.testing.assert_allclose(r["wilcoxon_p"], sps.wilcoxon(mine, base).pvalue)
        np.testing.assert_allclose(
            r["mde"], stats.paired_mde(float(d.std(ddof=1)), 8), atol=1e-3
        )
        ps.append(r["t_p"])
    np.testing.assert_allclose([r["t_p_holm"] for r in c["methods"]], stats.holm(ps))
    text = "\n".join(sweep_report.methods_markdown([c]))
    assert "## Methods against trustpomdp, g0,g1" in text and "| fcp |" in text
    assert sweep_report.compare_methods(record, {"pomdp": rew["pomdp"]}) == []


def _evaluated_sweep(path, layout, rng, shift):
    """A sweep directory as eval.py --run SWEEP leaves it (2 populations, 2 seeds,
    every C.2 partner, 1 episode; rewards made up): {method: rewards}."""
    from jaxtrust.kitchen import partners

    path.mkdir(parents=True)
    record = {
        "base": {"layout": layout},
        "fields": ["population"],
        "grid": {"population": [0, 1]},
        "points": [{"name": f"g{p}", "values": {"population": p}} for p in (0, 1)],
    }
    (path / "sweep.json").write_text(json.dumps(record))
    n = len(partners.EVAL_PARTNERS)
    rew = {
        "trustpomdp": rng.normal(100 + shift, 10, (2, 2, n, 1)),
        "pomdp": rng.normal(95, 10, (2, 2, n, 1)),
    }
    with open(path / "sweep_episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point", "method", "seed", "partner", "episode", "team_reward"])
        for m, r in rew.items():
            for (k, s, q, e), x in np.ndenumerate(r):
                w.writerow([f"g{k}", m, s, partners.EVAL_PARTNERS[q], e, x])
    return rew


def test_pooled_sweeps_pair_the_methods_over_layouts_populations_and_seeds(
    tmp_path, capsys
):
    from scipy import stats as sps

    import eval as evaluate

    rng = np.random.default_rng(2)
    a = _evaluated_sweep(tmp_path / "ra", "resource_asymmetry", rng, 0)
    b = _evaluated_sweep(tmp_path / "dr", "divided_room", rng, 20)
    out = tmp_path / "pooled"
    args = ["--pool", str(tmp_path / "ra"), str(tmp_path / "dr"), "--out", str(out)]
    assert evaluate.main(args) == 0
    grid = json.loads((out / "results.json").read_text())["grid"]
    (c,) = grid["methods_compared"]
    (row,) = c["methods"]
    assert c["setting"].count(",") == 3 and row["replicates"] == 8
    mine = np.r_[
        a["pomdp"].mean(axis=(2, 3)).ravel(), b["pomdp"].mean(axis=(2, 3)).ravel()
    ]
    base = np.r_[
        a["trustpomdp"].mean(axis=(2, 3)).ravel(),
        b["trustpomdp"].mean(axis=(2, 3)).ravel(),
    ]
    np.testing.assert_allclose(row["mean_diff"], (mine - base).mean(), atol=1e-3)
    np.testing.assert_allclose(row["t_p"], sps.ttest_rel(mine, base).pvalue)
    # the cells are (layout, partner): 2 x 9, each the mean over its replicates
    mine_c = np.r_[a["pomdp"].mean(axis=(0, 1, 3)), b["pomdp"].mean(axis=(0, 1, 3))]
    base_c = np.r_[
        a["trustpomdp"].mean(axis=(0, 1, 3)), b["trustpomdp"].mean(axis=(0, 1, 3))
    ]
    np.testing.assert_allclose(
        row["partner_cells_wilcoxon_p"], sps.wilcoxon(mine_c, base_c).pvalue
    )
    assert "resource_asymmetry:0" in grid["methods"]["pomdp"][0]["per_population"]
    assert (out / "sweep.md").is_file()
    # two sweeps of one layout, or a sweep not evaluated: one line and exit 2
    _evaluated_sweep(tmp_path / "ra2", "resource_asymmetry", rng, 0)
    capsys.readouterr()
    bad = ["--pool", str(tmp_path / "ra"), str(tmp_path / "ra2"), "--out", str(out)]
    assert evaluate.main(bad) == 2
    assert "two sweeps on one layout" in capsys.readouterr().err
    (tmp_path / "dr" / "sweep_episodes.csv").unlink()
    assert evaluate.main(args) == 2
    assert "is not evaluated" in capsys.readouterr().err
