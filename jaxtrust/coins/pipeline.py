"""The coin game's pipeline behind ``python train.py --env coins``: stages coin_partners,
inference, trustpomdp and pomdp, each checkpointed and resumable (runner.run_stage).

    python train.py --env coins --preset fast --out runs/coins_fast [--seeds 3]
    python train.py --env coins --preset tiny --out runs/coins_tiny --stages coin_partners
    python train.py --env coins --out runs/coins_fast --resume
    python eval.py --run runs/coins_fast

The run's config.json is a CoinRunConfig (``"env": "coins"`` tells eval.py it is a coin
run); ``--set`` reaches every field, e.g. ``--set trustor.ppo.lr=5e-4``,
``--set ego_beta=0.5``, ``--set coins.feint_steps=3``.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

from jaxtrust.pipeline.config import InferenceConfig, TrustorConfig
from jaxtrust.rl.ppo import PPOConfig
from jaxtrust.coins.presets import COIN_PRESETS, CoinConfig, coin_preset

STAGES = ("coin_partners", "inference", "trustpomdp", "pomdp")
METHODS = ("trustpomdp", "pomdp")
NEEDS = {"inference": ("coin_partners",), "trustpomdp": ("coin_partners", "inference"),
         "pomdp": ("coin_partners",)}
GATED = dict(network="abi_gated", hidden=(128, 64), backbone=(64, 64))  # B.3


def coin_trustor_ppo() -> PPOConfig:
    """D.3: lr 3e-4, rollout 2048, minibatch 64, 10 epochs, gamma 0.99, lambda 0.98,
    entropy 0.2, clip 0.3, value 0.7, grad clip 1.0, 2.5M steps; B.3's networks."""
    return PPOConfig(lr=3e-4, num_envs=1, num_steps=2048, num_minibatches=32,
                     update_epochs=10, gamma=0.99, gae_lambda=0.98, clip_eps=0.3,
                     ent_coef=0.2, vf_coef=0.7, max_grad_norm=1.0, total_steps=2_500_000,
                     updates_per_chunk=61, **GATED)


def coin_inference(window: int = 10, stream_steps: int = 150, **sizes) -> InferenceConfig:
    """B.3's model over D.3's 10-step history (every k = window), a snapshot at every
    step of a stream (max_snapshots = its length), one model pass for all envs."""
    base = dict(train_episodes=128, eval_episodes=32, epochs=50, epochs_per_chunk=10,
                minibatch=256)
    base.update(sizes)
    return InferenceConfig(window=window, k_a=window, k_b=window, k_i=window,
                           max_snapshots=stream_steps, online_block=1.0, **base)


@dataclass(frozen=True)
class CoinRunConfig:
    """Everything a coin run depends on; written to runs/NAME/config.json."""

    env: str = "coins"  # marks a coin run for eval.py
    preset: str = "paper"
    seed: int = 0
    seeds: int = 1  # learners per method, trained side by side under vmap
    coins: CoinConfig = field(default_factory=CoinConfig)  # game, partners, D.3 numbers
    inference: InferenceConfig = field(default_factory=coin_inference)
    # trustor.eval_episodes: blocks of partner_switch_episodes episodes per member and
    # seed, in the stage summaries and (by default) in eval.py
    trustor: TrustorConfig = field(default_factory=lambda: TrustorConfig(
        ppo=coin_trustor_ppo(), eval_episodes=20))
    ego_alpha: float = 1.0  # the ego's Eq. 2 weights: (1, 1) is D.3's team reward
    ego_beta: float = 1.0
    trait_check: bool = True  # the partner stage's trait table (its compile is the cost)
    fast_compile: bool = False  # as RunConfig.fast_compile (the tiny preset's choice)

    def __post_init__(self):
        if self.env != "coins":
            raise ValueError("a CoinRunConfig has env 'coins'")
        if self.seeds < 1:
            raise ValueError("seeds must be at least 1")
        if self.inference.window != self.coins.belief_window:
            raise ValueError(f"inference.window ({self.inference.window}) must equal "
                             f"coins.belief_window ({self.coins.belief_window})")

    @property
    def layout(self) -> str:
        return self.coins.layout


def run_preset(name: str, layout: str | None = None, seed: int = 0) -> CoinRunConfig:
    """The coin pipeline's preset (ValueError for an unknown one)."""
    coins = coin_preset(name, layout, seed=seed)
    from jaxtrust.coins.game import load

    steps = coins.partner_switch_episodes * (coins.max_steps or load(coins.layout).max_steps)
    win = coins.belief_window
    if name == "tiny":
        ppo = PPOConfig(lr=1e-3, num_envs=8, num_steps=16, num_minibatches=2,
                        update_epochs=2, gamma=0.99, gae_lambda=0.98, clip_eps=0.3,
                        ent_coef=0.2, vf_coef=0.7, max_grad_norm=1.0, network="abi_gated",
                        hidden=(16, 16), backbone=(16, 16), total_steps=8 * 16 * 4,
                        updates_per_chunk=2)
        inf = coin_inference(win, steps, train_episodes=2, eval_episodes=2, epochs=2,
                             epochs_per_chunk=1, minibatch=32, hidden=16, ff=32,
                             head_hidden=16)
        trustor = TrustorConfig(ppo=ppo, eval_episodes=1)
        return CoinRunConfig(preset=name, seed=seed, coins=coins, inference=inf,
                             trustor=trustor, trait_check=False, fast_compile=True)
    elif name == "fast":  # measured on the 2-core CPU: see the design notes
        ppo = replace(coin_trustor_ppo(), lr=1e-3, num_envs=64, num_steps=32,
                      num_minibatches=4, update_epochs=4, total_steps=2048 * 240,
                      updates_per_chunk=40)
        inf = coin_inference(win, steps, train_episodes=32, eval_episodes=8, epochs=10,
                             epochs_per_chunk=5, minibatch=256)
        trustor = TrustorConfig(ppo=ppo, eval_episodes=8)
        return CoinRunConfig(preset=name, seed=seed, seeds=2, coins=coins, inference=inf,
                             trustor=trustor)
    elif name == "paper":
        inf = coin_inference(win, steps)
        trustor = TrustorConfig(ppo=coin_trustor_ppo(), eval_episodes=20)
    else:
        raise ValueError(f"unknown coin preset {name!r} (choose from {', '.join(COIN_PRESETS)})")
    return CoinRunConfig(preset=name, seed=seed, coins=coins, inference=inf, trustor=trustor)


def is_coin_config(d: dict) -> bool:
    return isinstance(d, dict) and d.get("env") == "coins"


def load_run(run: Path) -> CoinRunConfig:
    """The CoinRunConfig of a coin run directory (UsageError if there is none)."""
    from jaxtrust.pipeline.cli import UsageError
    from jaxtrust.pipeline.config import ConfigError, from_dict

    path = Path(run) / "config.json"
    try:
        return from_dict(json.loads(path.read_text()), CoinRunConfig)
    except (OSError, json.JSONDecodeError, ConfigError, TypeError, ValueError) as exc:
        raise UsageError(f"cannot read {path}: {exc}") from None


def _run_stage(stage: str, cfg, out: Path, resume: bool, log):
    if stage == "coin_partners":
        from jaxtrust.coins.stage import train_partners

        return train_partners(cfg, out, resume, log, check_traits=cfg.trait_check)
    if stage == "inference":
        from jaxtrust.coins import infer

        return infer.train(cfg, out, resume, log)
    from jaxtrust.coins import trustor

    return trustor.train(cfg, out, resume, log, method=stage)


def plan(args) -> tuple[Path, CoinRunConfig, tuple[str, ...]]:
    """Resolve and check the request (UsageError, ConfigError, LayoutError, ValueError)."""
    from jaxtrust.pipeline.cli import UsageError, check_needs, select_stages
    from jaxtrust.pipeline.config import apply_overrides
    from jaxtrust.coins.game import load

    if args.layout == "all":
        raise UsageError("--layout all is for the kitchen; the coin game takes one layout")
    if args.preset not in COIN_PRESETS:
        raise UsageError(f"unknown coin preset {args.preset!r} (choose from "
                         f"{', '.join(COIN_PRESETS)})")
    if args.layout is not None:
        load(args.layout)  # LayoutError with file:line:col
    cfg = run_preset(args.preset, args.layout, seed=args.seed)
    if args.seeds is not None:
        cfg = replace(cfg, seeds=args.seeds)
    cfg = apply_overrides(cfg, args.set)
    load(cfg.layout)
    stages = select_stages(args.stages, STAGES, what="coin stage")
    out = Path(args.out or f"runs/coins_{Path(cfg.layout).stem}")
    check_needs(out, stages, NEEDS)
    return out, cfg, stages


def main(args) -> int:
    """train.py --env coins: run the stages, then (unless --no-eval) eval.py's report."""
    from jaxtrust.pipeline.cli import UsageError, fail, prepare_run_dir, run_stages
    from jaxtrust.pipeline.config import ConfigError
    from jaxtrust.rl.devices import FAST_COMPILE_FLAGS, use_all_cores
    from jaxtrust.kitchen.layout import LayoutError
    from jaxtrust.rl.runner import StageError

    try:
        if args.demo:
            raise UsageError("--demo plays the kitchen; the coin game has no demo")
        out, cfg, stages = plan(args)
        use_all_cores(extra_flags=FAST_COMPILE_FLAGS if cfg.fast_compile else ())
        prepare_run_dir(out, cfg, args.resume, args.force)
    except (LayoutError, ConfigError, UsageError, ValueError) as exc:
        return fail(str(exc))
    log = lambda m: print(m, file=sys.stderr)  # noqa: E731
    log(f"run {out}: coin game, layout {cfg.layout}, preset {cfg.preset}, seed {cfg.seed}, "
        f"{cfg.seeds} seed(s) per method, stages {', '.join(stages)}")
    try:
        run_stages([(out, cfg, stages)], _run_stage, args.resume, log)
    except StageError as exc:
        return fail(str(exc), code=1)
    if any(s in METHODS for s in stages) and not args.no_eval:
        from jaxtrust.coins import evaluate

        code = evaluate.main(out)
        if code:
            return code
        print(f"report: {out}/report.md")
    else:
        print(f"results in {out}; evaluate with: python eval.py --run {out}")
    return 0
