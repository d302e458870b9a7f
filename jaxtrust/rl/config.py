"""The engine's two contracts: ``EngineEnv``, what a game offers it, and ``PPOConfig``,
the PPO hyperparameters of one trained population (defaults: the paper's trustee
settings, SB3 conventions)."""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

from jaxtrust.fields import check_ranges, ranged


@runtime_checkable
class EngineEnv(Protocol):
    """What the engine needs from a game: static sizes and two pure functions.

    ``reset(key, params) -> (obs f32 [A, D], state)`` and ``step(key, state, actions
    i32 [A], params) -> (obs [A, D], state, reward f32 [A], done bool [], info)``;
    step auto-resets, ``info["truncated"]`` bool [] marks a time-limit end and (when
    ``PPOConfig.bootstrap_truncation``) ``info["final_obs"]`` [A, D] is the pre-reset
    observation. A = num_agents learners, D = obs_dim, num_actions discrete actions.
    The kitchen (kitchen.env.KitchenEnv and its shaped trustee form), co-play
    (rl.coplay.PoolEnv, one learner) and the coin partners' training game satisfy it.
    """

    num_agents: int
    obs_dim: int
    num_actions: int

    def reset(self, key, params): ...

    def step(self, key, state, actions, params): ...


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (defaults: the paper's trustee settings, SB3 conventions)."""

    lr: float = ranged(3e-4, gt=0)
    num_envs: int = ranged(1024, ge=1)
    num_steps: int = ranged(128, ge=1)  # rollout length per env per update
    num_minibatches: int = ranged(32, ge=1)
    update_epochs: int = ranged(10, ge=1)
    gamma: float = ranged(0.95, gt=0, le=1)
    gae_lambda: float = ranged(0.95, ge=0, le=1)
    clip_eps: float = ranged(0.3, gt=0)
    ent_coef: float = ranged(0.02, ge=0)
    vf_coef: float = ranged(0.5, ge=0)
    max_grad_norm: float = ranged(0.5, gt=0)  # optax.clip_by_global_norm
    adam_eps: float = ranged(1e-5, gt=0)  # SB3's PPO Adam eps
    hidden: tuple[int, ...] = ranged((256, 128, 64), ge=1)
    activation: str = "tanh"
    # networks.NETWORKS; "hidden" is the trunk ("mlp") or the heads
    network: str = "mlp"
    # shared ReLU trunk of the gated/backbone networks
    backbone: tuple[int, ...] = ranged((64, 64), ge=1)
    # abi_gated: which gates a signal of exactly 0.5 (the belief's prior, before any
    # evidence) opens: "minus" (PAPER-NOTES: binary(v) = +1 only if v > 0.5) or "plus"
    # (v >= 0.5: an untested partner is gated as trustworthy)
    gate_prior: str = "minus"
    # abi_gated / abi_gated_continuous: "independent" (every weight drawn on its own) or
    # "tied" (each minus stream's weights in the heads' first layer start equal to its
    # plus stream's, so the gates start as a no-op; networks.tied_streams)
    gate_init: str = "independent"
    # abi_gated / abi_gated_continuous: the heads also see the backbone's features
    # ungated (ours; networks.ABIGatedExtractor), so the gated policies share what is
    # common
    gate_shared: bool = False
    # abi_gated / abi_gated_continuous: how the heads' first layer is computed
    # (networks.GATE_IMPLS): the same function of the same parameters, "grouped" the
    # fastest, "copies" the reference that builds the 390 gated features
    gate_impl: str = "grouped"
    # env steps summed over all envs (num_updates * batch_size)
    total_steps: int = ranged(4_100_000, ge=1)
    anneal_lr: bool = False
    clip_value: bool = False  # SB3 default clip_range_vf=None
    normalize_advantages: bool = True
    # False: a time-limit end is terminal (PureJaxRL; old-gym/Overcooked envs under SB3
    # do the same).
    # True: bootstrap with V(info["final_obs"]) (SB3 TimeLimit.truncated handling); env
    # must supply it.
    bootstrap_truncation: bool = False
    updates_per_chunk: int = ranged(1, ge=1)
    # rewards are multiplied by this for the critic's targets and GAE only (metrics stay
    # in the game's units); with normalised advantages it changes just the value loss's
    # scale
    reward_scale: float = ranged(1.0, gt=0)

    def __post_init__(self):
        check_ranges(self)
        if self.gate_prior not in ("minus", "plus"):
            raise ValueError(
                f"gate_prior must be 'minus' or 'plus', not {self.gate_prior!r}"
            )
        if self.gate_impl not in ("grouped", "factored", "copies"):
            raise ValueError(
                "gate_impl must be 'grouped', 'factored' or 'copies', "
                f"not {self.gate_impl!r}"
            )
        if self.gate_init not in ("independent", "tied"):
            raise ValueError(
                f"gate_init must be 'independent' or 'tied', not {self.gate_init!r}"
            )
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"batch_size {self.batch_size} % num_minibatches "
                f"{self.num_minibatches} != 0"
            )
        if self.num_updates < 1:
            raise ValueError("total_steps smaller than one rollout batch")

    @property
    def batch_size(self) -> int:
        """Transitions per agent per update: num_envs * num_steps."""
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        """Transitions per agent per gradient step."""
        return self.batch_size // self.num_minibatches

    @property
    def num_updates(self) -> int:
        """PPO updates in total_steps (floor)."""
        return self.total_steps // self.batch_size

    @property
    def num_chunks(self) -> int:
        """Chunks make_train_fn runs: num_updates // updates_per_chunk (at least 1)."""
        return max(1, self.num_updates // self.updates_per_chunk)
