"""CoinConfig: every number of the coin game and its partner population, with
presets."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from jaxtrust.fields import check_ranges, ranged
from jaxtrust.rl.ppo import PPOConfig

COIN_PRESETS = ("tiny", "fast", "paper")


def paper_ppo() -> PPOConfig:
    """D.3: lr 3e-4, rollout 2048, minibatch 64, 10 epochs, gamma 0.99, lambda 0.98,
    entropy 0.2, clip 0.3, value 0.7, grad clip 1.0, 2.5M steps (one env, as SB3's
    n_steps = 2048 reads); B.2's 256-128-64 MLPs for the partners."""
    return PPOConfig(
        lr=3e-4,
        num_envs=1,
        num_steps=2048,
        num_minibatches=32,
        update_epochs=10,
        gamma=0.99,
        gae_lambda=0.98,
        clip_eps=0.3,
        ent_coef=0.2,
        vf_coef=0.7,
        max_grad_norm=1.0,
        hidden=(256, 128, 64),
        total_steps=2_500_000,
        updates_per_chunk=61,
    )


@dataclass(frozen=True)
class CoinConfig:
    """The coin game (D.1), its partner population (D.2, D.3) and the partners' PPO."""

    layout: str = "paper"  # jaxtrust/layouts/coins/NAME.txt or a path
    preset: str = "paper"
    seed: int = ranged(0, ge=0)  # jax.random.key(seed); numpy's generators take >= 0
    ppo: PPOConfig = field(default_factory=paper_ppo)
    # D.1 and Table 7 (the text says -5 for a stolen coin; the table -8)
    max_steps: int = ranged(0, ge=0)  # 0: the layout file's max_steps
    random_spawn: bool = (
        False  # draw agents and coins over the spawn cells each episode
    )
    # the game's rewards and penalties: signed (any finite number)
    own_coin_reward: float = ranged(5.0)
    steal_reward: float = ranged(10.0)
    stolen_penalty: float = ranged(-8.0)
    timeout_penalty: float = ranged(-1.0)
    step_cost: float = ranged(-0.1)
    # D.2: Eq. 2 weights (own reward, the other's reward; each >= 0, no share: the
    # team reward is 1, 1), Eq. 1 rationality, feints
    alpha_high_b: float = ranged(0.5, ge=0)
    beta_high_b: float = ranged(0.5, ge=0)
    alpha_low_b: float = ranged(1.0, ge=0)
    beta_low_b: float = ranged(0.0, ge=0)
    low_ability_beta: float = ranged(0.1, ge=0)  # softmax(beta * logits); 0 = uniform
    # steps of the deceptive opening of low-integrity partners; 0 = none
    feint_steps: int = ranged(2, ge=0)
    # the scripted ego the partners train against (probabilities of its EgoMode)
    ego_own_prob: float = ranged(0.6, ge=0, le=1)
    ego_steal_prob: float = ranged(0.2, ge=0, le=1)
    ego_random_prob: float = ranged(0.2, ge=0, le=1)
    # chance of a random action per step in OWN / STEAL mode
    ego_noise: float = ranged(0.1, ge=0, le=1)
    eval_episodes: int = ranged(64, ge=1)  # per member, trait check
    # D.3, for the co-play trainer (the game itself does not use them)
    belief_window: int = ranged(10, ge=1)  # the belief reads the most recent 10 steps
    # a new partner every five episodes
    partner_switch_episodes: int = ranged(5, ge=1)

    def __post_init__(self):
        check_ranges(self)
        probs = (self.ego_own_prob, self.ego_steal_prob, self.ego_random_prob)
        if min(probs) < 0 or abs(sum(probs) - 1.0) > 1e-6:
            raise ValueError(
                f"ego mode probabilities {probs} must be >= 0 and sum to 1"
            )
        if self.feint_steps < 0 or self.max_steps < 0:
            raise ValueError("feint_steps and max_steps must be >= 0")

    def game_overrides(self) -> dict:
        """Keyword arguments of game.make_params for these numbers."""
        out = dict(
            random_spawn=self.random_spawn,
            own_reward=self.own_coin_reward,
            steal_reward=self.steal_reward,
            stolen_penalty=self.stolen_penalty,
            timeout_penalty=self.timeout_penalty,
            step_cost=self.step_cost,
        )
        if self.max_steps:
            out["max_steps"] = self.max_steps
        return out


def coin_preset(name: str, layout: str | None = None, **changes) -> CoinConfig:
    """The named preset (ValueError for an unknown one); fields may be changed."""
    if name == "tiny":
        ppo = replace(
            paper_ppo(),
            lr=1e-3,
            num_envs=8,
            num_steps=16,
            num_minibatches=2,
            update_epochs=2,
            hidden=(16, 16),
            total_steps=8 * 16 * 4,
            updates_per_chunk=2,
        )
        cfg = CoinConfig(layout="tiny", preset=name, ppo=ppo, eval_episodes=4)
    elif name == "fast":  # sized for a 2-core CPU (docs/DESIGN.md, "Coin game")
        ppo = replace(
            paper_ppo(),
            lr=1e-3,
            num_envs=64,
            num_steps=32,
            num_minibatches=4,
            update_epochs=4,
            hidden=(64, 64),
            total_steps=2048 * 240,
            updates_per_chunk=40,
        )
        cfg = CoinConfig(preset=name, ppo=ppo)
    elif name == "paper":
        cfg = CoinConfig(preset=name)
    else:
        raise ValueError(
            f"unknown coin preset {name!r} (choose from {', '.join(COIN_PRESETS)})"
        )
    if layout is not None:
        changes["layout"] = layout
    return replace(cfg, **changes)
