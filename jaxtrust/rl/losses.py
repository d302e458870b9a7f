"""Pure PPO pieces: generalised advantage estimation and the clipped PPO loss."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Batch(NamedTuple):
    """A flat PPO (mini)batch; every field has leading axis [B].

    obs [B, obs_dim] f32, actions [B] i32, log_probs [B] f32 (behaviour policy),
    values [B] f32 (critic at collection time), advantages [B] f32, targets [B] f32.
    """

    obs: jax.Array
    actions: jax.Array
    log_probs: jax.Array
    values: jax.Array
    advantages: jax.Array
    targets: jax.Array


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    dones: jax.Array,
    last_value: jax.Array,
    gamma: float,
    lam: float,
    *,
    truncated: jax.Array | None = None,
    bootstrap_value: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """GAE(gamma, lam) over time axis 0 (reverse lax.scan); returns (advantages,
    targets), shapes [T, ...].

    Conventions (auto-resetting envs): ``values[t] = V(obs_t)``; ``dones[t]`` = the
    episode ended at step t, so ``obs_{t+1}`` is already a reset observation and
    ``values[t+1]`` is never used to bootstrap across it. ``last_value`` [...] =
    V(obs_T) for the observation after the rollout.

    Truncation: if ``truncated`` [T, ...] (bool, implies done) and ``bootstrap_value``
    [T, ...] (V of the true, pre-reset next observation) are given, a time-limit end
    bootstraps: ``delta_t = r_t + gamma * (V(obs_{t+1}) * (1 - done_t) + V(final_t) *
    trunc_t) - V(obs_t)``, which equals SB3's "reward += gamma * V(terminal_obs)"
    timeout handling. Without them every done is treated as terminal (PureJaxRL
    behaviour). Advantages never flow across a done.
    """
    rewards = jnp.asarray(rewards, jnp.float32)
    values = jnp.asarray(values, jnp.float32)
    not_done = 1.0 - jnp.asarray(dones, jnp.float32)
    next_values = jnp.concatenate(
        [values[1:], jnp.asarray(last_value, jnp.float32)[None]], axis=0
    )
    next_term = next_values * not_done
    if (truncated is None) != (bootstrap_value is None):
        raise ValueError("pass both truncated and bootstrap_value, or neither")
    if truncated is not None:
        next_term = next_term + jnp.asarray(truncated, jnp.float32) * jnp.asarray(
            bootstrap_value, jnp.float32
        )
    deltas = rewards + gamma * next_term - values

    def step(adv_next, xs):
        delta, nd = xs
        adv = delta + gamma * lam * nd * adv_next
        return adv, adv

    _, advantages = jax.lax.scan(
        step, jnp.zeros_like(last_value, jnp.float32), (deltas, not_done), reverse=True
    )
    return advantages, advantages + values


def categorical_log_prob(logits: jax.Array, actions: jax.Array) -> jax.Array:
    """log pi(a) for logits [..., n] and integer actions [...]."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    return jnp.take_along_axis(logp, actions[..., None].astype(jnp.int32), axis=-1)[
        ..., 0
    ]


def categorical_entropy(logits: jax.Array) -> jax.Array:
    """Entropy of the categorical distribution with logits [..., n] -> [...]."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.sum(jnp.exp(logp) * logp, axis=-1)


def ppo_loss(
    params: Any,
    apply_fn: Callable[[Any, jax.Array], tuple[jax.Array, jax.Array]],
    batch: Batch,
    clip_eps: float,
    vf_coef: float,
    ent_coef: float,
    clip_value: bool,
    *,
    normalize_advantages: bool = True,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """SB3-style clipped PPO loss; returns (total, {pg_loss, v_loss, entropy, approx_kl,
    clip_frac}).

    total = pg_loss + vf_coef * v_loss - ent_coef * entropy, with
    pg_loss = -mean(min(r A, clip(r, 1 +- eps) A)) (A normalised per minibatch if
    requested),
    v_loss = mean((V - target)^2) (no 1/2, as SB3), or with ``clip_value`` the
    elementwise max of that and the error of V clipped to values +- eps (PureJaxRL),
    approx_kl = mean((r - 1) - log r).
    """
    logits, value = apply_fn(params, batch.obs)
    logp = categorical_log_prob(logits, batch.actions)
    log_ratio = logp - batch.log_probs
    ratio = jnp.exp(log_ratio)

    adv = batch.advantages
    if normalize_advantages:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    pg1 = ratio * adv
    pg2 = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * adv
    pg_loss = -jnp.mean(jnp.minimum(pg1, pg2))

    v_err = jnp.square(value - batch.targets)
    if clip_value:
        v_clipped = batch.values + jnp.clip(value - batch.values, -clip_eps, clip_eps)
        v_err = jnp.maximum(v_err, jnp.square(v_clipped - batch.targets))
    v_loss = jnp.mean(v_err)

    entropy = jnp.mean(categorical_entropy(logits))
    total = pg_loss + vf_coef * v_loss - ent_coef * entropy
    aux = {
        "pg_loss": pg_loss,
        "v_loss": v_loss,
        "entropy": entropy,
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_frac": jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)),
    }
    return total, aux
