"""results.json summary, its schema check, report.md and the figures."""

import copy
import json

import numpy as np
import pytest
from PIL import Image

from jaxtrust.eval import figures, report, stats
from jaxtrust.eval import results as results_io
from jaxtrust.kitchen import env, render
from jaxtrust.kitchen.layout import load
from jaxtrust.kitchen.partners import EVAL_PARTNERS

LAYOUTS = ("resource_asymmetry", "divided_room")
BASE = {
    "trustpomdp": 600.0,
    "trustpomdp_continuous": 580.0,
    "pomdp": 500.0,
    "fcp": 300.0,
}


def _episodes():
    """Records: 2 layouts x methods x 2 seeds x 11 partners x 2 episodes; mep on one
    layout only. Reward = base + 10 * partner index + seed + episode noise."""
    rng = np.random.default_rng(0)
    rows = []
    for lay in LAYOUTS:
        methods = dict(BASE, **({"mep": 250.0} if lay == "divided_room" else {}))
        for m, base in methods.items():
            for seed in (0, 1):
                for p, partner in enumerate(EVAL_PARTNERS):
                    for ep in range(2):
                        r = base + 10 * p + seed + float(rng.normal(0, 5))
                        rows.append((lay, m, seed, partner, ep, r))
    return rows


@pytest.fixture(scope="module")
def results():
    return results_io.summarise(_episodes())


def _cell_means(rows, keep):
    """Mean of each (layout, seed, partner) cell of the rows kept, in first-seen
    order."""
    cells = {}
    for r in rows:
        if keep(r):
            cells.setdefault((r[0], r[2], r[3]), []).append(r[5])
    return np.array([np.mean(v) for v in cells.values()])


def test_summarise_shape_and_numbers(results):
    rows = _episodes()
    assert list(results["layouts"]) == list(LAYOUTS)
    dr = results["layouts"]["divided_room"]
    assert list(dr["methods"]) == [
        "trustpomdp",
        "trustpomdp_continuous",
        "pomdp",
        "fcp",
        "mep",
    ]
    cell = dr["methods"]["pomdp"]
    # the statistics are over (layout, seed, partner) cells: 2 seeds x 9 distinct
    # partners
    x = _cell_means(rows, lambda r: r[:2] == ("divided_room", "pomdp"))
    assert cell["n_episodes"] == 44 and cell["n_seeds"] == 2 and cell["n_units"] == 18
    m, lo, hi = stats.mean_ci(x)
    np.testing.assert_allclose([cell["mean"], *cell["ci95"]], [m, lo, hi])
    # pass_lettuce appears twice in the set: its mean pools both copies (8 episodes)
    pl = [
        r[5]
        for r in rows
        if r[:2] == ("divided_room", "pomdp") and r[3] == "pass_lettuce"
    ]
    assert len(pl) == 8
    assert cell["per_partner"]["pass_lettuce"] == pytest.approx(np.mean(pl))
    assert list(cell["per_partner"]) == list(dict.fromkeys(EVAL_PARTNERS))
    assert len(dr["tests"]) == 10 and {t["a"] for t in dr["tests"]} >= {"trustpomdp"}
    # pooled: only methods on every layout (no mep), the cells of both layouts
    pooled = results["pooled"]
    assert list(pooled["methods"]) == list(BASE) and len(pooled["tests"]) == 6
    assert pooled["methods"]["fcp"]["n_episodes"] == 88
    assert pooled["methods"]["fcp"]["n_units"] == 36
    t = next(t for t in pooled["tests"] if (t["a"], t["b"]) == ("trustpomdp", "fcp"))
    ref = stats.mann_whitney(
        _cell_means(rows, lambda r: r[1] == "trustpomdp"),
        _cell_means(rows, lambda r: r[1] == "fcp"),
    )
    assert t["U"] == ref["U"] and t["p"] == ref["p"] and t["p_holm"] >= t["p"]
    # paired: each method's mean per (layout, partner) over seeds and episodes, matched
    pt = next(
        t for t in pooled["paired_tests"] if (t["a"], t["b"]) == ("trustpomdp", "fcp")
    )
    assert pt["n"] == 18  # 2 layouts x 9 distinct partners

    def per_partner(m):
        cells = {}
        for r in rows:
            if r[1] == m:
                cells.setdefault((r[0], r[3]), []).append(r[5])
        return [np.mean(v) for v in cells.values()]

    ref = stats.paired_tests(
        {
            "a": dict(enumerate(per_partner("trustpomdp"))),
            "b": dict(enumerate(per_partner("fcp"))),
        }
    )[0]
    assert pt["W"] == ref["W"] and pt["p"] == pytest.approx(ref["p"])
    assert pt["mean_diff"] == pytest.approx(300.0, abs=5)  # base 600 against 300
    assert results["meta"]["unit"] == "cell"
    assert results["meta"]["cells_with_identical_episodes"] == 0.0  # noisy episodes
    # the json round trip validates and keeps every number
    assert json.loads(json.dumps(results)) == results
    results_io.validate(json.loads(json.dumps(results)))


def test_episode_unit_treats_every_episode_as_a_sample():
    rows = _episodes()
    res = results_io.summarise(rows, unit="episode")
    cell = res["layouts"]["divided_room"]["methods"]["pomdp"]
    x = [r[5] for r in rows if r[:2] == ("divided_room", "pomdp")]
    np.testing.assert_allclose([cell["mean"], *cell["ci95"]], stats.mean_ci(x))
    assert cell["n_units"] == 44
    with pytest.raises(ValueError, match="unknown statistical unit"):
        results_io.summarise(rows, unit="seed")


def test_repeated_identical_episodes_add_no_evidence_in_cells():
    """Deterministic episodes: every episode of a cell repeats one outcome. Repeating
    them 10 times must not change the cell statistics, while treating the repeats as
    samples makes the same difference look far more significant."""
    rng = np.random.default_rng(1)
    base = {
        (m, s, p): 100.0 * (m == "trustpomdp") + float(rng.normal(0, 300))
        for m in ("trustpomdp", "fcp")
        for s in (0, 1)
        for p in EVAL_PARTNERS
    }

    def rows(k):
        return [
            ("divided_room", m, s, p, e, v)
            for (m, s, p), v in base.items()
            for e in range(k)
        ]

    once, ten = results_io.summarise(rows(2)), results_io.summarise(rows(20))
    t1 = once["layouts"]["divided_room"]["tests"][0]
    t10 = ten["layouts"]["divided_room"]["tests"][0]
    assert t1["U"] == t10["U"] and t1["p"] == pytest.approx(t10["p"])
    np.testing.assert_allclose(
        once["pooled"]["methods"]["fcp"]["ci95"],
        ten["pooled"]["methods"]["fcp"]["ci95"],
    )
    assert ten["meta"]["cells_with_identical_episodes"] == 1.0
    by_episode = results_io.summarise(rows(20), unit="episode")["layouts"][
        "divided_room"
    ]
    assert by_episode["tests"][0]["p"] < t1["p"] / 10


def test_summarise_accepts_dicts_and_columns_and_rejects_unknown_methods():
    rows = _episodes()
    keys = results_io.FIELDS
    as_dicts = results_io.summarise([dict(zip(keys, r, strict=True)) for r in rows])
    cols = {k: [r[i] for r in rows] for i, k in enumerate(keys)}
    assert results_io.summarise(cols) == as_dicts == results_io.summarise(rows)
    with pytest.raises(ValueError, match="unknown method"):
        results_io.summarise(
            [("divided_room", "trust_pomdp", 0, "pass_plate", 0, 1.0)] * 3
        )


@pytest.mark.parametrize(
    "breaks, message",
    [
        (lambda r: r.pop("pooled"), "missing key 'pooled'"),
        (lambda r: r["layouts"]["divided_room"]["methods"]["fcp"].pop("ci95"), "ci95"),
        (
            lambda r: r["layouts"]["divided_room"]["methods"]["fcp"].update(
                ci95=[0.0, 1.0]
            ),
            "does not contain the mean",
        ),
        (
            lambda r: r["layouts"]["divided_room"]["methods"]["fcp"].update(n_seeds=99),
            "n_seeds",
        ),
        (
            lambda r: r["layouts"]["divided_room"]["methods"]["fcp"].update(
                mean=float("nan")
            ),
            "finite number",
        ),
        (
            lambda r: r["layouts"]["divided_room"]["tests"].pop(),
            "each of the 10 method pairs",
        ),
        (lambda r: r["pooled"]["tests"][0].update(p_holm=-0.1), "p_holm"),
        (lambda r: r["pooled"]["tests"][0].update(p=0.5, p_holm=0.1), "below p"),
        (
            lambda r: r["layouts"]["divided_room"]["methods"].update(
                random=r["layouts"]["divided_room"]["methods"]["fcp"]
            ),
            "unknown method 'random'",
        ),
        (lambda r: r["layouts"].clear(), "non-empty dict of layouts"),
    ],
)
def test_validate_rejects_broken_results(results, breaks, message):
    broken = copy.deepcopy(results)
    breaks(broken)
    with pytest.raises(ValueError, match=message):
        results_io.validate(broken)


def test_write_results_and_report(results, tmp_path):
    path = results_io.write_results(tmp_path, results)
    assert results_io.load_results(path) == results
    fig = figures.team_reward_bars(results, tmp_path / "fig" / "team_reward.png")
    md = report.write_report(
        tmp_path,
        results,
        {"team_reward": fig, "belief_dynamics_divided_room": fig},
        {"Notes": "A hand-written note."},
    )
    text = md.read_text()
    assert md == tmp_path / "report.md"
    assert "## Layout: divided_room" in text and "## Pooled over layouts" in text
    assert "![team_reward](fig/team_reward.png)" in text
    assert "A hand-written note." in text
    assert "(Fig. 6, 11). divided room." in text  # caption found by prefix
    # the reading names the best method and the significant differences
    assert "Highest mean team reward: **trustpomdp**" in text
    assert "trustpomdp > fcp (p_holm" in text
    assert "| pass_plate | no |" in text and "| pass_lettuce | yes |" in text
    assert "Paired over partners (Wilcoxon signed-rank" in text
    assert "paired test(s)" in text and "trustpomdp > fcp (mean difference" in text
    assert "Hidden quality" not in text  # the paper's kitchen
    hidden = copy.deepcopy(results)
    hidden["meta"]["hidden_quality"] = {"divided_room": True, "other": False}
    text = report.write_report(tmp_path, hidden, {}).read_text()
    assert "bad attribute of an item it does not hold) in divided_room." in text


def _source(directory, rows, **meta):
    """An evaluation directory as eval.py leaves it: results.json and episodes.csv."""
    res = results_io.summarise(rows)
    res["meta"].update(meta)
    results_io.write_results(directory, res)
    results_io.write_episodes(directory, rows)
    return directory


def test_episodes_csv_round_trips_and_names_a_bad_line(tmp_path):
    rows = _episodes()
    cols = results_io.read_episodes(results_io.write_episodes(tmp_path, rows))
    assert cols["seed"].tolist() == [r[2] for r in rows]
    assert cols["partner"].tolist() == [r[3] for r in rows]
    np.testing.assert_array_equal(cols["team_reward"], [r[5] for r in rows])  # exact
    text = (tmp_path / "episodes.csv").read_text().splitlines()
    text[3] = text[3].rsplit(",", 1)[0] + ",lots"
    (tmp_path / "episodes.csv").write_text("\n".join(text))
    with pytest.raises(ValueError, match="episodes.csv, line 4"):
        results_io.read_episodes(tmp_path / "episodes.csv")
    (tmp_path / "episodes.csv").write_text("layout,method\n")
    with pytest.raises(ValueError, match="the header must be"):
        results_io.read_episodes(tmp_path / "episodes.csv")


def test_pooling_evaluations_made_apart_equals_one_evaluation(tmp_path):
    rows = _episodes()
    a = _source(
        tmp_path / "a",
        [r for r in rows if r[0] == LAYOUTS[0]],
        greedy_learner=True,
        belief="inferred",
    )
    b = _source(
        tmp_path / "b",
        [r for r in rows if r[0] == LAYOUTS[1]],
        greedy_learner=True,
        belief="inferred",
    )
    res_b = json.loads((b / "results.json").read_text())
    res_b["layouts"][LAYOUTS[1]]["methods"]["pomdp"]["per_partner_wait"] = {
        "pass_plate": 0.5
    }
    (b / "results.json").write_text(json.dumps(res_b))
    cols, pooled = results_io.pool_sources([a, b])
    whole = results_io.summarise(rows)
    assert pooled["pooled"] == whole["pooled"]  # the tests over both layouts' cells
    assert pooled["layouts"][LAYOUTS[0]] == whole["layouts"][LAYOUTS[0]]
    assert len(cols["team_reward"]) == len(rows)
    cell = pooled["layouts"][LAYOUTS[1]]["methods"]["pomdp"]
    assert cell["per_partner_wait"] == {
        "pass_plate": 0.5
    }  # the source's behaviour kept
    assert [s["layouts"] for s in pooled["meta"]["sources"]] == [
        [LAYOUTS[0]],
        [LAYOUTS[1]],
    ]
    assert pooled["meta"]["greedy_learner"] is True
    with pytest.raises(ValueError, match="is in both"):
        results_io.pool_sources([a, b, a])
    c = _source(
        tmp_path / "c",
        [r for r in rows if r[0] == LAYOUTS[1]],
        greedy_learner=False,
        belief="inferred",
    )
    with pytest.raises(ValueError, match="differ in greedy_learner"):
        results_io.pool_sources([a, c])
    with pytest.raises(ValueError, match="has no episodes.csv"):
        results_io.pool_sources([a, tmp_path])


def _size(path):
    with Image.open(path) as im:
        return im.size


def test_figures_write_pngs_of_the_expected_size(results, tmp_path):
    p = figures.team_reward_bars(results, tmp_path / "a.png")
    assert p.stat().st_size > 1000 and _size(p) == (300 * 3, 400)  # 2 layouts + pooled
    p = figures.team_reward_bars(
        results, tmp_path / "b.png", pooled=False, size_px=(640, 360)
    )
    assert _size(p) == (640, 360)
    p = figures.binary_vs_continuous(results, tmp_path / "c.png")
    assert p.stat().st_size > 1000 and _size(p) == (800, 400)
    t = np.arange(60)
    beliefs = np.stack(
        [
            np.stack([0.5 + 0 * t, 1 / (1 + np.exp((t - 30) / 5 * s)), 0.8 + 0 * t], -1)
            for s in (1, -1, 0, 0)
        ]
    )
    p = figures.belief_dynamics(
        beliefs, beliefs[..., 1] > 0.5, tmp_path / "d.png", switch_step=30
    )
    assert p.stat().st_size > 1000 and _size(p) == (900, 4 * 220)
    with pytest.raises(ValueError, match="expected"):
        figures.belief_dynamics(beliefs, beliefs[:2, :, 1] > 0.5, tmp_path / "e.png")


def test_learning_curves_read_the_last_row_of_each_chunk(tmp_path):
    from jaxtrust.rl import runner

    def row(stage, chunk, reward, **extra):
        return json.dumps(
            dict(
                stage=stage,
                chunk=chunk,
                env_steps=100 * chunk * len(reward),
                team_reward_per_episode=reward,
                **extra,
            )
        )

    lines = [
        row("trustees", 1, [1.0, 2.0]),  # not a learner stage asked for
        row("pomdp", 1, [10.0, 20.0]),
        row("pomdp", 2, [30.0, 40.0]),
        row("pomdp", 2, [35.0, 45.0]),  # chunk 2 again after a resume: this one counts
        row("fcp", 1, [5.0, 6.0]),
        '{"stage": "fcp", "chu',
    ]  # a line cut short
    (tmp_path / "metrics.jsonl").write_text("\n".join(lines))
    curves = runner.learning_curves(tmp_path, ("pomdp", "fcp", "mep"))
    assert set(curves) == {"pomdp", "fcp"}
    steps, reward = curves["pomdp"]
    np.testing.assert_array_equal(steps, [100.0, 200.0])  # per seed
    np.testing.assert_array_equal(reward, [[10.0, 20.0], [35.0, 45.0]])
    assert runner.learning_curves(tmp_path / "none", ("pomdp",)) == {}
    p = figures.training_curves(curves, tmp_path / "t.png", title="x")
    assert p.stat().st_size > 1000 and _size(p) == (900, 420)
    with pytest.raises(ValueError, match="expected"):
        figures.training_curves({"pomdp": (steps, reward[0])}, tmp_path / "u.png")


def test_frame_grid_lays_out_rendered_frames(tmp_path):
    lay = load("divided_room")
    _, state = env.reset(None, env.make_params(lay))
    frame = render.render_frame(state, lay)
    rows = {"TrustPOMDP waits": [frame, frame, frame], "POMDP waits in vain": [frame]}
    p = figures.frame_grid(rows, tmp_path / "g.png", pad=4)
    w, h = frame.size
    # width: 3 frames + 2 gaps + 2 borders; height: 2 x (label + frame + pad) + pad
    assert _size(p) == (3 * w + 2 * 4 + 2 * 4, 2 * (figures.LABEL_PX + h + 4) + 4)
    with Image.open(p) as im:
        got = np.asarray(im.convert("RGB"))
    top = 4 + figures.LABEL_PX
    np.testing.assert_array_equal(got[top : top + h, 4 : 4 + w], np.asarray(frame))
