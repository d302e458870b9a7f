"""The coin run's configuration: CoinRunConfig (config.json of a coin run, ``"env":
"coins"``), its presets, the stages and methods, and reading a run's config."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

from jaxtrust.coins import infer, stage, trustor
from jaxtrust.coins.presets import COIN_PRESETS, CoinConfig, coin_preset, paper_ppo
from jaxtrust.pipeline.cli import UsageError
from jaxtrust.pipeline.config import (
    ConfigError,
    InferenceConfig,
    TrustorConfig,
    from_dict,
)
from jaxtrust.rl.ppo import PPOConfig
from jaxtrust.rl.runner import StageSet

COINS = StageSet(
    stage.SPEC, infer.SPEC, trustor.SPECS["trustpomdp"], trustor.SPECS["pomdp"]
)
STAGES = COINS.names
METHODS = COINS.methods
GATED = dict(network="abi_gated", hidden=(128, 64), backbone=(64, 64))  # B.3


def coin_trustor_ppo() -> PPOConfig:
    """D.3's PPO settings (presets.paper_ppo) with B.3's gated networks."""
    return replace(paper_ppo(), **GATED)


def coin_inference(
    window: int = 10, stream_steps: int = 150, **sizes
) -> InferenceConfig:
    """B.3's model over D.3's 10-step history (every k = window), a snapshot at every
    step of a stream (max_snapshots = its length), one model pass for all envs."""
    base = dict(
        train_episodes=128,
        eval_episodes=32,
        epochs=50,
        epochs_per_chunk=10,
        minibatch=256,
    )
    base.update(sizes)
    return InferenceConfig(
        window=window,
        k_a=window,
        k_b=window,
        k_i=window,
        max_snapshots=stream_steps,
        online_block=1.0,
        **base,
    )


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
    trustor: TrustorConfig = field(
        default_factory=lambda: TrustorConfig(ppo=coin_trustor_ppo(), eval_episodes=20)
    )
    ego_alpha: float = 1.0  # the ego's Eq. 2 weights: (1, 1) is D.3's team reward
    ego_beta: float = 1.0
    trait_check: bool = (
        True  # the partner stage's trait table (its compile is the cost)
    )
    fast_compile: bool = False  # as RunConfig.fast_compile (the tiny preset's choice)

    def __post_init__(self):
        if self.env != "coins":
            raise ValueError("a CoinRunConfig has env 'coins'")
        if self.seeds < 1:
            raise ValueError("seeds must be at least 1")
        if self.inference.window != self.coins.belief_window:
            raise ValueError(
                f"inference.window ({self.inference.window}) must equal "
                f"coins.belief_window ({self.coins.belief_window})"
            )
        if self.coins.ego_reward != "auto" and (self.ego_alpha, self.ego_beta) != (
            1.0,
            1.0,
        ):
            raise ValueError(
                "set the ego's reward by coins.ego_reward or by ego_alpha/ego_beta, "
                "not both"
            )

    @property
    def ego_weights(self) -> tuple[float, float]:
        """The ego's Eq. 2 weights (own reward, the partner's)."""
        return self.coins.ego_weights((self.ego_alpha, self.ego_beta))

    @property
    def layout(self) -> str:
        return self.coins.layout


def run_preset(name: str, layout: str | None = None, seed: int = 0) -> CoinRunConfig:
    """The coin pipeline's preset (ValueError for an unknown one)."""
    coins = coin_preset(name, layout, seed=seed)
    steps = stage.stream_steps(coins)
    win = coins.belief_window
    if name == "tiny":
        # the partners' tiny PPO with B.3's gated network
        ppo = replace(coins.ppo, network="abi_gated", backbone=(16, 16))
        inf = coin_inference(
            win,
            steps,
            train_episodes=2,
            eval_episodes=2,
            epochs=2,
            epochs_per_chunk=1,
            minibatch=32,
            hidden=16,
            ff=32,
            head_hidden=16,
        )
        trustor = TrustorConfig(ppo=ppo, eval_episodes=1)
        return CoinRunConfig(
            preset=name,
            seed=seed,
            coins=coins,
            inference=inf,
            trustor=trustor,
            trait_check=False,
            fast_compile=True,
        )
    elif name == "fast":  # sized for a 2-core CPU (docs/COINS.md)
        ppo = replace(
            coin_trustor_ppo(),
            lr=1e-3,
            num_envs=64,
            num_steps=32,
            num_minibatches=4,
            update_epochs=4,
            total_steps=2048 * 240,
            updates_per_chunk=40,
        )
        inf = coin_inference(
            win,
            steps,
            train_episodes=32,
            eval_episodes=8,
            epochs=10,
            epochs_per_chunk=5,
            minibatch=256,
        )
        trustor = TrustorConfig(ppo=ppo, eval_episodes=8)
        return CoinRunConfig(
            preset=name, seed=seed, seeds=2, coins=coins, inference=inf, trustor=trustor
        )
    elif name == "repeated":  # fast's learners at twice the steps, 4 seeds
        fast = run_preset("fast", layout, seed)
        inf = replace(
            fast.inference,
            max_snapshots=steps,
            train_episodes=48,
            eval_episodes=8,
        )
        ppo = replace(fast.trustor.ppo, total_steps=2 * fast.trustor.ppo.total_steps)
        trustor = replace(fast.trustor, ppo=ppo)
        return replace(
            fast, preset=name, seeds=4, coins=coins, inference=inf, trustor=trustor
        )
    elif name == "paper":
        inf = coin_inference(win, steps)
        trustor = TrustorConfig(ppo=coin_trustor_ppo(), eval_episodes=20)
    else:
        raise ValueError(
            f"unknown coin preset {name!r} (choose from {', '.join(COIN_PRESETS)})"
        )
    return CoinRunConfig(
        preset=name, seed=seed, coins=coins, inference=inf, trustor=trustor
    )


def fit_streams(cfg: CoinRunConfig) -> CoinRunConfig:
    """cfg with a snapshot at every step of a partner's stream (inference.max_snapshots
    = stream_steps), as the coin game's inference takes them (coins/infer.py)."""
    return replace(
        cfg,
        inference=replace(cfg.inference, max_snapshots=stage.stream_steps(cfg.coins)),
    )


def is_coin_config(d: dict) -> bool:
    return isinstance(d, dict) and d.get("env") == "coins"


def load_run(run: Path) -> CoinRunConfig:
    """The CoinRunConfig of a coin run directory (UsageError if there is none)."""
    path = Path(run) / "config.json"
    try:
        return from_dict(json.loads(path.read_text()), CoinRunConfig)
    except (OSError, json.JSONDecodeError, ConfigError, TypeError, ValueError) as exc:
        raise UsageError(f"cannot read {path}: {exc}") from None
