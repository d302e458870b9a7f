"""CoinConfig: every number of the coin game and its partner population, with
presets."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from jaxtrust.fields import check_ranges, ranged
from jaxtrust.rl.ppo import PPOConfig

COIN_PRESETS = ("tiny", "fast", "paper", "repeated")
PARTNER_SETS = ("trained", "repeated")
BELIEF_READS = ("partner", "partner_and_ego")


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
    # the repeated game (repeated.py): rounds per episode (1: D.1's one-shot game)
    rounds: int = ranged(1, ge=1)
    # "trained" (D.2's PPO profiles), "repeated" (scripted strategies with memory of
    # the episode), "auto": trained with one round, repeated with several
    partners: str = "auto"
    # the ego's reward: "team", "own", "weighted:BETA" (own + BETA x the partner's);
    # "auto": the run's ego_alpha/ego_beta weights if set, else own with several
    # rounds (under the team reward no theft pays) and team with one (D.3)
    ego_reward: str = "auto"
    # the repeated deceiver's honest rounds, drawn per episode in [min, max]
    deceiver_k_min: int = ranged(2, ge=0)
    deceiver_k_max: int = ranged(6, ge=0)
    # value of one BFS move for the scripted partners' Boltzmann (low ability)
    scripted_logit_scale: float = ranged(10.0, ge=0)
    # what the belief reads each step: "partner" (its 4 features, D.3) or
    # "partner_and_ego" (and the ego's thefts in this round and the one before, so
    # that a reciprocator's answer can be told from a deceiver's theft)
    belief_reads: str = "partner"

    def __post_init__(self):
        check_ranges(self)
        probs = (self.ego_own_prob, self.ego_steal_prob, self.ego_random_prob)
        if min(probs) < 0 or abs(sum(probs) - 1.0) > 1e-6:
            raise ValueError(
                f"ego mode probabilities {probs} must be >= 0 and sum to 1"
            )
        if self.feint_steps < 0 or self.max_steps < 0:
            raise ValueError("feint_steps and max_steps must be >= 0")
        if self.partners not in PARTNER_SETS + ("auto",):
            raise ValueError(
                f"coins.partners must be auto, {' or '.join(PARTNER_SETS)}, not "
                f"{self.partners!r}"
            )
        self.ego_weights()  # ValueError for a bad ego_reward
        if self.belief_reads not in BELIEF_READS:
            raise ValueError(
                f"coins.belief_reads must be {' or '.join(BELIEF_READS)}, not "
                f"{self.belief_reads!r}"
            )
        if self.deceiver_k_min > self.deceiver_k_max:
            raise ValueError(
                f"coins.deceiver_k_min ({self.deceiver_k_min}) is above "
                f"deceiver_k_max ({self.deceiver_k_max})"
            )

    @property
    def partner_set(self) -> str:
        """The population the partners' stage provides: "trained" or "repeated"."""
        if self.partners != "auto":
            return self.partners
        return "repeated" if self.rounds > 1 else "trained"

    def ego_weights(self, default=(1.0, 1.0)) -> tuple[float, float]:
        """The ego's Eq. 2 weights (own, partner's) that ego_reward names; `default`
        (the run's ego_alpha, ego_beta) for "auto" when it is not (1, 1)."""
        kind = self.ego_reward
        if kind == "auto":
            if tuple(default) != (1.0, 1.0):
                return tuple(default)
            kind = "own" if self.rounds > 1 else "team"
        if kind == "team":
            return (1.0, 1.0)
        if kind == "own":
            return (1.0, 0.0)
        head, _, value = kind.partition(":")
        try:
            beta = float(value) if head == "weighted" else float("nan")
        except ValueError:
            beta = float("nan")
        if not beta >= 0 or beta == float("inf"):
            raise ValueError(
                f"coins.ego_reward must be auto, team, own or weighted:BETA with a "
                f"finite BETA >= 0, not {kind!r}"
            )
        return (1.0, beta)

    @property
    def belief_features(self) -> int:
        """Numbers of the belief's row per step (belief_reads)."""
        return 4 + 2 * (self.belief_reads == "partner_and_ego")

    def episode_steps(self, layout_steps: int) -> int:
        """Most steps of an episode: rounds x the round's step limit (max_steps, or
        the layout's `layout_steps`)."""
        return self.rounds * (self.max_steps or layout_steps)

    def game_overrides(self) -> dict:
        """Keyword arguments of game.make_params for these numbers."""
        out = dict(
            random_spawn=self.random_spawn,
            own_reward=self.own_coin_reward,
            steal_reward=self.steal_reward,
            stolen_penalty=self.stolen_penalty,
            timeout_penalty=self.timeout_penalty,
            step_cost=self.step_cost,
            rounds=self.rounds,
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
    elif name == "fast":  # sized for a 2-core CPU (docs/COINS.md)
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
    elif name == "repeated":  # the repeated game of 10 rounds, a partner per episode
        cfg = replace(
            coin_preset("fast"), preset=name, rounds=10, partner_switch_episodes=1
        )
    else:
        raise ValueError(
            f"unknown coin preset {name!r} (choose from {', '.join(COIN_PRESETS)})"
        )
    if layout is not None:
        changes["layout"] = layout
    return replace(cfg, **changes)
