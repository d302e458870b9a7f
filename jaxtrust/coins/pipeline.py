r"""The coin game's pipeline behind ``python train.py --env coins``: stages
coin_partners, inference, trustpomdp and pomdp, each checkpointed and resumable
(runner.run_stage).

    python train.py --env coins --preset fast --out runs/coins_fast [--seeds 3]
    python train.py --env coins --preset tiny --out runs/coins_tiny \
        --stages coin_partners
    python train.py --env coins --out runs/coins_fast --resume
    python eval.py --run runs/coins_fast
    python train.py --env coins --preset repeated --populations 4 --out runs/coins_rep

The run's config.json is a CoinRunConfig (``"env": "coins"`` tells eval.py it is a coin
run); ``--set`` reaches every field, e.g. ``--set trustor.ppo.lr=5e-4``,
``--set ego_beta=0.5``, ``--set coins.feint_steps=3``; ``--set coins.rounds=10`` (or
``--preset repeated``) plays the repeated game with its scripted partners
(coins/repeated.py).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from jaxtrust.coins import evaluate, replicates
from jaxtrust.coins.config import COINS, CoinRunConfig, fit_streams, run_preset
from jaxtrust.coins.game import load
from jaxtrust.coins.presets import COIN_PRESETS
from jaxtrust.kitchen.layout import LayoutError
from jaxtrust.pipeline.cli import (
    UsageError,
    check_needs,
    fail,
    prepare_run_dir,
    run_stages,
    select_stages,
)
from jaxtrust.pipeline.config import ConfigError, apply_overrides
from jaxtrust.rl.devices import start_devices, start_mesh, use_mesh
from jaxtrust.rl.runner import StageError, train_stage


def _run_stage(stage: str, cfg, out: Path, resume: bool, log):
    return train_stage(COINS[stage], cfg, out, resume, log)


def plan(args, seed: int | None = None) -> tuple[Path, CoinRunConfig, tuple[str, ...]]:
    """Resolve and check the request (UsageError, ConfigError, LayoutError,
    ValueError); `seed` in place of --seed (a replicate population's)."""
    for flag, on in (
        ("--grid", args.grid),
        ("--ablation", args.ablation),
        ("--max-batch", args.max_batch is not None),
    ):
        if on:
            raise UsageError(
                f"{flag} is for the kitchen pipeline; the coin game's replicates are "
                "--populations P"
            )
    if args.populations is not None and args.populations < 1:
        raise UsageError("--populations must be at least 1")

    if args.layout == "all":
        raise UsageError(
            "--layout all is for the kitchen; the coin game takes one layout"
        )
    if args.preset not in COIN_PRESETS:
        raise UsageError(
            f"unknown coin preset {args.preset!r} (choose from "
            f"{', '.join(COIN_PRESETS)})"
        )
    if args.layout is not None:
        load(args.layout)  # LayoutError with file:line:col
    cfg = run_preset(args.preset, args.layout, seed=args.seed if seed is None else seed)
    if args.seeds is not None:
        cfg = replace(cfg, seeds=args.seeds)
    cfg = apply_overrides(cfg, args.set)
    if not any(s.split("=")[0].strip() == "inference.max_snapshots" for s in args.set):
        cfg = fit_streams(cfg)  # --set coins.rounds=10 lengthens the streams
    load(cfg.layout)
    stages = select_stages(args.stages, COINS.names, what="coin stage")
    out = Path(args.out or f"runs/coins_{Path(cfg.layout).stem}")
    check_needs(out, stages, COINS.needs)
    return out, cfg, stages


def main(args) -> int:
    """train.py --env coins: run the stages, then (unless --no-eval) eval.py's
    report."""

    try:
        if args.demo:
            raise UsageError("--demo plays the kitchen; the coin game has no demo")
        spec = start_mesh(args.mesh)
        out, cfg, stages = plan(args)
        runs = [(out, cfg, stages)]
        if args.populations is not None:  # OUT/p{k}, seed --seed + k
            seeds = [args.seed + k for k in range(args.populations)]
            runs = [plan(args, seed) for seed in seeds]
            runs = [(out / f"p{k}", c, st) for k, (_, c, st) in enumerate(runs)]
            for sub, _, st in runs:
                check_needs(sub, st, COINS.needs)
        start_devices(spec, cfg.fast_compile)
        use_mesh(
            spec,
            [
                (cfg.seeds, cfg.trustor.ppo.num_envs, s)
                for s in stages
                if s in COINS.methods
            ],
        )
        for sub, c, _ in runs:
            # --resume of a set: a population not begun yet starts fresh
            fresh = args.populations is not None and not (sub / "config.json").exists()
            prepare_run_dir(sub, c, args.resume and not fresh, args.force)
        if args.populations is not None:
            replicates.write_index(out, [r for r, _, _ in runs], seeds)
    except (LayoutError, ConfigError, UsageError, ValueError) as exc:
        return fail(str(exc))
    log = lambda m: print(m, file=sys.stderr)  # noqa: E731
    log(
        f"run {out}: coin game, layout {cfg.layout}, preset {cfg.preset}, "
        + (
            f"{len(runs)} populations (seeds {seeds[0]}-{seeds[-1]}), "
            if args.populations is not None
            else f"seed {cfg.seed}, "
        )
        + f"{cfg.seeds} seed(s) per method, stages {', '.join(stages)}"
    )
    try:
        run_stages(runs, _run_stage, args.resume, log)
    except StageError as exc:
        return fail(str(exc), code=1)
    if any(s in COINS.methods for s in stages) and not args.no_eval:
        if args.populations is not None:
            return replicates.main(out)
        code = evaluate.main(out)
        if code:
            return code
        print(f"report: {out}/report.md")
    else:
        print(f"results in {out}; evaluate with: python eval.py --run {out}")
    return 0
