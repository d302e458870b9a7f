"""The results.json schema: the methods, the keys every cell and test carries, and
``validate``, which checks that a results dict has them (extra keys pass, so the schema
can grow). Host-only."""

from __future__ import annotations

import math
from collections.abc import Mapping
from numbers import Real

import numpy as np

METHODS = ("trustpomdp", "trustpomdp_continuous", "pomdp", "fcp", "mep")
CELL_KEYS = ("mean", "ci95", "n_episodes", "n_seeds", "per_partner")
TEST_KEYS = ("a", "b", "U", "p", "p_holm", "r")


def _num(x) -> bool:
    return isinstance(x, Real) and not isinstance(x, bool) and math.isfinite(x)


def _int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def _check_cell(where, c, errs):
    if not isinstance(c, Mapping):
        return errs.append(f"{where}: expected a dict, got {type(c).__name__}")
    missing = [k for k in CELL_KEYS if k not in c]
    if missing:
        return errs.append(f"{where}: missing key(s) {', '.join(missing)}")
    if not _num(c["mean"]):
        errs.append(f"{where}['mean']: expected a finite number, got {c['mean']!r}")
    ci = c["ci95"]
    if not (isinstance(ci, (list, tuple)) and len(ci) == 2 and all(map(_num, ci))):
        errs.append(f"{where}['ci95']: expected [lo, hi] of finite numbers, got {ci!r}")
    elif _num(c["mean"]) and not ci[0] - 1e-9 <= c["mean"] <= ci[1] + 1e-9:
        errs.append(f"{where}['ci95']: {ci!r} does not contain the mean {c['mean']!r}")
    n, s = c["n_episodes"], c["n_seeds"]
    if not (_int(n) and n >= 1):
        errs.append(f"{where}['n_episodes']: expected an int >= 1, got {n!r}")
    if not (_int(s) and s >= 1 and (not _int(n) or s <= n)):
        errs.append(
            f"{where}['n_seeds']: expected an int in [1, n_episodes], got {s!r}"
        )
    pp = c["per_partner"]
    if not (isinstance(pp, Mapping) and pp):
        errs.append(f"{where}['per_partner']: expected a non-empty dict, got {pp!r}")
    else:
        bad = [k for k, v in pp.items() if not (isinstance(k, str) and _num(v))]
        if bad:
            errs.append(
                f"{where}['per_partner']: non-numeric or non-string entries {bad!r}"
            )


def _check_test(where, t, names, errs):
    if not isinstance(t, Mapping):
        return errs.append(f"{where}: expected a dict, got {type(t).__name__}")
    missing = [k for k in TEST_KEYS if k not in t]
    if missing:
        return errs.append(f"{where}: missing key(s) {', '.join(missing)}")
    if t["a"] not in names or t["b"] not in names or t["a"] == t["b"]:
        errs.append(
            f"{where}: a={t['a']!r}, b={t['b']!r} must be two of the table's "
            f"methods {sorted(names)}"
        )
    if not (_num(t["U"]) and t["U"] >= 0):
        errs.append(f"{where}['U']: expected a number >= 0, got {t['U']!r}")
    for k in ("p", "p_holm", "r"):
        if not (_num(t[k]) and 0 <= t[k] <= 1):
            errs.append(f"{where}[{k!r}]: expected a number in [0, 1], got {t[k]!r}")
    if _num(t["p"]) and _num(t["p_holm"]) and t["p_holm"] < t["p"] - 1e-12:
        errs.append(f"{where}: p_holm {t['p_holm']!r} is below p {t['p']!r}")


def _check_table(where, table, methods, errs, need_methods=True):
    if not isinstance(table, Mapping):
        return errs.append(f"{where}: expected a dict, got {type(table).__name__}")
    ms, tests = table.get("methods"), table.get("tests")
    if not isinstance(ms, Mapping) or (need_methods and not ms):
        return errs.append(f"{where}['methods']: expected a non-empty dict of methods")
    for m, c in ms.items():
        if m not in methods:
            errs.append(
                f"{where}['methods']: unknown method {m!r} (known: "
                f"{', '.join(methods)})"
            )
        _check_cell(f"{where}['methods'][{m!r}]", c, errs)
    if not isinstance(tests, list):
        return errs.append(f"{where}['tests']: expected a list")
    for i, t in enumerate(tests):
        _check_test(f"{where}['tests'][{i}]", t, set(ms), errs)
    pairs = [
        frozenset((t.get("a"), t.get("b"))) for t in tests if isinstance(t, Mapping)
    ]
    want = {frozenset((a, b)) for a in ms for b in ms if a != b}
    if set(pairs) != want or len(pairs) != len(want):
        errs.append(
            f"{where}['tests']: expected each of the {len(want)} method "
            f"pairs once, got {len(pairs)} test(s)"
        )


def validate(results, methods=METHODS) -> None:
    """Check results against the schema; raise one ValueError listing every problem."""
    errs: list[str] = []
    if not isinstance(results, Mapping):
        raise ValueError(f"results: expected a dict, got {type(results).__name__}")
    for k in ("layouts", "pooled"):
        if k not in results:
            errs.append(f"results: missing key {k!r}")
    lays = results.get("layouts")
    if "layouts" in results and not (isinstance(lays, Mapping) and lays):
        errs.append("results['layouts']: expected a non-empty dict of layouts")
    elif isinstance(lays, Mapping):
        for lay, table in lays.items():
            _check_table(f"results['layouts'][{lay!r}]", table, methods, errs)
    if "pooled" in results:
        _check_table(
            "results['pooled']", results["pooled"], methods, errs, need_methods=False
        )
    if errs:
        raise ValueError("invalid results:\n  " + "\n  ".join(errs))
