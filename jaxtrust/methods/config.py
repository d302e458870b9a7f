"""The methods layer's configs: the co-play learners (B.3) and the zero-shot baselines
FCP and MEP (B.4). Every numeric field states its valid range (jaxtrust.fields); the
presets that fill them in live in jaxtrust.pipeline.config."""

from __future__ import annotations

from dataclasses import dataclass, field

from jaxtrust.fields import check_ranges, ranged
from jaxtrust.rl.ppo import PPOConfig


@dataclass(frozen=True)
class TrustorConfig:
    """Co-play stages (B.3): trustpomdp, trustpomdp_continuous and the pomdp ablation
    share this PPO setting; each stage sets the network (abi_gated,
    abi_gated_continuous, backbone_mlp) and whether the observation carries the ABI
    signals."""

    ppo: PPOConfig = field(
        default_factory=lambda: PPOConfig(
            network="abi_gated", hidden=(128, 64), backbone=(64, 64)
        )
    )
    eval_episodes: int = ranged(4, ge=1)  # per trustee member, for the stage summary
    # first-time-per-episode bonus on the learner's own solo-cooking events
    # (population.SOLO_EVENTS), annealed linearly to 0 over the first
    # `solo_bonus_fraction` of the updates; 0 = the team reward only (B.3). Every
    # co-play, FCP and MEP learner gets the same (docs/DESIGN.md, "Learner shaping").
    solo_bonus: float = ranged(0.0, ge=0)
    # weight of the potential-based term gamma Phi(s') - Phi(s), Phi = minus the
    # learner's distance to the lettuce while its hands are empty
    # (coplay.solo_potential); 0 = off
    solo_potential: float = ranged(0.0, ge=0)
    # share of the partner-caused team reward (the B.1 events the partner caused) taken
    # out of the learner's reward at the start: 1 = the learner starts on its own credit
    own_credit: float = ranged(0.0, ge=0, le=1)
    # all three anneal to 0 over this share of the updates
    solo_bonus_fraction: float = ranged(0.5, gt=0, le=1)
    # True: the potential term stays at full weight all through training (it is
    # potential-based, so it leaves the optimal policies as they are; Ng et al. 1999);
    # the bonus and the own credit still anneal. Every co-play, FCP and MEP learner
    # alike
    keep_potential: bool = False
    # share of the training steps at which the belief learners see random belief values
    # (uniform in [0, 1], per dimension; the confidences as inferred) in place of the
    # inferred ones, so that every gate configuration meets every partner
    # (coplay.NoisyGateKitchen); 0 = off. Training only: evaluation sees the belief
    gate_noise: float = ranged(0.0, ge=0, lt=1)
    # how the partner networks of every co-play, FCP and MEP learner run: "grouped"
    # (each env's own partner network only, envs grouped by partner) or "all" (every
    # pool network on every env, the member's row kept: the reference); the same actions
    partner_eval: str = "grouped"

    def __post_init__(self):
        check_ranges(self)
        if self.partner_eval not in ("grouped", "all"):
            raise ValueError(
                f"partner_eval must be 'grouped' or 'all', not {self.partner_eval!r}"
            )
        if (
            self.solo_bonus < 0
            or self.solo_potential < 0
            or not 0 <= self.own_credit <= 1
            or not 0 < self.solo_bonus_fraction <= 1
        ):
            raise ValueError(
                "solo_bonus and solo_potential must be >= 0, own_credit in "
                "[0, 1] and solo_bonus_fraction in (0, 1]"
            )
        if not 0 <= self.gate_noise < 1:
            raise ValueError(f"gate_noise must be in [0, 1), not {self.gate_noise}")


@dataclass(frozen=True)
class ZSCConfig:
    """FCP and MEP (B.4): self-play populations, then a learner against them.

    The learner trains for `learner_ppo.total_steps` with the trustee network and PPO
    settings of `learner_ppo` (zsc.learner_ppo(cfg) returns cfg.zsc.learner_ppo;
    trustor.ppo.total_steps is the co-play methods' budget). The tiny and fast presets
    set the two equal; the paper preset gives FCP and MEP B.4's 20M steps."""

    sp_ppo: PPOConfig = field(
        default_factory=PPOConfig
    )  # self-play agents (trustee nets)
    learner_ppo: PPOConfig = field(default_factory=PPOConfig)
    population: int = ranged(5, ge=1)  # self-play seeds (B.4: 15, 25, 35, 45, 55)
    # FCP checkpoints at 100k, 200k, 400k, 2M and 6.1M of 6.1M steps (B.4)
    snapshot_fractions: tuple[float, ...] = ranged(
        (100 / 6100, 200 / 6100, 400 / 6100, 2000 / 6100, 1.0), gt=0, le=1
    )
    partner_greedy: bool = False  # self-play partners act by sampling their policy
    mep_alpha: float = ranged(1.0, ge=0)  # population-entropy bonus weight
    mep_beta: float = ranged(
        3.0, ge=0
    )  # rank^beta prioritised partner sampling; 0: uniform
    # episodes per partner to rank the partners, every chunk
    mep_rank_episodes: int = ranged(2, ge=1)

    def __post_init__(self):
        check_ranges(self)
        fr = self.snapshot_fractions
        if not fr or any(not 0 < f <= 1 for f in fr) or list(fr) != sorted(fr):
            raise ValueError("snapshot_fractions must rise within (0, 1]")
