"""python -m jaxtrust.play --run RUN|pretrained:NAME [--db study/study.sqlite] ...

Serves the human study (docs/STUDY.md): each participant plays the four methods of the
run (one task each, in a Latin-square order) in the partner seat. A missing run or
method, a layout that cannot be loaded, or a database that is not a study database
(or one made with other rounds per task) is one message on stderr and exit code 2,
before anything is compiled.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jaxtrust.pipeline.cli import UsageError, fail


def parse(argv):
    p = argparse.ArgumentParser(
        prog="python -m jaxtrust.play", description=__doc__.splitlines()[0]
    )
    p.add_argument("--run", required=True, help="a run directory or pretrained:NAME")
    p.add_argument("--db", type=Path, default=Path("study/study.sqlite"))
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--allow-remote", action="store_true", help="allow another --host")
    p.add_argument("--mode", choices=("study", "demo"), default="study")
    p.add_argument("--max-players", type=int, default=8)
    p.add_argument("--idle-timeout", type=float, default=300.0, help="seconds")
    p.add_argument("--rounds-per-task", type=int, default=2)
    p.add_argument(
        "--step-mode",
        choices=("key", "tick"),
        default="key",
        help="key: a step per key press; tick: a step every --tick-ms, no key waits",
    )
    p.add_argument("--tick-ms", type=int, default=250)
    p.add_argument(
        "--min-key-ms", type=float, default=50.0, help="keys sooner are dropped"
    )
    p.add_argument("--compile-cache", type=Path, help="JAX's persistent cache folder")
    return p.parse_args(argv)


def plan(args):
    """(settings without digest, {layout: (cfg, run dir)}, layouts): every check that
    needs no compilation, and the study database made if there is none; UsageError
    or StudyError on bad input."""
    from jaxtrust import pretrained
    from jaxtrust.eval.evaluation import trained_methods
    from jaxtrust.kitchen.layout import PAPER_LAYOUTS, load
    from jaxtrust.pipeline.cli import load_run
    from jaxtrust.play.visit import Settings
    from jaxtrust.study.design import METHODS
    from jaxtrust.study.schema import SCHEMA_VERSION, StudyDB, StudyError

    if args.host != "127.0.0.1" and not args.allow_remote:
        raise UsageError(f"--host {args.host} serves other machines: --allow-remote")
    counts = (args.max_players, args.rounds_per_task, args.idle_timeout, args.tick_ms)
    if min(counts) <= 0:
        raise UsageError(
            "--max-players, --rounds-per-task, --idle-timeout and --tick-ms are > 0"
        )
    if args.db.exists():  # a database given is checked first, opened again below
        with StudyDB.open(args.db) as db:  # one of an earlier version is migrated
            have, had = db.settings()["rounds_per_task"], db.migrated_from
        if had is not None:
            print(
                f"[play] {args.db} migrated from study schema version {had} to "
                f"{SCHEMA_VERSION}",
                file=sys.stderr,
            )
        if have != args.rounds_per_task:
            raise StudyError(
                f"{args.db} is a study of {have} rounds per task, not "
                f"{args.rounds_per_task}"
            )
    run = Path(args.run)
    if args.run.startswith(pretrained.PREFIX):
        run = pretrained.resolve(args.run, None)
    dirs = [run] if (run / "config.json").is_file() else sorted(run.glob("*/"))
    dirs = [d for d in dirs if (d / "config.json").is_file()]
    if not dirs:
        raise UsageError(f"{run} holds no run (no config.json in it or below)")
    runs, layouts = {}, {}
    for d in dirs:
        cfg = load_run(d)
        missing = [m for m in METHODS if m not in trained_methods(d)]
        if missing:
            raise UsageError(f"{d} has no trained {', '.join(missing)}")
        lay = load(cfg.layout)
        runs[lay.name], layouts[lay.name] = (cfg, d), lay
    if not args.db.exists():
        args.db.parent.mkdir(parents=True, exist_ok=True)
        StudyDB.create(args.db, args.rounds_per_task).close()
    settings = Settings(
        mode=args.mode,
        max_players=args.max_players,
        idle_timeout=args.idle_timeout,
        rounds_per_task=args.rounds_per_task,
        step_mode=args.step_mode,
        tick_ms=args.tick_ms,
        min_key_ms=args.min_key_ms,
        # in the order of design.PAPER_LAYOUTS (docs/STUDY.md's balance), others after
        layouts=tuple(sorted(runs, key=(PAPER_LAYOUTS + tuple(sorted(runs))).index)),
        allowed_hosts=("127.0.0.1", "localhost", args.host),
    )
    return settings, runs, layouts


def build(settings, runs: dict, layouts: dict, db_path: Path, methods=None):
    """The app with every pool compiled: the four methods (or those of `methods`,
    as ``python -m jaxtrust.bench play`` compiles what its players reach) and the
    still teammate per layout; the run digest joins each method's learner digest."""
    import dataclasses
    import hashlib

    from jaxtrust.play.engine import STILL, Pool
    from jaxtrust.play.server import create_app
    from jaxtrust.rl.runner import digest
    from jaxtrust.study.design import METHODS

    pools, parts = {}, []
    for name, (cfg, d) in runs.items():
        for method in (*(METHODS if methods is None else methods), STILL):
            pool = Pool(cfg, d, method, settings.max_players)
            pools[name, method] = pool
            parts.append(f"{name}/{method}:{digest(pool.agent)}")
    run_digest = hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]
    settings = dataclasses.replace(settings, run_digest=run_digest)
    return create_app(settings, pools, layouts, db_path)


# what the server imports beyond the core install: the [play] extra
SERVER_MODULES = ("starlette", "fastapi", "uvicorn", "pydantic")


def missing_modules() -> list[str]:
    """The server's modules that are not installed."""
    import importlib.util

    return [m for m in SERVER_MODULES if importlib.util.find_spec(m) is None]


def main(argv=None) -> int:
    args = parse(argv)
    if missing := missing_modules():
        return fail(
            f"the play server needs {', '.join(missing)}: "
            'pip install -e ".[play]" (or pip install "jaxtrust[play]")'
        )
    from jaxtrust.kitchen.layout import LayoutError
    from jaxtrust.study.schema import StudyError

    try:
        settings, runs, layouts = plan(args)
    except (UsageError, LayoutError, StudyError) as exc:
        return fail(str(exc))
    if args.host != "127.0.0.1":
        print(
            f"warning: serving on {args.host}: other machines can reach the study",
            file=sys.stderr,
        )
    if args.compile_cache is not None:  # later starts read the compiled pools from it
        import jax

        jax.config.update("jax_compilation_cache_dir", str(args.compile_cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    app = build(settings, runs, layouts, args.db)
    import uvicorn

    print(f"[play] http://{args.host}:{args.port}/ ({args.mode})", file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, ws_max_size=4096)
    return 0


if __name__ == "__main__":
    sys.exit(main())
