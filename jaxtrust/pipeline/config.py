"""Typed, frozen run configuration: presets, ``--set a.b=value`` overrides, JSON io."""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field, replace

# each layer's config, exported from here as before
from jaxtrust.fields import ConfigError, RangeError, check_ranges, ranged
from jaxtrust.kitchen.config import KitchenConfig
from jaxtrust.methods.config import TrustorConfig, ZSCConfig
from jaxtrust.pipeline import provenance
from jaxtrust.rl.ppo import PPOConfig
from jaxtrust.trust.config import InferenceConfig, TrusteeConfig

PRESETS = ("tiny", "fast", "paper")
# the presets' trustee.helper_chain_bonus per layout (ours): Resource Asymmetry only,
# the layout whose lettuce is far from the board (population.HELPER_CHAIN_EVENTS;
# docs/DESIGN.md, "Trustee population")
HELPER_CHAIN_BONUS = {"resource_asymmetry": 50.0}

# B.3 recency windows (k_A, k_B, k_I) per paper layout; user layouts take the first set
INFERENCE_WINDOWS = {
    "resource_asymmetry": (15, 30, 30),
    "resource_asymmetry_easy": (15, 30, 30),
    "divided_room_easy": (15, 30, 30),
    "divided_room": (10, 10, 10),
}


def inference_preset(name: str, layout: str) -> InferenceConfig:
    """InferenceConfig of a preset: B.3's windows for the layout, data and epochs by
    size."""
    k_a, k_b, k_i = INFERENCE_WINDOWS.get(
        layout, INFERENCE_WINDOWS["resource_asymmetry"]
    )
    # tiny: held-out episodes as many as training ones, so both splits roll out through
    # one compiled program
    sizes = {
        "tiny": dict(
            train_episodes=2,
            eval_episodes=2,
            epochs=2,
            epochs_per_chunk=1,
            minibatch=32,
        ),
        "fast": dict(
            train_episodes=32,
            eval_episodes=8,
            epochs=30,
            epochs_per_chunk=10,
            minibatch=256,
        ),
        "paper": dict(
            train_episodes=128,
            eval_episodes=32,
            epochs=50,
            epochs_per_chunk=10,
            minibatch=256,
        ),
    }[name]
    return InferenceConfig(
        window=max(k_a, k_b, k_i), k_a=k_a, k_b=k_b, k_i=k_i, **sizes
    )


@dataclass(frozen=True)
class RunConfig:
    """Everything a run depends on; written to runs/NAME/config.json."""

    layout: str = "resource_asymmetry"
    preset: str = "fast"
    seed: int = ranged(0, ge=0)  # jax.random.key(seed); numpy's generators take >= 0
    kitchen: KitchenConfig = field(default_factory=KitchenConfig)
    trustee: TrusteeConfig = field(default_factory=TrusteeConfig)
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    trustor: TrustorConfig = field(default_factory=TrustorConfig)
    zsc: ZSCConfig = field(default_factory=ZSCConfig)
    # seeds of every trained method, trained side by side under vmap
    seeds: int = ranged(1, ge=1)
    # which replicate trustee population (an "ABI seed"): 0 is the paper's single
    # population; p > 0 folds p into the trustee and inference stages' keys
    # (population.replicate_key), so the trustees, their inference model and the
    # learners on them form replicate p (train.py --populations)
    population: int = ranged(0, ge=0)
    # compile with XLA's backend optimisation off (devices.FAST_COMPILE_FLAGS): programs
    # compile 3-5x faster and run 2-3x slower; the tiny preset's choice, whose runs
    # are compilation. train.py and eval.py apply it when they start XLA
    # (docs/PERFORMANCE.md)
    fast_compile: bool = False

    def __post_init__(self):
        check_ranges(self)
        if self.seeds < 1:
            raise ValueError("seeds must be at least 1")


def preset(name: str, layout: str = "resource_asymmetry") -> RunConfig:
    """The named preset for a layout (ConfigError for an unknown name)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})")
    ent = 0.05 if layout == "divided_room" else 0.02  # B.2: 0.05 in Divided Room
    if name == "tiny":
        ppo = PPOConfig(
            num_envs=16,
            num_steps=16,
            num_minibatches=2,
            update_epochs=2,
            hidden=(32, 32),
            total_steps=16 * 16 * 4,
            updates_per_chunk=2,
            ent_coef=ent,
        )
        trustee = TrusteeConfig(ppo=ppo, eval_episodes=2)
    elif name == "fast":  # sized for a 2-core CPU (docs/DESIGN.md, "Presets")
        ppo = PPOConfig(
            num_envs=256,
            num_steps=32,
            num_minibatches=4,
            update_epochs=4,
            hidden=(64, 64),
            lr=5e-4,
            total_steps=256 * 32 * 384,
            updates_per_chunk=48,
            ent_coef=ent,
        )
        trustee = TrusteeConfig(ppo=ppo)
    else:  # the paper's SB3 settings: 8 envs, n_steps 256, batch 128, 4.1M steps
        ppo = PPOConfig(
            num_envs=8,
            num_steps=256,
            num_minibatches=16,
            update_epochs=10,
            total_steps=4_100_000,
            updates_per_chunk=200,
            ent_coef=ent,
        )
        trustee = TrusteeConfig(ppo=ppo)
    trustee = replace(trustee, helper_chain_bonus=HELPER_CHAIN_BONUS.get(layout, 0.0))
    inference = inference_preset(name, layout)
    trustor, zsc = _trustor_preset(name, trustee.ppo)
    return RunConfig(
        layout=layout,
        preset=name,
        trustee=trustee,
        inference=inference,
        trustor=trustor,
        zsc=zsc,
        fast_compile=name == "tiny",
    )


# Learner settings of the tiny and fast presets, the same for every method's learner
# (co-play, FCP, MEP; not the trustees or the self-play populations): rewards scaled for
# the critic (with the B.1 rewards, -1 a step and +200 a salad, the value loss would
# dominate the clipped gradient of the shared network) and the annealed
# learner shaping (docs/DESIGN.md, "Learner shaping").
LEARNER_REWARD_SCALE = 0.01
LEARNER_SHAPING = dict(
    own_credit=1.0, solo_potential=1.0, solo_bonus=0.0, solo_bonus_fraction=0.5
)


def _trustor_preset(name: str, tppo: PPOConfig) -> tuple[TrustorConfig, ZSCConfig]:
    """Co-play and ZSC settings of a preset: tiny and fast give every method's learner
    the same budget, paper follows B.3 (64M steps) and B.4 (FCP/MEP 20M)."""
    gated = dict(network="abi_gated", hidden=(128, 64), backbone=(64, 64))
    rs = LEARNER_REWARD_SCALE
    if name == "tiny":
        ppo = replace(tppo, **gated, total_steps=16 * 16 * 4, reward_scale=rs)
        sp = replace(tppo, total_steps=16 * 16 * 8)
        trustor = TrustorConfig(ppo=ppo, eval_episodes=1, **LEARNER_SHAPING)
        zsc = ZSCConfig(
            sp_ppo=sp,
            learner_ppo=replace(tppo, total_steps=ppo.total_steps, reward_scale=rs),
            population=2,
            mep_rank_episodes=1,
        )
    elif name == "fast":  # sized for a 2-core CPU (docs/DESIGN.md, "Presets")
        ppo = replace(
            tppo,
            **gated,
            total_steps=256 * 32 * 960,
            updates_per_chunk=96,
            reward_scale=rs,
        )
        trustor = TrustorConfig(ppo=ppo, **LEARNER_SHAPING)
        zsc = ZSCConfig(
            sp_ppo=replace(tppo, updates_per_chunk=24),
            learner_ppo=replace(tppo, total_steps=ppo.total_steps, reward_scale=rs),
        )
    else:  # B.3: 8 envs, n_steps 3600, batch 600, 64M steps; B.4: SP 6.1M, FCP/MEP 20M
        ppo = replace(
            tppo,
            **gated,
            num_steps=3600,
            num_minibatches=48,
            total_steps=64_000_000,
            updates_per_chunk=20,
        )
        trustor = TrustorConfig(ppo=ppo)
        zsc = ZSCConfig(
            sp_ppo=replace(tppo, total_steps=6_100_000),
            learner_ppo=replace(tppo, total_steps=20_000_000),
        )
    return trustor, zsc


def to_dict(cfg) -> dict:
    """Plain nested dict (tuples as lists) for JSON."""
    return dataclasses.asdict(cfg)


def _coerce(text, typ, path):
    origin = typing.get_origin(typ)
    try:
        if typ is bool:
            low = str(text).lower()
            if low not in ("true", "false", "1", "0"):
                raise ValueError
            return low in ("true", "1")
        if typ is int:
            if isinstance(text, float) and not text.is_integer():
                raise ValueError
            return int(text)
        if typ is float:
            return float(text)
        if typ is str:
            return str(text)
        if origin is tuple:
            items = text if isinstance(text, (list, tuple)) else str(text).split(",")
            (inner, *_) = typing.get_args(typ)
            return tuple(_coerce(x, inner, path) for x in items if str(x).strip() != "")
    except (TypeError, ValueError):
        pass
    else:
        raise ConfigError(f"{path}: cannot handle type {typ}")
    raise ConfigError(
        f"{path}: {text!r} is not a valid {getattr(typ, '__name__', typ)}"
    )


def set_value(cfg, path: str, value, _prefix: str = ""):
    """Return cfg with the dotted field `path` set to `value` (parsed from text if
    needed)."""
    head, _, rest = path.partition(".")
    hints = typing.get_type_hints(type(cfg))
    full = _prefix + path
    if head not in hints:
        known = ", ".join(f.name for f in dataclasses.fields(cfg))
        raise ConfigError(
            f"unknown config field {full!r} ({_prefix + head!r} is not one of "
            f"{type(cfg).__name__}'s fields: {known})"
        )
    current = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(
                f"{_prefix + head} has no sub-fields (asked for {full!r})"
            )
        new = set_value(current, rest, value, _prefix + head + ".")
    elif dataclasses.is_dataclass(current):
        raise ConfigError(f"{full} is a group of fields; set one of its fields")
    else:
        new = _coerce(value, hints[head], full)
    try:
        return replace(cfg, **{head: new})
    except RangeError as exc:  # fields.check_ranges: the field's name, with its path
        raise exc.prefixed(_prefix) from None
    except ValueError as exc:  # a dataclass's own consistency check
        raise ConfigError(f"{full}={value}: {exc}") from None


def apply_overrides(cfg, overrides: list[str]):
    """Apply 'a.b=value' strings in order."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set expects FIELD=VALUE, got {item!r}")
        key, val = item.split("=", 1)
        cfg = set_value(cfg, key.strip(), val.strip())
    return cfg


def from_dict(d: dict, cls=RunConfig, _prefix: str = ""):
    """Rebuild a config from to_dict output (ConfigError on unknown or ill-typed fields,
    RangeError, naming the dotted field, on a value out of its range)."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for k, v in d.items():
        if k == provenance.KEY and not _prefix:  # where the run came from, not config
            continue
        if k not in hints:
            raise ConfigError(f"unknown config field {_prefix + k!r} in {cls.__name__}")
        typ = hints[k]
        kwargs[k] = (
            from_dict(v, typ, f"{_prefix}{k}.")
            if dataclasses.is_dataclass(typ)
            else _coerce(v, typ, _prefix + k)
        )
    try:
        return cls(**kwargs)
    except RangeError as exc:
        raise exc.prefixed(_prefix) from None
