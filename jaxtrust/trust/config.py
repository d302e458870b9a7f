"""The trust layer's configs: the trustee population stage (B.2) and the ABI inference
model (4.3, 4.4, B.3). Every numeric field states its valid range (jaxtrust.fields);
the presets that fill them in live in jaxtrust.pipeline.config."""

from __future__ import annotations

from dataclasses import dataclass, field

from jaxtrust.fields import check_ranges, ranged
from jaxtrust.rl.ppo import PPOConfig

TRUSTEE_POPULATIONS = ("paper", "covering")


@dataclass(frozen=True)
class TrusteeConfig:
    """Trustee population stage: PPO settings and the ABI reward parameters (B.2)."""

    ppo: PPOConfig = field(default_factory=PPOConfig)
    # Eq. 2 weights of the own and the partner's credit (the rest, 1 - alpha - beta,
    # weighs the shared reward): shares of the credit, each in [0, 1]
    alpha_high_b: float = ranged(
        0.0, ge=0, le=1
    )  # high benevolence: partner and shared
    beta_high_b: float = ranged(0.5, ge=0, le=1)
    alpha_low_b: float = ranged(1.0, ge=0, le=1)  # low benevolence: own credit only
    beta_low_b: float = ranged(0.0, ge=0, le=1)
    # Eq. 3 reward per norm violation: signed (a negative one is a penalty)
    delta_high_i: float = ranged(0.0)
    delta_low_i: float = ranged(20.0)
    shaping_scale: float = ranged(1.0, ge=0)  # multiplies the Table 1 bonuses
    # first-time bonus per solo-salad step of the lowB_highI pair
    solo_bonus: float = ranged(20.0, ge=0)
    # first-time bonus per unrewarded step of the chopped-lettuce helper's chain (its
    # trustee); the presets take HELPER_CHAIN_BONUS
    helper_chain_bonus: float = ranged(0.0, ge=0)
    # Eq. 1 rationality of low-ability trustees: softmax(beta * logits); 0 = uniform
    low_ability_beta: float = ranged(0.3, ge=0)
    # per trustee, for the stage summary and the trait check
    eval_episodes: int = ranged(16, ge=1)
    # which profiles are trained (trust.population.POPULATIONS): "paper", B.2's five;
    # "covering", nine that hand over every stage of the chain, clean and bad
    population: str = "paper"

    def __post_init__(self):
        check_ranges(self)
        if self.population not in TRUSTEE_POPULATIONS:
            raise ValueError(
                f"population must be one of {', '.join(TRUSTEE_POPULATIONS)}, not "
                f"{self.population!r}"
            )


@dataclass(frozen=True)
class InferenceConfig:
    """ABI inference stage (4.3, 4.4, B.3): snapshot data, the Beta model, Eq. 5,
    Eq. 6."""

    window: int = ranged(30, ge=1)  # T: history rows a snapshot holds (>= every k)
    k_a: int = ranged(15, ge=1)  # B.3 recency windows per dimension
    k_b: int = ranged(30, ge=1)
    k_i: int = ranged(30, ge=1)
    window_in_encoder: bool = (
        True  # the k_d mask also limits the encoder's self-attention
    )
    hidden: int = ranged(32, ge=1)  # H
    heads: int = ranged(2, ge=1)
    ff: int = ranged(64, ge=1)
    head_hidden: int = ranged(64, ge=1)
    eps: float = ranged(1e-4, gt=0)  # alpha, beta = softplus + eps
    kl_lambda: float = ranged(1e-3, ge=0)  # Eq. 5
    dim_weights: tuple[float, ...] = ranged((1.0, 1.0, 1.0), ge=0)  # w_A, w_B, w_I
    lr: float = ranged(1e-3, gt=0)
    epochs: int = ranged(30, ge=1)
    epochs_per_chunk: int = ranged(10, ge=1)  # one checkpoint per chunk of epochs
    minibatch: int = ranged(256, ge=1)
    # rollout episodes per trustee member, training data
    train_episodes: int = ranged(32, ge=1)
    eval_episodes: int = ranged(
        8, ge=1
    )  # held-out episodes per member (other rollout keys)
    # per episode; later put-downs are counted and dropped
    max_snapshots: int = ranged(64, ge=1)
    rho: float = ranged(0.999, gt=0, le=1)  # Eq. 6 forgetting factor
    kappa_max: float = ranged(2.0, gt=0)  # Eq. 6: kappa = min(S_model, kappa_max)
    prior: float = ranged(1.0, gt=0)  # alpha = beta = prior before any evidence
    # confidence = E / (E + conf_s0), E = S - 2 * prior evidence
    conf_s0: float = ranged(10.0, gt=0)
    # under vmap, one model pass serves this share of envs
    online_block: float = ranged(0.0625, gt=0, le=1)

    def __post_init__(self):
        check_ranges(self)
        if (
            max(self.k_a, self.k_b, self.k_i) > self.window
            or min(self.k_a, self.k_b, self.k_i) < 1
        ):
            raise ValueError(f"every k must lie in 1..window ({self.window})")
        if self.epochs % self.epochs_per_chunk:
            raise ValueError("epochs must be a multiple of epochs_per_chunk")
        if self.hidden % self.heads or len(self.dim_weights) != 3:
            raise ValueError(
                "hidden must divide into heads; dim_weights needs 3 numbers"
            )
        if not 0 < self.online_block <= 1:
            raise ValueError("online_block must lie in (0, 1]")

    @property
    def windows(self) -> tuple[int, int, int]:
        return (self.k_a, self.k_b, self.k_i)
