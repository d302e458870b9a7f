"""The analysis against scipy.stats on a hand-made database, and against the paper's
Tables 4-6 (their numbers transcribed from paper/trust-pomdp-paper.txt, appendix C.7).
"""

import itertools
import math
import sqlite3

import numpy as np
import pytest
from scipy import stats as sps

from jaxtrust.eval.stats import holm
from jaxtrust.study.analyze import analyze, family, friedman, paper_r
from jaxtrust.study.design import METHODS
from jaxtrust.study.schema import ITEMS, StudyDB

# Table 5, Divided Room: the six pairs' p and Holm-adjusted p as printed (4 decimals);
# the extraction of this table is intact (every row has its 10 columns)
DIVIDED_ROOM_P = [0.0483, 0.1713, 0.0009, 0.2693, 0.0342, 0.0019]
DIVIDED_ROOM_ADJUSTED = [0.1449, 0.3426, 0.0055, 0.3426, 0.1369, 0.0097]
# (W, n, r) of Table 4 (all six pairs) and Table 6's first row
TABLE_R = [
    (1606.5, 106, 0.3762),
    (1102.5, 106, 0.5305),
    (737.5, 106, 0.6423),
    (1887.5, 106, 0.2902),
    (1275.5, 106, 0.4776),
    (1272.5, 106, 0.4785),
    (1068.5, 106, 0.5409),  # Table 6, I Understand Agent, TrustPOMDP vs POMDP
    (170.0, 36, 0.4268),  # Table 5, Divided Room, TrustPOMDP vs POMDP
]


@pytest.fixture(scope="module")
def results(study):
    with StudyDB.open(study.path, readonly=True) as db:
        return analyze(db)


def _holm_by_hand(p):
    # step-down: sorted ascending, p_(j) * (m - j), running maximum, capped at 1
    order = sorted(range(len(p)), key=lambda i: p[i])
    out, running = [0.0] * len(p), 0.0
    for j, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - j) * p[i]))
        out[i] = running
    return out


def _check_family(fam, values):
    """fam against scipy on values {method: list over the same participants}."""
    n = len(values[METHODS[0]])
    assert fam["n"] == n
    chi2, p = sps.friedmanchisquare(*(values[m] for m in METHODS))
    assert fam["friedman"]["chi2"] == pytest.approx(chi2, rel=1e-12)
    assert fam["friedman"]["p"] == pytest.approx(p, rel=1e-10)
    assert fam["friedman"]["kendall_w"] == pytest.approx(chi2 / (n * 3), rel=1e-12)
    pairs = fam["pairs"]
    assert [(r["a"], r["b"]) for r in pairs] == list(itertools.combinations(METHODS, 2))
    for row in pairs:
        x, y = np.array(values[row["a"]], float), np.array(values[row["b"]], float)
        res = sps.wilcoxon(x, y)
        assert row["W"] == pytest.approx(res.statistic, abs=1e-12)
        assert row["p"] == pytest.approx(res.pvalue, rel=1e-10)
        z = sps.wilcoxon(x, y, method="approx").zstatistic
        nonzero = np.count_nonzero(x != y)
        assert row["n_nonzero"] == nonzero
        assert row["r"] == pytest.approx(abs(z) / math.sqrt(nonzero), rel=1e-10)
        assert row["mean_a"] == pytest.approx(x.mean())
        assert row["mean_diff"] == pytest.approx((x - y).mean())
        assert fam["methods"][row["a"]]["mean"] == pytest.approx(x.mean())
    assert [r["p_holm"] for r in pairs] == pytest.approx(
        _holm_by_hand([r["p"] for r in pairs]), rel=1e-12
    )


def test_overall_reward_matches_scipy(results, study):
    values = {m: [p["reward"][m] for p in study.included] for m in METHODS}
    _check_family(results["team_reward"]["overall"], values)


def test_each_layout_matches_scipy_on_its_own_participants(results, study):
    layouts = results["team_reward"]["layouts"]
    assert set(layouts) == {p["layout"] for p in study.included}
    for lay, fam in layouts.items():
        group = [p for p in study.included if p["layout"] == lay]
        _check_family(fam, {m: [p["reward"][m] for p in group] for m in METHODS})


def test_each_questionnaire_item_matches_scipy(results, study):
    items = results["questionnaire"]
    assert [(k, v["label"]) for k, v in items.items()] == list(ITEMS)
    for j, fam in enumerate(items.values()):
        values = {m: [p["ratings"][m][j] for p in study.included] for m in METHODS}
        _check_family(fam, values)
        # the ratings tie: some pairs drop zero differences
    assert any(r["n_nonzero"] < r["n"] for f in items.values() for r in f["pairs"])


def test_excluded_participants_are_reported_and_not_counted(results, study):
    people = results["participants"]
    assert people["recorded"] == len(study.included) + 3
    assert people["included"] == len(study.included)
    assert people["excluded"]["incomplete"]["codes"] == study.incomplete
    assert people["excluded"]["incomplete"]["count"] == 2
    assert people["excluded"]["failed_attention"]["codes"] == study.failed_attention
    # the excluded (and participant 0's practice rounds) scored 5000: counted, they
    # would lift TrustPOMDP's mean far above any included participant's value
    overall = results["team_reward"]["overall"]["methods"]["trustpomdp"]
    values = [p["reward"]["trustpomdp"] for p in study.included]
    assert overall["mean"] == pytest.approx(np.mean(values))
    assert overall["mean"] < max(values) < 1000


def test_holm_gives_table_5_divided_room_adjusted_column():
    adjusted = holm(DIVIDED_ROOM_P)
    np.testing.assert_allclose(adjusted, DIVIDED_ROOM_ADJUSTED, atol=5e-4)
    # the printed p are rounded to 4 decimals: times m = 6 that is up to 3e-4
    assert np.max(np.abs(adjusted - DIVIDED_ROOM_ADJUSTED)) > 0


@pytest.mark.parametrize(("w", "n", "r"), TABLE_R)
def test_the_papers_r_formula_reproduces_its_tables(w, n, r):
    # Z = (W - n(n+1)/4) / sqrt(n(n+1)(2n+1)/24), r = |Z| / sqrt(n); for the first
    # row: (1606.5 - 2835.5) / 317.27 = -3.874, / sqrt(106) = 0.3762
    assert paper_r(w, n) == pytest.approx(r, abs=5e-5)


def test_without_ties_the_papers_r_is_the_tests_r():
    # no zero differences and no tied |differences|: the two z agree exactly
    rng = np.random.default_rng(3)
    values = {m: rng.normal(i, 1.0, 30) for i, m in enumerate(METHODS)}
    for row in family(values)["pairs"]:
        assert row["n_nonzero"] == 30
        assert row["r_paper"] == pytest.approx(row["r"], rel=1e-12)


def test_no_difference_gives_p_1_and_no_effect():
    values = {m: [3.0, 5.0, 4.0] for m in METHODS}
    fam = family(values)
    assert fam["friedman"] == {"n": 3, "df": 3, "chi2": 0.0, "p": 1.0, "kendall_w": 0.0}
    for row in fam["pairs"]:
        assert (row["W"], row["p"], row["p_holm"], row["r"]) == (0.0, 1.0, 1.0, 0.0)


def test_kendalls_w_is_1_when_every_participant_ranks_alike():
    # each row ranks the four methods 4 3 2 1: chi2 = n (k - 1) = 5 * 3
    values = np.tile([40.0, 30.0, 20.0, 10.0], (5, 1)) + np.arange(5)[:, None]
    f = friedman(values)
    assert f["chi2"] == pytest.approx(15.0) and f["kendall_w"] == pytest.approx(1.0)


def test_the_introduction_is_no_round_and_changes_nothing(results, study, tmp_path):
    """The introductions (every participant's, their steps scored 5000, participant
    1's cut) are neither rounds nor read: the analysis of the same study without them
    is the same, and participant 1 stays included."""
    copy = tmp_path / "without_intros.db"
    with StudyDB.open(study.path, readonly=True) as db:
        n = db.count("participants")
        assert db.count("introductions") == n and db.count("intro_steps") == 2 * n - 1
        cut = db.conn.execute(
            "SELECT code FROM introductions i JOIN participants p "
            "ON p.id = i.participant_id WHERE complete = 0"
        ).fetchall()
        assert cut == [(study.included[1]["code"],)]
        # every round is a task's: 4 tasks x 2 rounds each, participant 0's 4 practices
        assert db.count("rounds") == n * 4 * 2 + 4
        assert db.count("steps") == n * 4 * 2
        dst = sqlite3.connect(copy)
        db.conn.backup(dst)
        dst.close()
    with StudyDB.open(copy) as db:
        with db.conn:
            db.conn.execute("DELETE FROM intro_steps")
            db.conn.execute("DELETE FROM introductions")
        without = analyze(db)

    def strip(r):
        return {**r, "meta": {k: v for k, v in r["meta"].items() if k != "db"}}

    assert strip(without) == strip(results)
    excluded = results["participants"]["excluded"].values()
    assert all(study.included[1]["code"] not in e["codes"] for e in excluded)
