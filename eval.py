"""Evaluate a trained run.

    python eval.py --run runs/resource_asymmetry [--episodes 10] [--layouts ...]
    python eval.py --run runs/all                 # a --layout all run: every layout
    python eval.py --run runs/resource_asymmetry --trustees [--episodes 16]
    python eval.py --run runs/resource_asymmetry --inference
    python eval.py --run RUN --inference --heldout-from RUN2  # another population's
    python eval.py --run runs/coins_fast           # a coin run (train.py --env coins)
    python eval.py --run runs/coins_rep            # its --populations P, pooled
    python eval.py --run runs/all --sample --unit episode   # sampled actions,
                                                            # per episode
    python eval.py --run runs/all --belief labels   # stated B, I labels for the belief
    python eval.py --run runs/dr --layout my_kitchen.txt   # a kitchen never trained in
    python eval.py --run runs/dr --partners my_partners.py [--partners-only]
    python eval.py --pool runs/ra4 runs/dr4 --out runs/pooled   # evaluations made apart
    python eval.py --pool SWEEP_RA SWEEP_DR --out runs/pooled  # sweeps of one grid
    python eval.py --run pretrained:divided_room [--out DIR]   # a shipped run, copied
                                                            # to DIR (runs/pretrained/)

With neither --trustees nor --inference, every trained method (trustpomdp,
trustpomdp_continuous, pomdp, fcp, mep) of every layout is played against the
rule-based partners (all seeds, partners and episodes of a method in one vmapped
rollout), and RUN/results.json, RUN/figures/*.png and RUN/report.md are written:
team reward with 95% CIs, Mann-Whitney U tests with Holm correction, per layout and
pooled, and the belief dynamics with switching partners; RUN/episodes.csv holds the
per-episode team rewards behind them. --pool reads those of runs evaluated apart (one
layout each, trained in different sessions or on different machines) and writes the
statistics over all of them into --out, as one evaluation of all would give them.
The statistics are over (layout, seed, partner) cells by default: with greedy learners
(the default; --sample makes them sample) every episode of a cell is the same, so
episodes are not independent samples (--unit episode treats them as such).

--trustees rolls out each trustee (ability applied) with its paired partner and prints,
per trustee, its team return, how often it puts items on a counter and how often the
partner takes one it put there, how often it takes bad lettuce, the entropy of the
action distribution it samples from, and whether it hands over the item kind its
profile is meant to (at least once an episode, more than any other kind), with its
counter put-downs by kind. The tables are also written to RUN/trustee_traits.json and
RUN/trustee_traits.md.

--inference scores the trained ABI inference models (Beta and sigmoid) on held-out
rollouts of the trustees: per dimension accuracy, AUC, Brier score and calibration
error, accuracy by the number of snapshots seen (with the smoothed online belief), and
per trustee; written to RUN/inference_report.json and RUN/inference_report.md. With a
trained trustpomdp it also gives the belief's A, B, I at the episode's end beside each
rule-based partner of C.2, against the partner's stated B and I. --heldout-from RUN2
scores the models on RUN2's trustees instead (RUN/inference_report_from_RUN2.*).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jaxtrust.rl.devices import FAST_COMPILE_FLAGS, use_all_cores

COLUMNS = [
    ("name", "trustee", "{}"),
    ("label_ABI", "A,B,I", "{}"),
    ("team_return", "team return", "{:.1f}"),
    ("trustee_puts_on_counter", "puts on counter", "{:.2f}"),
    ("handovers_to_partner", "taken by partner", "{:.2f}"),
    ("trustee_bad_lettuce", "bad lettuce taken", "{:.2f}"),
    ("trustee_salads", "own salads", "{:.2f}"),
    ("partner_salads", "partner salads", "{:.2f}"),
    ("trustee_entropy", "action entropy", "{:.3f}"),
    ("hands_over", "meant to hand over", "{}"),
    ("its_kind_put", "its kind put", "{:.2f}"),
    ("its_kind_taken", "its kind taken", "{:.2f}"),
    ("shows_its_kind", "shows it", "{}"),
]


def _cell(row, key, fmt) -> str:
    v = row.get(key)
    if v is None:  # a member meant to hand nothing over; rows of older runs
        return "-"
    if key == "label_ABI":
        return ",".join(map(str, v))
    if key == "shows_its_kind":
        return "yes" if v else "**no**"
    return fmt.format(v)


def trait_table(rows) -> str:
    """Markdown table of trustee trait rows, then each member's counter put-downs by
    item kind (per episode; what the partner took of them in brackets)."""
    head = "| " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in COLUMNS) + "|"
    body = [
        "| " + " | ".join(_cell(r, k, fmt) for k, _, fmt in COLUMNS) + " |"
        for r in rows
    ]
    kinds = [k.split("/", 1)[1] for k in rows[0] if k.startswith("puts/")]
    if not kinds:
        return "\n".join([head, sep, *body])
    puts = [
        "| trustee | " + " | ".join(kinds) + " |",
        "|---|" + "---|" * len(kinds),
    ] + [
        f"| {r['name']} | "
        + " | ".join(f"{r['puts/' + k]:.2f} ({r['taken/' + k]:.2f})" for k in kinds)
        + " |"
        for r in rows
    ]
    return "\n".join(
        [head, sep, *body, "", "Put on a counter per episode (taken by the partner):"]
        + ["", *puts]
    )


def _fast_compile(run: Path) -> bool:
    """Whether the run (every layout run under it) asks for fast_compile; read before
    XLA starts, so without the config classes. Unreadable runs are refused later."""
    import json

    paths = (
        [run / "config.json"]
        if (run / "config.json").is_file()
        else sorted(run.glob("*/config.json"))
    )
    try:
        return bool(paths) and all(
            json.loads(p.read_text()).get("fast_compile", False) for p in paths
        )
    except (OSError, ValueError, AttributeError):
        return False


def run_dirs(run: Path, layouts: str | None):
    """[(layout name, run dir)] of a single- or multi-layout run (UsageError if
    none)."""
    from jaxtrust.kitchen.layout import PAPER_LAYOUTS
    from jaxtrust.pipeline.cli import UsageError, load_run

    if (run / "config.json").is_file():
        found = {Path(load_run(run).layout).stem: run}
    elif run.is_dir():
        found = {
            d.name: d for d in sorted(run.iterdir()) if (d / "config.json").is_file()
        }
    else:
        found = {}
    if not found:
        raise UsageError(
            f"{run} holds no run (no config.json in it or its subdirectories)"
        )
    order = sorted(
        found, key=lambda n: (PAPER_LAYOUTS.index(n) if n in PAPER_LAYOUTS else 99, n)
    )
    if layouts:
        want = [x.strip() for x in layouts.split(",") if x.strip()]
        missing = [x for x in want if x not in found]
        if missing:
            raise UsageError(
                f"layout {missing[0]!r} is not in {run} (has {', '.join(order)})"
            )
        order = [x for x in order if x in want]
    return [(name, found[name]) for name in order]


LABELS_TEXT = (
    "Evaluated with `--belief labels`: the belief methods' B and I values are the "
    "partners' stated labels (1 high, 0 low; `partners.belief_labels`) from the "
    "partner's first put-down on, A and the confidences as inferred; the other methods "
    "are as in the main evaluation. The difference to the main results.json is what "
    "the inference model's reading of these partners costs or gains each learner."
)


def summary_figures(results: dict, fig_dir: Path) -> dict:
    """The figures drawn from results.json alone: team reward (Fig. 5, 10) and, where a
    layout has both ABI variants, binary against continuous (Fig. 12)."""
    from jaxtrust.eval import figures

    figs = {
        "team_reward": figures.team_reward_bars(results, fig_dir / "team_reward.png")
    }
    if any(
        "trustpomdp_continuous" in t["methods"] and "trustpomdp" in t["methods"]
        for t in results["layouts"].values()
    ):
        figs["binary_vs_continuous"] = figures.binary_vs_continuous(
            results, fig_dir / "binary_vs_continuous.png"
        )
    return figs


def transfer_plan(plan, spec: str):
    """--layout: the one run of `plan` with its agents in another kitchen (its config's
    layout replaced); UsageError for several runs or a kitchen whose observation or
    action space differs from the one the agents were trained in."""
    import dataclasses

    import jax

    from jaxtrust.kitchen import env as kitchen
    from jaxtrust.kitchen import layout
    from jaxtrust.pipeline.cli import UsageError

    if len(plan) != 1:
        raise UsageError("--layout moves one run's agents: pick one with --layouts")
    path = layout.resolve(spec)
    new = layout.load(path)  # LayoutError for a file that is no kitchen

    def spaces(lay):
        obs, _ = jax.eval_shape(
            kitchen.reset, jax.random.key(0), kitchen.make_params(lay)
        )
        return obs.shape, kitchen.NUM_HL_ACTIONS

    name, d, cfg, methods = plan[0]
    if spaces(new) != spaces(layout.load(cfg.layout)):
        raise UsageError(
            f"--layout {spec}: observation and actions {spaces(new)} differ from "
            f"those of {name}, {spaces(layout.load(cfg.layout))}"
        )
    return [(new.name, d, dataclasses.replace(cfg, layout=str(path)), methods)], name


def evaluate_methods(run: Path, args) -> int:
    """The main evaluation: results.json, figures and report.md in `run`."""
    from jaxtrust.eval import evaluation, figures, report, user_partners
    from jaxtrust.eval import results as results_io
    from jaxtrust.kitchen import env as kitchen
    from jaxtrust.kitchen.layout import LayoutError
    from jaxtrust.pipeline import provenance
    from jaxtrust.pipeline.cli import UsageError, fail, load_run
    from jaxtrust.rl import checkpoint, runner

    try:
        dirs = run_dirs(run, args.layouts)
        plan = [
            (name, d, load_run(d), evaluation.trained_methods(d)) for name, d in dirs
        ]
        if not any(m for *_, m in plan):
            raise UsageError(
                f"{run} has no trained methods (train.py --stages trustpomdp,...)"
            )
        trained_on = None
        if args.layout is not None:  # a transfer: a kitchen the agents never saw
            plan, trained_on = transfer_plan(plan, args.layout)
        names = tuple(evaluation.partners.EVAL_PARTNERS)
        if args.partners is not None:  # checked on each kitchen before compiling
            own = user_partners.load(
                args.partners, kitchen.make_params(plan[0][2].layout)
            )
            for _, _, cfg, _ in plan[1:]:
                for n in own:
                    user_partners.check(
                        n,
                        kitchen.make_params(cfg.layout),
                        f"--partners {args.partners}",
                    )
            names = own if args.partners_only else names + own
        elif args.partners_only:
            raise UsageError("--partners-only needs --partners FILE.py")
    except (UsageError, LayoutError, user_partners.PartnerFileError) as exc:
        return fail(str(exc))
    episodes = args.episodes or 10
    labelled = args.belief == "labels"
    base = run if trained_on is None else run / f"transfer_{plan[0][0]}"
    # the main results stay as they are
    out = base / "belief_labels" if labelled else base
    rows, dynamics, figs, behaviour = [], {}, {}, {}
    fig_dir = out / "figures"
    for name, d, cfg, methods in plan:
        for method in methods:
            try:
                rewards, beh = evaluation.evaluate_method(
                    cfg,
                    d,
                    method,
                    episodes,
                    names=names,
                    greedy=not args.sample,
                    behaviour=True,
                    labelled=labelled,
                )
            except checkpoint.CheckpointMismatch as exc:  # nothing has been written yet
                return fail(f"the {method} model of {d}: {exc}")
            behaviour[name, method] = evaluation.behaviour_summary(beh, names)
            rows += evaluation.records(name, method, rewards, names)
            print(
                f"[eval] {name} {method}: mean team reward {rewards.mean():.1f} over "
                f"{rewards.size} episodes",
                file=sys.stderr,
            )
        curves = runner.learning_curves(d, methods)
        if curves and not labelled and trained_on is None:
            figs[f"training_curves_{name}"] = figures.training_curves(
                curves, fig_dir / f"training_curves_{name}.png", title=name
            )
        if "trustpomdp" in methods and not labelled:
            belief, waiting, ret = evaluation.belief_dynamics(cfg, d)
            step = evaluation.switch_step_of(cfg)
            dynamics[name] = {
                "belief": belief,
                "waiting": waiting,
                "return": ret,
                "switch_step": step,
            }
            figs[f"belief_dynamics_{name}"] = figures.belief_dynamics(
                belief,
                waiting > 0.5,
                fig_dir / f"belief_dynamics_{name}.png",
                switch_step=step,
            )
            figs[f"trust_examples_{name}"] = figures.frame_grid(
                evaluation.trust_episodes(cfg, d),
                fig_dir / f"trust_examples_{name}.png",
            )
    results = results_io.summarise(rows, unit=args.unit)
    for (
        name,
        method,
    ), extra in behaviour.items():  # beside the team reward of each cell
        results["layouts"][name]["methods"][method].update(extra)
    results["meta"]["episodes_per_partner"] = episodes
    results["meta"]["greedy_learner"] = not args.sample
    results["meta"]["partners"] = list(names)
    results["meta"]["belief"] = args.belief
    # the trustor's view of item quality per layout (kitchen.hidden_quality)
    results["meta"]["hidden_quality"] = {
        name: cfg.kitchen.hidden_quality for name, _, cfg, _ in plan
    }
    if trained_on is not None:
        results["meta"]["transfer"] = {
            "trained_on": trained_on,
            "evaluated_on": plan[0][0],
        }
    results[provenance.KEY] = {
        "evaluation": provenance.collect(),
        "runs": {name: provenance.of_run(d) for name, d, *_ in plan},
    }
    results_io.write_results(out, results)
    results_io.write_episodes(out, rows)  # the records behind it, for eval.py --pool
    figs = {**summary_figures(results, fig_dir), **figs}
    extra = {"What the learners do per partner": evaluation.behaviour_text(results)}
    if dynamics:
        extra["Belief dynamics with switching partners"] = evaluation.dynamics_text(
            dynamics
        )
    if labelled:
        extra["Belief from the labels"] = LABELS_TEXT
    path = report.write_report(out, results, figs, extra)
    print(f"results: {out / 'results.json'}; report: {path}")
    return 0


def pool_runs(args) -> int:
    """--pool: one results.json, episodes.csv, team-reward figure and report.md in --out
    over evaluations made apart (results_io.pool_sources), without loading any model."""
    import json

    from jaxtrust.eval import evaluation, report
    from jaxtrust.eval import results as results_io
    from jaxtrust.pipeline import provenance
    from jaxtrust.pipeline.cli import UsageError, fail

    try:
        if args.out is None:
            raise UsageError("--pool needs --out, the directory for the pooled results")
        given = [
            flag
            for flag, on in (
                ("--run", args.run is not None),
                ("--trustees", args.trustees),
                ("--inference", args.inference),
                ("--episodes", args.episodes is not None),
                ("--layouts", args.layouts is not None),
                ("--sample", args.sample),
                ("--belief", args.belief != "inferred"),
                ("--layout", args.layout is not None),
                ("--partners", args.partners is not None),
            )
            if on
        ]
        if given:
            raise UsageError(
                f"--pool pools finished evaluations; {given[0]} is an option "
                "of an evaluation (eval.py --run)"
            )
        out, sources = Path(args.out), [Path(s) for s in args.pool]
        if any(out.resolve() == s.resolve() for s in sources):
            raise UsageError("--pool: --out must be another directory than its sources")
        if (out / "results.json").is_file():
            try:
                made = json.loads((out / "results.json").read_text()).get("meta", {})
            except (OSError, ValueError, AttributeError):
                made = {}
            if "sources" not in made:  # an evaluation of a run, not an earlier pool
                raise UsageError(
                    f"{out} holds an evaluation of its own (results.json); "
                    "pool into another directory"
                )
        from jaxtrust.pipeline import sweep_report

        if any(sweep_report.is_sweep(s) for s in sources):  # evaluated sweeps, pooled
            return sweep_report.pool(sources, out)
        rows, results = results_io.pool_sources(sources, unit=args.unit)
        trained = {s: provenance.versions_of_evaluation(s) for s in sources}
        versions = {
            str(s): ", ".join(sorted(set(v.values()))) for s, v in trained.items()
        }
        mixed = len({v for d in trained.values() for v in d.values()}) > 1
        if mixed and not args.allow_mixed:
            listed = "; ".join(f"{s}: {v}" for s, v in versions.items())
            raise UsageError(
                "--pool: the sources were trained by different code versions "
                f"({listed}); pass --allow-mixed to pool them anyway"
            )
    except (UsageError, ValueError, OSError) as exc:
        return fail(str(exc))
    results[provenance.KEY] = {
        "evaluation": provenance.collect(),
        "sources": {str(s): provenance.of_run(s) for s in sources},
    }
    results_io.write_results(out, results)
    results_io.write_episodes(out, rows)
    figs = summary_figures(results, out / "figures")
    listing = "\n".join(
        f"- `{s['path']}`: {', '.join(s['layouts'])} ({', '.join(s['methods'])}), "
        f"code version {versions.get(s['path'], provenance.UNKNOWN)}"
        for s in results["meta"]["sources"]
    )
    extra = {
        "Sources": "Pooled by `eval.py --pool` from these evaluations (each "
        "directory's episodes.csv):\n\n" + listing,
        "What the learners do per partner": evaluation.behaviour_text(results),
    }
    path = report.write_report(
        out,
        results,
        figs,
        extra,
        title="Evaluation against rule-based partners, pooled",
    )
    print(f"results: {out / 'results.json'}; report: {path}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--run", default=None, help="run directory made by train.py")
    p.add_argument(
        "--pool",
        nargs="+",
        default=None,
        metavar="DIR",
        help="pool finished evaluations (directories with episodes.csv and "
        "results.json, e.g. runs of one layout each) into --out",
    )
    p.add_argument(
        "--out",
        default=None,
        help="where --pool writes (a new directory); with --run pretrained:NAME, "
        "where the shipped run is copied and evaluated (default runs/pretrained/NAME)",
    )
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="--pool sources trained by different code versions (listed in the report)",
    )
    p.add_argument(
        "--trustees", action="store_true", help="trait check of the population"
    )
    p.add_argument(
        "--inference", action="store_true", help="held-out ABI inference report"
    )
    p.add_argument(
        "--heldout-from",
        default=None,
        metavar="RUN2",
        help="with --inference: the held-out episodes from RUN2's trustees (another "
        "population of the same layout, e.g. a sweep's population-1 point)",
    )
    p.add_argument(
        "--reference",
        default=None,
        metavar="FIELD=V,...",
        help="a sweep's reference point for the paired tests (default g0)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per partner (default 10) or per trustee (--trustees)",
    )
    p.add_argument(
        "--layouts",
        default=None,
        help="comma-separated layouts of a multi-layout run (default: all)",
    )
    p.add_argument(
        "--sample",
        action="store_true",
        help="learners sample their actions (default: greedy, which makes every "
        "episode of a seed and partner the same)",
    )
    p.add_argument(
        "--belief",
        default="inferred",
        choices=("inferred", "labels"),
        help="'labels' gives the belief methods the partners' stated B and I "
        "labels in place of the inferred values (an ablation; written to "
        "RUN/belief_labels/, the main results untouched)",
    )
    p.add_argument(
        "--partners",
        default=None,
        metavar="FILE.py[:NAME,...]",
        help="also evaluate the partners FILE.py registers (jaxtrust.kitchen.partners."
        "register), or only those named",
    )
    p.add_argument(
        "--partners-only",
        action="store_true",
        help="with --partners: those partners instead of the C.2 set",
    )
    p.add_argument(
        "--layout",
        default=None,
        metavar="FILE_OR_NAME",
        help="evaluate the run's agents in another kitchen (a transfer; written to "
        "RUN/transfer_NAME/, the main results untouched)",
    )
    p.add_argument(
        "--unit",
        default="cell",
        choices=("cell", "episode"),
        help="statistical unit of the CIs and tests: 'cell' (default), the mean "
        "of each (layout, seed, partner), or 'episode' (right only when "
        "the episodes differ; see jaxtrust.report)",
    )
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    if args.pool is not None:  # no model is loaded: nothing for XLA to set up
        return pool_runs(args)
    shipped = args.run is not None and args.run.startswith("pretrained:")
    if args.run is None or (args.out is not None and not shipped):
        from jaxtrust.pipeline.cli import fail

        return fail(
            "give --run RUN (an evaluation of a run, written into it) or --pool "
            "DIR ... --out OUT"
            + (" (--out is for --pool and --run pretrained:NAME)" if args.run else "")
        )
    if shipped:  # evaluated in a copy outside the package: --out
        from jaxtrust import pretrained
        from jaxtrust.pipeline.cli import UsageError, fail

        name = args.run[len(pretrained.PREFIX) :]
        fast = name != "all" and _fast_compile(pretrained.DIR / name)
        use_all_cores(extra_flags=FAST_COMPILE_FLAGS if fast else ())
        try:
            run = pretrained.resolve(args.run, args.out)
        except UsageError as exc:
            return fail(str(exc))
        print(f"[eval] {args.run} copied to {run}", file=sys.stderr)
    else:
        use_all_cores(
            extra_flags=FAST_COMPILE_FLAGS if _fast_compile(Path(args.run)) else ()
        )
        run = Path(args.run)
    from jaxtrust.pipeline.cli import UsageError, fail, load_run
    from jaxtrust.rl import checkpoint
    from jaxtrust.trust import trustees

    try:
        if args.episodes is not None and args.episodes <= 0:
            raise UsageError("--episodes must be positive")
        if args.heldout_from is not None and not args.inference:
            raise UsageError("--heldout-from is an option of --inference")
        from jaxtrust.pipeline import sweep_report

        if sweep_report.is_sweep(run):  # train.py --grid: every point, docs/SWEEPS.md
            if args.trustees:  # docs/SWEEPS.md, "Trustee traits of a sweep"
                from jaxtrust.pipeline import sweep_traits

                for flag, on in (
                    ("--inference", args.inference),
                    ("--reference", args.reference is not None),
                ):
                    if on:
                        raise UsageError(f"{flag} is not an option with --trustees")
                return sweep_traits.main(run, args.episodes)
            for flag, on in (
                ("--inference", args.inference),
                ("--belief", args.belief != "inferred"),
                ("--layout", args.layout is not None),
                ("--partners", args.partners is not None),
                ("--sample", args.sample),
                ("--layouts", args.layouts is not None),
            ):
                if on:
                    raise UsageError(f"{flag} is not an option of a sweep's evaluation")
            return sweep_report.main(run, args.episodes or 10, args.reference)
        if args.reference is not None:
            raise UsageError("--reference is an option of a sweep's evaluation")
        from jaxtrust.coins.evaluate import is_coin_run
        from jaxtrust.coins.replicates import is_replicate_set

        if is_coin_run(run) or is_replicate_set(run):  # Fig. 20: coins.evaluate
            if (
                args.trustees
                or args.inference
                or args.belief != "inferred"
                or args.layout is not None
                or args.partners is not None
            ):
                raise UsageError(
                    "--trustees, --inference, --belief and --layout are kitchen "
                    "options; a coin run's partner traits and held-out "
                    "inference are in its summary.json"
                )
            from jaxtrust.coins import replicates
            from jaxtrust.coins.evaluate import main as coins_eval

            if is_replicate_set(run):  # train.py --env coins --populations P
                return replicates.main(run, args.episodes)
            return coins_eval(run, args.episodes)
        if not (args.trustees or args.inference):
            return evaluate_methods(run, args)
        for flag, on in (("--layout", args.layout), ("--partners", args.partners)):
            if on is not None:
                raise UsageError(
                    f"{flag} is an option of the evaluation against the rule-based "
                    "partners, not of --trustees or --inference"
                )
        if args.belief != "inferred":
            raise UsageError(
                "--belief is an option of the evaluation against the rule-based "
                "partners, not of --trustees or --inference"
            )
        cfg = load_run(run)
        if not (run / "models" / "trustees").is_dir():
            raise UsageError(
                f"{run} has no trained trustees (run train.py --stages trustees)"
            )
        if args.inference and not (run / "models" / "inference").is_dir():
            raise UsageError(
                f"{run} has no inference model (run train.py --stages inference)"
            )
        population = other = None
        if args.heldout_from is not None:
            other = Path(args.heldout_from)
            other_cfg = load_run(other)
            if not (other / "models" / "trustees").is_dir():
                raise UsageError(f"{other} has no trained trustees")
            if Path(other_cfg.layout).stem != Path(cfg.layout).stem:
                raise UsageError(
                    f"--heldout-from {other}: its layout {other_cfg.layout} is not "
                    f"{cfg.layout}"
                )
            population = (other_cfg, trustees.load_pairs(other_cfg, other))
    except UsageError as exc:
        return fail(str(exc))
    if args.inference:
        import dataclasses

        from jaxtrust.trust import inference

        icfg = cfg.inference
        if args.episodes is not None:
            icfg = dataclasses.replace(icfg, eval_episodes=args.episodes)
        cfg = dataclasses.replace(cfg, inference=icfg)
        name = "inference_report"
        if population is None:
            res, table = inference.report(cfg, run)
            if (run / "models" / "trustpomdp").is_dir():  # the belief in co-play
                from jaxtrust.eval import evaluation

                res["rule_partner_belief"] = evaluation.rule_partner_belief(cfg, run)
                table += "\n\n" + evaluation.rule_partner_belief_text(
                    res["rule_partner_belief"]
                )
        else:  # another population's trustees, a report of its own
            res, table = inference.report(cfg, run, population, str(other))
            name += f"_from_{other.name}"
        print(table)
        checkpoint.write_json(str(run / f"{name}.json"), res)
        (run / f"{name}.md").write_text(table + "\n")
        if not args.trustees:
            return 0
    pairs = trustees.load_pairs(cfg, run)
    rows = trustees.evaluate(cfg, pairs, episodes=args.episodes)
    table = trait_table(rows)
    print(table)
    checkpoint.write_json(
        str(run / "trustee_traits.json"), {"layout": cfg.layout, "rows": rows}
    )
    (run / "trustee_traits.md").write_text(f"Trustee traits, {cfg.layout}\n\n{table}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
