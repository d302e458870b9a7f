"""report.md: the results of an evaluation (results.py's table) as Markdown tables,
readings of the tests, figure captions and links."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from jaxtrust.eval.results import ALPHA, METHODS, validate
from jaxtrust.kitchen.partners import REGISTRY

FIGURE_CAPTIONS = {
    "team_reward": "Team reward per method with 95% CIs, per layout and pooled "
    "(Fig. 5, 10).",
    "belief_dynamics": "Inferred A, B, I against the switching partners; shaded: the "
    "trustor waits for help (Fig. 6, 11).",
    "binary_vs_continuous": "Binary against continuous ABI (Fig. 12).",
    "trust_examples": "Rendered episodes of seed 0's greedy learners with trustworthy "
    "and untrustworthy partners, a frame every 12 steps (A: the trustor, H: "
    "the partner; the caption names A's action): waiting for an "
    "untrustworthy partner is over-trust, fetching one's own beside a "
    "helper under-trust (Fig. 7).",
    "training_curves": "Team reward per episode in each learner's training co-play "
    "(thin: seeds, thick: their mean; trustpomdp and pomdp beside the "
    "trustees, fcp and mep beside their self-play populations), "
    "against the env steps per seed.",
    "coin_team_reward": "Coin game: team reward against each of the eight ABI partner "
    "types, 95% CIs over seeds and episodes (Fig. 20).",
}


def _fmt(x, digits=1) -> str:
    return f"{x:.{digits}f}"


def _fmt_p(p) -> str:
    return "< 0.0001" if p < 1e-4 else f"{p:.4f}"


def _method_table(table) -> str:
    rows = [
        "| method | mean team reward | 95% CI | units | episodes | seeds |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for m, c in table["methods"].items():
        lo, hi = c["ci95"]
        rows.append(
            f"| {m} | {_fmt(c['mean'])} | [{_fmt(lo)}, {_fmt(hi)}] | "
            f"{c.get('n_units', c['n_episodes'])} | {c['n_episodes']} | "
            f"{c['n_seeds']} |"
        )
    return "\n".join(rows)


def _paired_table(table) -> str:
    rows = [
        "| a | b | partners | mean a - b | W | p | p (Holm) |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for t in table["paired_tests"]:
        star = " *" if t["p_holm"] < ALPHA else ""
        rows.append(
            f"| {t['a']} | {t['b']} | {t['n']} | {_fmt(t['mean_diff'])} | "
            f"{_fmt(t['W'])} | {_fmt_p(t['p'])} | {_fmt_p(t['p_holm'])}{star} |"
        )
    return "\n".join(rows)


def _paired_reading(table) -> str:
    sig = [
        f"{t['a']} {'>' if t['mean_diff'] > 0 else '<'} {t['b']} (mean difference "
        f"{_fmt(t['mean_diff'])}, p_holm {_fmt_p(t['p_holm'])})"
        for t in table["paired_tests"]
        if t["p_holm"] < ALPHA
    ]
    n = len(table["paired_tests"])
    return (
        f"Of {n} paired test(s), {len(sig)} {'is' if len(sig) == 1 else 'are'} "
        f"significant at {ALPHA}" + (": " + "; ".join(sig) + "." if sig else ".")
    )


def _test_table(table) -> str:
    rows = ["| a | b | U | p | p (Holm) | r |", "|---|---|---:|---:|---:|---:|"]
    for t in table["tests"]:
        star = " *" if t["p_holm"] < ALPHA else ""
        rows.append(
            f"| {t['a']} | {t['b']} | {_fmt(t['U'])} | {_fmt_p(t['p'])} | "
            f"{_fmt_p(t['p_holm'])}{star} | {t['r']:.3f} |"
        )
    return "\n".join(rows)


def _reading(table) -> str:
    """One paragraph: the highest mean, and which differences survive Holm."""
    ms = table["methods"]
    if not ms:
        return "No method was evaluated on every layout, so nothing is pooled."
    best = max(ms, key=lambda m: ms[m]["mean"])
    lo, hi = ms[best]["ci95"]
    text = [
        f"Highest mean team reward: **{best}** ({_fmt(ms[best]['mean'])}, 95% CI "
        f"[{_fmt(lo)}, {_fmt(hi)}])."
    ]
    if not table["tests"]:
        return text[0]
    sig, ns = [], []
    for t in table["tests"]:
        a, b = t["a"], t["b"]
        hi_, lo_ = (a, b) if ms[a]["mean"] >= ms[b]["mean"] else (b, a)
        if t["p_holm"] < ALPHA:
            sig.append(f"{hi_} > {lo_} (p_holm {_fmt_p(t['p_holm'])}, r {t['r']:.2f})")
        else:
            ns.append(f"{a} vs {b} (p_holm {_fmt_p(t['p_holm'])})")
    n = len(table["tests"])
    text.append(
        f"Of {n} pairwise Mann-Whitney U test(s), Holm-adjusted, "
        f"{len(sig)} {'is' if len(sig) == 1 else 'are'} significant at {ALPHA}"
        + (": " + "; ".join(sig) + "." if sig else ".")
    )
    if ns:
        text.append("Not significant: " + "; ".join(ns) + ".")
    return " ".join(text)


def _partner_table(table, labels=None) -> tuple[str, str]:
    """Per-partner means (rows partners, columns methods) and a one-line reading.
    `labels` = (column title, {partner: text}); default: the kitchen partners'
    trustworthy flag."""
    if labels is None:
        labels = (
            "trustworthy",
            {p: "yes" if r.trustworthy else "no" for p, r in REGISTRY.items()},
        )
    column, label_of = labels
    ms = table["methods"]
    names = list(ms)
    partners = list(dict.fromkeys(p for c in ms.values() for p in c["per_partner"]))
    rows = [
        f"| partner | {column} | " + " | ".join(names) + " |",
        "|---|---|" + "---:|" * len(names),
    ]
    wins = dict.fromkeys(names, 0)
    for p in partners:
        vals = {m: ms[m]["per_partner"].get(p) for m in names}
        got = {m: v for m, v in vals.items() if v is not None}
        if got:
            wins[max(got, key=got.get)] += 1
        label = label_of.get(p, "?")
        rows.append(
            f"| {p} | {label} | "
            + " | ".join("" if v is None else _fmt(v) for v in vals.values())
            + " |"
        )
    reading = (
        "Highest mean per partner: "
        + ", ".join(f"{m} on {k} of {len(partners)}" for m, k in wins.items() if k)
        + "."
    )
    return "\n".join(rows), reading


UNIT_TEXT = {
    "cell": "(layout, seed, partner) cells, each the mean of its episodes",
    "episode": "episodes",
}


def _section(title, table, labels=None, unit_text="episodes") -> list[str]:
    partner_md, partner_reading = _partner_table(table, labels)
    out = [f"## {title}", "", _method_table(table), "", _reading(table), ""]
    if table["tests"]:
        out += [
            f"Pairwise tests (two-sided Mann-Whitney U over {unit_text}; * p_holm < "
            f"{ALPHA}):",
            "",
            _test_table(table),
            "",
        ]
    if table.get("paired_tests"):
        out += [
            "Paired over partners (Wilcoxon signed-rank, two-sided, each method's "
            "mean per layout and partner over its seeds; Holm-adjusted; * p_holm < "
            f"{ALPHA}):",
            "",
            _paired_table(table),
            "",
            _paired_reading(table),
            "",
        ]
    if table["methods"]:
        out += [
            "Mean team reward per partner:",
            "",
            partner_md,
            "",
            partner_reading,
            "",
        ]
    return out


def _caption(name: str) -> str:
    """FIGURE_CAPTIONS by name, or by prefix (``belief_dynamics_divided_room``)."""
    if name in FIGURE_CAPTIONS:
        return FIGURE_CAPTIONS[name]
    for key, text in FIGURE_CAPTIONS.items():
        if name.startswith(key + "_"):
            return f"{text} {name[len(key) + 1 :].replace('_', ' ')}."
    return name


def _rel(path, base: Path) -> str:
    path = Path(path)
    try:
        return path.resolve().relative_to(base.resolve()).as_posix()
    except ValueError:
        return path.as_posix()


def write_report(
    run_dir,
    results,
    figures=None,
    extra_sections=None,
    methods=METHODS,
    title="Evaluation against rule-based partners",
    partner_labels=None,
) -> Path:
    """Write RUN/report.md: pooled and per-layout tables, each with a short reading,
    then the figures ({name: png path}) and extra sections ({title: markdown} or
    [(title, markdown)]); return its path. `title` heads the page; `partner_labels`
    = (column title, {partner: text}) labels the per-partner rows (default: the
    kitchen partners' trustworthy flag)."""
    validate(results, methods)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    lays = results["layouts"]
    pooled = results["pooled"]
    n_methods = len({m for t in lays.values() for m in t["methods"]})
    ci = {"t": "t-intervals", "bootstrap": "BCa bootstrap intervals"}.get(
        results.get("meta", {}).get("ci", "t"), "intervals"
    )
    meta = results.get("meta", {})
    unit_text = UNIT_TEXT.get(meta.get("unit", "episode"), "episodes")
    same = meta.get("cells_with_identical_episodes")
    lines = [
        f"# {title}",
        "",
        f"{len(lays)} layout(s), {n_methods} method(s). Team reward per episode; "
        f"the means, 95% CIs ({ci}) and tests are over {unit_text} (all seeds and "
        "partners); tests are two-sided Mann-Whitney U with Holm correction within "
        "each table, effect size r = |Z| / sqrt(N)."
        + (
            ""
            if same is None
            else f" Share of cells whose episodes all had the "
            f"same team reward: {same:.0%}."
        ),
        "",
    ]
    hidden = [k for k, v in meta.get("hidden_quality", {}).items() if v]
    if hidden:
        lines += [
            "Hidden quality (kitchen.hidden_quality: the trustor reads no bad "
            f"attribute of an item it does not hold) in {', '.join(hidden)}.",
            "",
        ]
    pooled_over = pooled.get("layouts", list(lays))
    lines += _section(
        f"Pooled over layouts ({', '.join(pooled_over)})",
        pooled,
        partner_labels,
        unit_text,
    )
    for lay, table in lays.items():
        lines += _section(f"Layout: {lay}", table, partner_labels, unit_text)
    if figures:
        lines += ["## Figures", ""]
        for name, path in figures.items():
            lines += [f"![{name}]({_rel(path, run_dir)})", "", _caption(name), ""]
    extra = (
        extra_sections.items()
        if isinstance(extra_sections, Mapping)
        else (extra_sections or [])
    )
    for title, body in extra:
        lines += [f"## {title}", "", str(body).strip(), ""]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines))
    return path
