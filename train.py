"""Train the jaxtrust pipeline: trustees, inference, trustpomdp, trustpomdp_continuous,
pomdp, fcp and mep, in that order, each stage checkpointed and resumable.

    python train.py                             # the whole pipeline, one layout, fast
    python train.py --layout all --preset fast --seeds 4 --out runs/all
    python train.py --layout divided_room --preset tiny --out runs/dr_tiny
    python train.py --stages trustees,inference --out runs/ra
    python train.py --out runs/ra --resume      # continue from the last checkpoint
    python train.py --layout all --seeds 4 --out runs/all --resume  # also starts the
                                                # layouts not begun yet
    python train.py --set trustee.ppo.lr=1e-4 --set trustee.delta_low_i=40
    python train.py --from runs/ra --out runs/ra_noise --set trustor.gate_noise=0.4
                                                # a branch: trains what the change
                                                # reaches, copies the other stages
    python train.py --demo                      # a scripted episode, printed and as GIF
    python train.py --env coins --preset fast --out runs/coins_fast  # the coin game (D)

With --layout all, every paper layout gets its own run directory OUT/LAYOUT. The seeds
of every method train side by side in one vmapped program (--seeds N); the trustee
population and the inference model are shared by them. --from RUN starts a new run
(--out) with RUN's config and the --set changes: the finished stages of RUN that read
none of the changed fields (and need no stage trained again) are copied, the others
train (or, with --stages, exactly those named), and OUT/branch.json records which;
the same command with --resume continues the branch.
Bad input (layout, preset, stage, --set field or value, run directory) stops with one
message and exit code 2 before anything is compiled.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jaxtrust.rl.devices import start_devices, start_mesh, use_mesh

PAPER_LAYOUTS = (
    "resource_asymmetry",
    "resource_asymmetry_easy",
    "divided_room",
    "divided_room_easy",
)


def parse_args(argv):
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--env",
        default="kitchen",
        choices=("kitchen", "coins"),
        help="kitchen (default) or coins: the coin game of appendix D "
        "(jaxtrust.coins.pipeline; stages coin_partners, inference, "
        "trustpomdp, pomdp)",
    )
    p.add_argument(
        "--layout",
        default=None,
        help="paper layout name, path to a layout file, or 'all' (default "
        "resource_asymmetry; with --env coins the preset's coin layout)",
    )
    p.add_argument("--preset", default=None, help="tiny, fast (default) or paper")
    p.add_argument(
        "--stages",
        default=None,
        help="comma-separated stages, or 'all' "
        "(default; with --from: the stages the changes reach)",
    )
    p.add_argument("--out", default=None, help="run directory (default runs/LAYOUT)")
    p.add_argument("--seed", type=int, default=None, help="(default 0)")
    p.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="seeds per method, trained side by side (default: the preset's)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a config field, e.g. trustee.ppo.lr=1e-4 (repeatable)",
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--force", action="store_true", help="replace an existing run in --out"
    )
    p.add_argument(
        "--no-eval",
        action="store_true",
        help="do not run the evaluation after the last stage",
    )
    p.add_argument("--demo", action="store_true", help="play a scripted demo episode")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="FIELD=V1,V2",
        help="a sweep: train every combination of the values (repeatable; the "
        "grid is the product) with one compiled program per stage, each point a "
        "run directory OUT/points/gK (jaxtrust.pipeline.sweep)",
    )
    p.add_argument(
        "--ablation",
        default=None,
        metavar="NAME",
        help="a named sweep: gates, abi or baselines (docs/SWEEPS.md), with its "
        "stages unless --stages names others",
    )
    p.add_argument(
        "--populations",
        type=int,
        default=None,
        metavar="P",
        help="a sweep over P replicate trustee populations (each with its inference "
        "model and learners; --grid population=0,...,P-1)",
    )
    p.add_argument(
        "--max-batch",
        type=int,
        default=None,
        metavar="K",
        help="with --grid: train at most K settings of a stage at once",
    )
    p.add_argument(
        "--mesh",
        default=None,
        metavar="replicate=R,env=E",
        help="the learner stages' device mesh: R devices over the rows (grid "
        "points x populations x seeds), E over each row's envs (default: the "
        "visible devices that divide the rows; docs/SCALING.md)",
    )
    hosts = p.add_argument_group(
        "a run over several processes (hosts), docs/SCALING.md: start the same "
        "command on each, with its --process-id"
    )
    hosts.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="process 0's address, which every process joins",
    )
    hosts.add_argument("--num-processes", type=int, default=None, metavar="N")
    hosts.add_argument("--process-id", type=int, default=None, metavar="I")
    hosts.add_argument(
        "--init-timeout",
        type=int,
        default=60,
        metavar="S",
        help="seconds to wait for every process to join (default 60)",
    )
    p.add_argument(
        "--from",
        dest="from_run",
        default=None,
        metavar="RUN",
        help="start --out as a branch of the run RUN: its config with the "
        "--set changes, its stages that the changes do not reach copied",
    )
    args = p.parse_args(argv)
    args.given = {
        k
        for k in ("layout", "preset", "stages", "seed")
        if getattr(args, k) is not None
    }
    args.preset = args.preset or "fast"
    args.stages = args.stages or "all"
    args.seed = 0 if args.seed is None else args.seed
    return args


def join_processes(args) -> None:
    """Join the run's processes (devices.start_processes; UsageError, one line, where
    the coordinator cannot be reached in --init-timeout seconds)."""
    from jaxtrust.pipeline.cli import UsageError
    from jaxtrust.rl.devices import start_processes

    try:
        start_processes(
            args.coordinator, args.num_processes, args.process_id, args.init_timeout
        )
    except Exception as exc:  # jax's own error: unreachable, timed out
        first = str(exc).strip().splitlines()[0][:200] if str(exc) else ""
        raise UsageError(
            f"--coordinator {args.coordinator}: process {args.process_id} could not "
            f"join the {args.num_processes} processes within {args.init_timeout}s "
            f"({type(exc).__name__}: {first})"
        ) from None


def check_processes(args) -> bool:
    """Whether the run spans several processes (UsageError for --coordinator,
    --num-processes and --process-id not given together or out of range)."""
    from jaxtrust.pipeline.cli import UsageError

    given = [args.coordinator, args.num_processes, args.process_id]
    if all(x is None for x in given):
        return False
    if any(x is None for x in given):
        raise UsageError("--coordinator, --num-processes and --process-id go together")
    host, colon, port = args.coordinator.rpartition(":")
    if not colon or not host or not port.isdigit():
        raise UsageError(f"--coordinator {args.coordinator!r}: give HOST:PORT")
    if args.num_processes < 1:
        raise UsageError("--num-processes must be at least 1")
    if not 0 <= args.process_id < args.num_processes:
        raise UsageError(
            f"--process-id {args.process_id} is not in 0..{args.num_processes - 1}"
        )
    if args.init_timeout < 1:
        raise UsageError("--init-timeout must be at least 1")
    return True


def plan(args):
    """Resolve and check everything (UsageError/ConfigError/LayoutError) before
    compiling: a list of (run dir, config, stages)."""
    from jaxtrust.kitchen.layout import load
    from jaxtrust.pipeline import config
    from jaxtrust.pipeline.cli import check_needs, select_stages
    from jaxtrust.pipeline.stages import KITCHEN

    layouts = (
        PAPER_LAYOUTS
        if args.layout == "all"
        else (args.layout or "resource_asymmetry",)
    )
    stages = select_stages(args.stages, KITCHEN.names)
    runs = []
    for name in layouts:
        lay = load(name)
        cfg = config.preset(args.preset, lay.name)
        cfg = config.replace(cfg, layout=name, seed=args.seed)
        if args.seeds is not None:
            cfg = config.replace(cfg, seeds=args.seeds)
        cfg = config.apply_overrides(cfg, args.set)
        if args.layout == "all":
            out = Path(args.out or "runs/all") / lay.name
        else:
            out = Path(args.out or f"runs/{lay.name}")
        check_needs(out, stages, KITCHEN.needs)
        runs.append((out, cfg, stages))
    return runs


def from_config(args, src: Path):
    """(src's config, the new run's: src's with --seed, --seeds and --set) of a run
    started --from src (UsageError for another --layout or --preset)."""
    from jaxtrust.pipeline import config
    from jaxtrust.pipeline.cli import UsageError, load_run

    src_cfg = load_run(src)
    for name in ("layout", "preset"):
        if name in args.given and getattr(args, name) != getattr(src_cfg, name):
            raise UsageError(
                f"--from takes the {name} of {src} ({getattr(src_cfg, name)}); "
                f"drop --{name} or start a new run"
            )
    cfg = src_cfg
    if "seed" in args.given:
        cfg = config.replace(cfg, seed=args.seed)
    if args.seeds is not None:
        cfg = config.replace(cfg, seeds=args.seeds)
    return src_cfg, config.apply_overrides(cfg, args.set)


def plan_branch(args):
    """--from: ([(out, config, stages to train)], the branch record of cli.plan_branch,
    or None with --resume: then the branch in --out goes on with the stages it
    trains)."""
    import json

    from jaxtrust.pipeline.cli import (
        UsageError,
        select_stages,
    )
    from jaxtrust.pipeline.cli import plan_branch as branch_of
    from jaxtrust.pipeline.stages import KITCHEN

    src = Path(args.from_run)
    if args.out is None:
        raise UsageError("--from needs --out, the new run's directory")
    out = Path(args.out)
    if out.resolve() == src.resolve():
        raise UsageError(
            "--from: --out must be another directory than the run it copies"
        )
    src_cfg, cfg = from_config(args, src)
    stages = (
        select_stages(args.stages, KITCHEN.names) if "stages" in args.given else None
    )
    if args.resume:  # the config is checked against out's by prepare_run_dir
        path = out / "branch.json"
        if not path.is_file():
            raise UsageError(
                f"--from with --resume: {out} is not a branch (no branch.json)"
            )
        made = json.loads(path.read_text())
        if Path(made["from"]).resolve() != src.resolve():
            raise UsageError(
                f"--from with --resume: {out} is a branch of {made['from']}"
            )
        return [(out, cfg, stages or tuple(made["train"]))], None
    branch = branch_of(src, src_cfg, cfg, stages)
    return [(out, cfg, tuple(branch["train"]))], branch


def prepare_runs(runs, resume: bool, force: bool, start_missing: bool = False) -> None:
    """prepare_run_dir for every run; with start_missing (--layout all), --resume starts
    the layouts whose run directory does not exist yet, so that a four-layout run
    resumes where it stopped, also before its later layouts began."""
    from jaxtrust.pipeline.cli import prepare_run_dir

    for out, cfg, _ in runs:
        new = resume and start_missing and not (out.exists() and any(out.iterdir()))
        prepare_run_dir(out, cfg, resume and not new, force)


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.seeds is not None and args.seeds < 1:  # every path: kitchen, --from, coins
        from jaxtrust.pipeline.cli import fail

        return fail("--seeds must be at least 1")
    if args.env == "coins":
        from jaxtrust.coins.pipeline import main as coins_main
        from jaxtrust.pipeline.cli import fail

        if args.from_run:
            return fail("--from is for the kitchen pipeline (not --env coins)")
        if any(
            x is not None
            for x in (args.coordinator, args.num_processes, args.process_id)
        ):
            return fail(
                "--coordinator, --num-processes and --process-id are for the kitchen "
                "pipeline (not --env coins)"
            )
        return coins_main(args)
    from jaxtrust.kitchen.layout import LayoutError
    from jaxtrust.pipeline import config
    from jaxtrust.pipeline.cli import UsageError, fail, run_stages
    from jaxtrust.pipeline.sweep import HYPER_STAGES, learner_ppo
    from jaxtrust.rl.devices import MeshError

    sweeping = args.grid or args.ablation or args.populations is not None
    try:
        hosts = check_processes(args)
    except UsageError as exc:
        return fail(str(exc))
    if sweeping or args.max_batch is not None:
        return sweep_main(args)
    try:
        # touches no XLA backend, so the config can choose its flags
        spec = start_mesh(args.mesh)
        runs, branch = plan_branch(args) if args.from_run else (plan(args), None)
        start_devices(spec, runs[0][1].fast_compile)
        if hosts:
            join_processes(args)
        use_mesh(
            spec,
            [
                (cfg.seeds, learner_ppo(cfg, s).num_envs, s)
                for _, cfg, stages in runs
                for s in stages
                if s in HYPER_STAGES
            ],
        )
        if args.demo:
            import json

            from jaxtrust.kitchen.demo import run_demo

            out, cfg, _ = runs[0]
            print(json.dumps(run_demo(cfg.layout, out / "demo"), indent=2))
            return 0
        prepare_runs(runs, args.resume, args.force, start_missing=args.layout == "all")
        if branch is not None:
            from jaxtrust.pipeline.cli import copy_stages

            copy_stages(Path(args.from_run), runs[0][0], branch)
            left = "; ".join(
                f"{s} ({', '.join(w)})" for s, w in branch["left_out"].items()
            )
            print(
                f"{runs[0][0]}: a branch of {args.from_run}: copied "
                f"{', '.join(branch['copy']) or 'nothing'}; training "
                f"{', '.join(branch['train'])}"
                + (f"; left out, add to --stages to train: {left}" if left else ""),
                file=sys.stderr,
            )
    except (LayoutError, config.ConfigError, UsageError, MeshError) as exc:
        return fail(str(exc))

    from jaxtrust.pipeline.stages import KITCHEN
    from jaxtrust.rl.runner import StageError, train_stage

    log = lambda m: print(m, file=sys.stderr)  # noqa: E731
    header = lambda out, cfg, stages: (  # noqa: E731
        f"run {out}: layout {cfg.layout}, preset {cfg.preset}, seed {cfg.seed}, "
        f"{cfg.seeds} seed(s) per method, stages {', '.join(stages)}"
    )
    try:
        run_stages(
            runs,
            lambda stage, cfg, out, resume, log: train_stage(
                KITCHEN[stage], cfg, out, resume, log
            ),
            args.resume,
            log,
            header,
        )
    except StageError as exc:
        return fail(str(exc), code=1)
    target = Path(args.out or "runs/all") if args.layout == "all" else runs[0][0]
    trained = [s for s in runs[0][2] if s in KITCHEN.methods]
    if hosts and trained and not args.no_eval:
        if args.process_id == 0:
            print(f"evaluate with: python eval.py --run {target}", file=sys.stderr)
    elif trained and not args.no_eval:
        import eval as evaluate

        code = evaluate.main(["--run", str(target)])
        if code:
            return code
        print(f"report: {target}/report.md")
    else:
        print(f"results in {target}; evaluate with: python eval.py --run {target}")
    return 0


def sweep_main(args) -> int:
    """train.py --grid: the sweep's points trained stage by stage (pipeline.sweep);
    with --from RUN, RUN's config is the base and the stages the grid does not reach
    are copied from it."""
    from jaxtrust.kitchen.layout import LayoutError
    from jaxtrust.pipeline import config
    from jaxtrust.pipeline import sweep as sweeps
    from jaxtrust.pipeline.cli import (
        UsageError,
        fail,
        select_stages,
    )
    from jaxtrust.rl.devices import MeshError
    from jaxtrust.rl.runner import StageError

    src = src_cfg = None
    try:
        spec = start_mesh(args.mesh)
        if args.ablation is not None:
            if args.ablation not in sweeps.ABLATIONS:
                raise UsageError(
                    f"--ablation {args.ablation}: one of {', '.join(sweeps.ABLATIONS)}"
                )
            ablation = sweeps.ABLATIONS[args.ablation]
            args.grid = [*ablation.grid, *args.grid]
            if "stages" not in args.given:
                args.stages = ",".join(ablation.stages)
                args.given = args.given | {"stages"}
        if args.populations is not None:
            if args.populations < 1:
                raise UsageError("--populations must be at least 1")
            if any(g.partition("=")[0].strip() == "population" for g in args.grid):
                raise UsageError(
                    "give --populations or --grid population=..., not both"
                )
            pops = ",".join(str(k) for k in range(args.populations))
            args.grid = [f"population={pops}", *args.grid]
        if not args.grid:
            raise UsageError("--max-batch is an option of --grid")
        if args.max_batch is not None and args.max_batch < 1:
            raise UsageError("--max-batch must be at least 1")
        for flag, on in (("--demo", args.demo), ("--layout all", args.layout == "all")):
            if on:
                raise UsageError(f"{flag} cannot be combined with --grid")
        if args.from_run:
            src = Path(args.from_run)
            src_cfg, base = from_config(args, src)
        else:
            ((_, base, _),) = plan(args)
        grid = sweeps.parse_grid(args.grid, base)
        pts = sweeps.points(base, grid)
        if "stages" in args.given or src is None:
            stages = select_stages(args.stages, sweeps.KITCHEN.names)
        else:  # --from: the stages the grid reaches
            stages = tuple(
                s
                for s in sweeps.KITCHEN.names
                if len(sweeps.settings(s, pts, grid.fields)) > 1
            )
        sweeps.needed(stages, src, src_cfg, base)
        if not stages:
            raise UsageError("--grid: no stage reads the swept fields")
        out = Path(args.out or f"runs/{Path(base.layout).stem}_sweep")
        if src is not None and out.resolve() == src.resolve():
            raise UsageError("--from: --out must be another directory than the run")
        start_devices(spec, base.fast_compile)
        if check_processes(args):
            join_processes(args)
        use_mesh(
            spec,
            [
                (rows, sweeps.learner_ppo(base, s).num_envs, s)
                for s, rows in sweeps.learner_rows(
                    stages, pts, grid, args.max_batch
                ).items()
            ],
        )
        sweeps.prepare(out, base, grid, pts, stages, args.resume, args.force)
    except (LayoutError, config.ConfigError, UsageError, MeshError) as exc:
        return fail(str(exc))
    log = lambda m: print(m, file=sys.stderr)  # noqa: E731
    log(
        f"sweep {out}: {len(pts)} points over {', '.join(grid.fields)}, layout "
        f"{base.layout}, preset {base.preset}, {base.seeds} seed(s), stages "
        f"{', '.join(stages)}" + (f", the others from {src}" if src else "")
    )
    try:
        sweeps.run(
            out, base, grid, stages, args.resume, log, args.max_batch, src, src_cfg
        )
    except StageError as exc:
        return fail(str(exc), code=1)
    except UsageError as exc:
        return fail(str(exc))
    print(
        f"sweep in {out} ({out}/sweep.csv); evaluate a point with: python eval.py "
        f"--run {out}/points/g0"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
