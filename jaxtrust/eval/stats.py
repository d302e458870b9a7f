"""Statistics of the evaluation (section 5.2): means with 95% CIs, Mann-Whitney U, Holm.

Host-only, numpy and scipy.stats. The choices, also in docs/DESIGN.md (Evaluation):
- CI: Student t-interval of the mean, ``scipy.stats.t.interval`` (mean +- t_{n-1} *
  s / sqrt(n)); deterministic and exact for normal data, and with the evaluation's
  >= 110 episodes per cell close to any other choice. ``method="bootstrap"`` gives the
  BCa bootstrap of ``scipy.stats.bootstrap`` (fixed seed) instead.
- Mann-Whitney U: ``scipy.stats.mannwhitneyu(a, b, alternative="two-sided")`` with
  scipy's default method (exact without ties for small samples, otherwise the normal
  approximation with tie and continuity corrections). U is the statistic of `a`: the
  number of pairs (x in a, y in b) with x > y, ties counting 1/2; U > n_a n_b / 2
  means `a` tends to be higher.
- Effect size r = |Z| / sqrt(n_a + n_b), Z = (U - n_a n_b / 2) / sigma_U, sigma_U
  the tie-corrected standard deviation of U under H0 (no continuity correction): the
  Z of scipy's asymptotic test with use_continuity=False. With all values tied,
  sigma_U = 0 and Z = r = 0.
- Holm-Bonferroni step-down adjustment over the family of pairwise tests of one
  table (one layout, or the pooled table). scipy has no Holm (its
  false_discovery_control is Benjamini-Hochberg), statsmodels is not a dependency.
- Paired comparison: ``scipy.stats.wilcoxon(x, y)`` (two-sided, zero differences
  dropped, scipy's default method) over matched items, here the partners of a layout,
  each method's value the mean over its seeds; no non-zero difference gives p = 1.
- Minimum detectable effect of a paired comparison (``paired_mde``): the smallest
  true mean difference that a two-sided paired t-test over n pairs with difference
  standard deviation s detects with the given power, from the noncentral t
  (``scipy.stats.nct``) solved with ``scipy.optimize.brentq``; close to
  (t_{1-alpha/2, n-1} + t_{power, n-1}) s / sqrt(n).
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy import optimize, stats

CI_LEVEL = 0.95


def mean_ci(x, level: float = CI_LEVEL, method: str = "t", seed: int = 0):
    """(mean, lo, hi) of the samples x; method "t" (t-interval) or "bootstrap" (BCa)."""
    x = np.asarray(x, np.float64).reshape(-1)
    if x.size < 2:
        raise ValueError(
            f"a confidence interval needs at least 2 samples, got {x.size}"
        )
    if not np.all(np.isfinite(x)):
        raise ValueError("samples must be finite")
    m = float(x.mean())
    if np.all(x == x[0]):  # no spread: both methods degenerate to the point
        return m, m, m
    if method == "t":
        lo, hi = stats.t.interval(level, x.size - 1, loc=m, scale=stats.sem(x))
    elif method == "bootstrap":
        res = stats.bootstrap(
            (x,),
            np.mean,
            confidence_level=level,
            method="BCa",
            rng=np.random.default_rng(seed),
        )
        lo, hi = res.confidence_interval
    else:
        raise ValueError(f"unknown CI method {method!r}: use 't' or 'bootstrap'")
    return m, float(lo), float(hi)


def u_to_z(u: float, a, b) -> float:
    """Z of the U statistic of sample a against b (normal approximation, tie corrected,
    no continuity correction); 0 when every value is tied."""
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    n1, n2 = a.size, b.size
    n = n1 + n2
    _, counts = np.unique(np.concatenate([a, b]), return_counts=True)
    ties = float((counts**3 - counts).sum())
    var = n1 * n2 / 12.0 * ((n + 1) - ties / (n * (n - 1)))
    if var <= 0:
        return 0.0
    return float((u - n1 * n2 / 2.0) / np.sqrt(var))


def mann_whitney(a, b) -> dict:
    """Two-sided Mann-Whitney U test: {"U", "p", "z", "r"} (see the module doc)."""
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    if a.size == 0 or b.size == 0:
        raise ValueError("Mann-Whitney U needs two non-empty samples")
    res = stats.mannwhitneyu(a, b, alternative="two-sided")
    u = float(res.statistic)
    z = u_to_z(u, a, b)
    r = abs(z) / np.sqrt(a.size + b.size)
    return {"U": u, "p": float(res.pvalue), "z": z, "r": float(r)}


def holm(p) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values, in the order given.

    Sorted ascending, p_(k) becomes max_{j <= k} min(1, (m - j) p_(j)) (j from 0): the
    step-down procedure, monotone in the sorted order, so rejecting where the adjusted
    value is below alpha is Holm's test at level alpha.
    """
    p = np.asarray(p, np.float64).ravel()
    if np.any((p < 0) | (p > 1) | ~np.isfinite(p)):
        raise ValueError("p-values must lie in [0, 1]")
    m = p.size
    order = np.argsort(p, kind="stable")
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adjusted = np.empty(m)
    adjusted[order] = np.maximum.accumulate(scaled)
    return adjusted


def pairwise_tests(samples: dict, order=None) -> list[dict]:
    """Mann-Whitney U between every pair of samples, Holm-adjusted over all pairs.

    samples: {name: array of per-episode values}. Pairs come in the order of `order`
    (default: the dict's), a before b. Returns [{"a", "b", "U", "p", "p_holm", "r"}].
    """
    names = [n for n in (order or samples) if n in samples]
    rows = []
    for a, b in itertools.combinations(names, 2):
        t = mann_whitney(samples[a], samples[b])
        rows.append({"a": a, "b": b, "U": t["U"], "p": t["p"], "r": float(t["r"])})
    adjusted = holm([r["p"] for r in rows]) if rows else []
    for r, q in zip(rows, adjusted, strict=True):
        r["p_holm"] = float(q)
    return [{k: r[k] for k in ("a", "b", "U", "p", "p_holm", "r")} for r in rows]


def paired_tests(samples: dict, order=None) -> list[dict]:
    """Wilcoxon signed-rank between every pair of methods over the items both have,
    Holm-adjusted over all pairs.

    samples: {name: {item: value}}. Returns [{"a", "b", "n", "W", "p", "p_holm",
    "mean_diff"}] with n the number of matched items, W scipy's statistic (the smaller
    rank sum) and mean_diff the mean of a - b.
    """
    names = [n for n in (order or samples) if n in samples]
    rows = []
    for a, b in itertools.combinations(names, 2):
        items = [k for k in samples[a] if k in samples[b]]
        if not items:
            continue
        x = np.array([samples[a][k] for k in items], np.float64)
        y = np.array([samples[b][k] for k in items], np.float64)
        if np.all(x == y):
            w, p = 0.0, 1.0
        else:
            res = stats.wilcoxon(x, y)
            w, p = float(res.statistic), float(res.pvalue)
        rows.append(
            {
                "a": a,
                "b": b,
                "n": len(items),
                "W": w,
                "p": p,
                "mean_diff": float((x - y).mean()),
            }
        )
    adjusted = holm([r["p"] for r in rows]) if rows else []
    for r, q in zip(rows, adjusted, strict=True):
        r["p_holm"] = float(q)
    return [
        {k: r[k] for k in ("a", "b", "n", "W", "p", "p_holm", "mean_diff")}
        for r in rows
    ]


def paired_power(effect: float, sd: float, n: int, alpha: float = 0.05) -> float:
    """Power of the two-sided paired t-test over n pairs whose differences have mean
    `effect` and standard deviation `sd`."""
    df = n - 1
    crit = stats.t.ppf(1 - alpha / 2, df)
    nc = effect * np.sqrt(n) / sd
    # the far tail against the effect: negligible, and scipy's nct can give nan there
    lower = float(np.nan_to_num(stats.nct.cdf(-crit, df, abs(nc)), nan=0.0))
    return float(stats.nct.sf(crit, df, abs(nc))) + lower


def paired_mde(sd: float, n: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """Minimum detectable mean difference of the paired t-test (module doc); nan
    with fewer than 2 pairs, 0 when the differences do not vary."""
    if n < 2 or not np.isfinite(sd):
        return float("nan")
    if sd == 0:
        return 0.0
    df = n - 1
    approx = (stats.t.ppf(1 - alpha / 2, df) + stats.t.ppf(power, df)) * sd / np.sqrt(n)
    hi = 2 * approx  # the power there is well above `power` and its nct finite
    return float(
        optimize.brentq(lambda e: paired_power(e, sd, n, alpha) - power, 0.0, hi)
    )
