"""Statistics of the evaluation against scipy and hand-worked numbers."""

import numpy as np
import pytest
from scipy import stats as sps

from jaxtrust.eval import stats


def test_t_interval_matches_the_hand_formula():
    x = np.array([2.0, 4.0, 4.0, 5.0, 10.0])
    # mean 5, s^2 = (9 + 1 + 1 + 0 + 25) / 4 = 9, s = 3, sem = 3 / sqrt(5)
    m, lo, hi = stats.mean_ci(x)
    half = sps.t.ppf(0.975, 4) * 3 / np.sqrt(5)  # t_{0.975, 4} = 2.7764
    assert m == 5.0
    np.testing.assert_allclose([lo, hi], [5 - half, 5 + half], rtol=1e-12)
    np.testing.assert_allclose(half, 2.7764451 * 3 / np.sqrt(5), rtol=1e-6)


def test_ci_degenerate_and_errors():
    assert stats.mean_ci([3.0, 3.0, 3.0]) == (3.0, 3.0, 3.0)
    with pytest.raises(ValueError, match="at least 2"):
        stats.mean_ci([1.0])
    with pytest.raises(ValueError, match="unknown CI method"):
        stats.mean_ci([1.0, 2.0], method="wald")


def test_bootstrap_ci_is_scipys_and_near_the_t_interval():
    x = np.random.default_rng(1).normal(10.0, 2.0, 200)
    m, lo, hi = stats.mean_ci(x, method="bootstrap", seed=3)
    ref = sps.bootstrap((x,), np.mean, method="BCa", rng=np.random.default_rng(3))
    np.testing.assert_allclose([lo, hi], ref.confidence_interval, rtol=1e-12)
    _, tlo, thi = stats.mean_ci(x)
    assert lo < m < hi and abs(lo - tlo) < 0.1 and abs(hi - thi) < 0.1


def test_mann_whitney_agrees_with_scipy_and_z_with_the_asymptotic_p():
    a = np.array([1.0, 2.0, 3.0, 3.0, 7.0, 8.0])
    b = np.array([3.0, 5.0, 6.0, 6.0, 9.0, 11.0, 12.0])
    got = stats.mann_whitney(a, b)
    ref = sps.mannwhitneyu(a, b, alternative="two-sided")
    assert got["U"] == ref.statistic and got["p"] == ref.pvalue
    # U by hand: pairs a > b: 7>3, 7>5, 7>6 x2, 8>3, 8>5, 8>6 x2 = 8; ties 3=3 twice: +1
    assert got["U"] == 9.0
    # Z reproduces scipy's asymptotic p without continuity correction
    asym = sps.mannwhitneyu(
        a, b, alternative="two-sided", method="asymptotic", use_continuity=False
    )
    np.testing.assert_allclose(2 * sps.norm.sf(abs(got["z"])), asym.pvalue, rtol=1e-10)
    assert got["z"] < 0  # a is lower
    np.testing.assert_allclose(got["r"], abs(got["z"]) / np.sqrt(13), rtol=1e-12)


def test_mann_whitney_all_tied():
    got = stats.mann_whitney([5.0] * 4, [5.0] * 6)
    assert got["U"] == 12.0 and got["p"] == 1.0 and got["z"] == 0.0 and got["r"] == 0.0


def test_holm_known_example():
    p = [0.01, 0.04, 0.03, 0.005]
    # sorted: 0.005 * 4 = 0.02; 0.01 * 3 = 0.03; 0.03 * 2 = 0.06;
    # 0.04 * 1 = 0.04, raised to 0.06 by the running maximum
    np.testing.assert_allclose(stats.holm(p), [0.03, 0.06, 0.06, 0.02], rtol=1e-12)


def test_holm_clips_at_one_is_monotone_and_never_below_p():
    p = np.random.default_rng(0).uniform(0, 0.6, 9)
    q = stats.holm(p)
    order = np.argsort(p)
    assert np.all(np.diff(q[order]) >= 0) and np.all(q >= p) and q.max() <= 1.0
    np.testing.assert_allclose(stats.holm([0.3, 0.9]), [0.6, 0.9])  # 2 * 0.3; 1 * 0.9
    np.testing.assert_allclose(stats.holm([0.7, 0.8]), [1.0, 1.0])  # 1.4 clipped; max
    with pytest.raises(ValueError):
        stats.holm([0.1, 1.5])


def test_pairwise_tests_cover_every_pair_with_holm():
    rng = np.random.default_rng(2)
    samples = {
        "trustpomdp": rng.normal(3, 1, 30),
        "pomdp": rng.normal(2, 1, 30),
        "fcp": rng.normal(0, 1, 30),
    }
    rows = stats.pairwise_tests(samples, order=("trustpomdp", "pomdp", "fcp"))
    assert [(r["a"], r["b"]) for r in rows] == [
        ("trustpomdp", "pomdp"),
        ("trustpomdp", "fcp"),
        ("pomdp", "fcp"),
    ]
    assert all(set(r) == {"a", "b", "U", "p", "p_holm", "r"} for r in rows)
    ref = sps.mannwhitneyu(samples["pomdp"], samples["fcp"], alternative="two-sided")
    assert rows[2]["U"] == ref.statistic and rows[2]["p"] == ref.pvalue
    np.testing.assert_allclose(
        [r["p_holm"] for r in rows], stats.holm([r["p"] for r in rows])
    )
    assert rows[1]["p_holm"] < 1e-6 and rows[1]["r"] > 0.7


def test_paired_tests_match_scipy_wilcoxon_over_the_common_items():
    a = {"p1": 5.0, "p2": 7.0, "p3": 1.0, "p4": 9.0, "p5": 4.0, "only_a": 100.0}
    b = {"p1": 4.0, "p2": 3.0, "p3": 2.0, "p4": 1.0, "p5": 4.5}
    c = dict(b)  # identical to b: no non-zero difference
    rows = stats.paired_tests({"a": a, "b": b, "c": c})
    assert [(r["a"], r["b"]) for r in rows] == [("a", "b"), ("a", "c"), ("b", "c")]
    ref = sps.wilcoxon([5, 7, 1, 9, 4], [4, 3, 2, 1, 4.5])
    ab = rows[0]
    assert (
        ab["n"] == 5
        and ab["W"] == ref.statistic
        and ab["p"] == pytest.approx(ref.pvalue)
    )
    assert ab["mean_diff"] == pytest.approx(np.mean([1, 4, -1, 8, -0.5]))
    bc = rows[2]
    assert bc["p"] == 1.0 and bc["W"] == 0.0 and bc["mean_diff"] == 0.0
    np.testing.assert_allclose(
        [r["p_holm"] for r in rows], stats.holm([r["p"] for r in rows])
    )


def test_paired_mde_matches_the_hand_value_and_simulated_power():
    # n = 16 pairs, sd 2: (t_.975,15 + t_.8,15) * 2 / 4 = (2.1314 + 0.8662) / 2
    mde = stats.paired_mde(2.0, 16)
    assert mde == pytest.approx(1.4988, abs=0.002)
    # a paired t-test at that true difference rejects in 80% of simulated studies
    rng = np.random.default_rng(0)
    d = rng.normal(mde, 2.0, (4000, 16))
    p = sps.ttest_1samp(d, 0.0, axis=1).pvalue
    assert (p < 0.05).mean() == pytest.approx(0.8, abs=0.02)
    # n = 64: (t_.975,63 + t_.8,63) * 2 / 8 = (1.9983 + 0.8474) / 4
    assert stats.paired_mde(2.0, 64) == pytest.approx(0.7114, abs=0.002)
    assert stats.paired_mde(0.0, 16) == 0.0 and np.isnan(stats.paired_mde(1.0, 1))
