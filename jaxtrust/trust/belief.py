"""The trustor's online belief about its partner (Eq. 6): the partner's recent feature
rows, and Beta evidence smoothed at each of the partner's put-downs by the inference
model's output. Under ``jax.vmap`` over envs the model runs only for the envs that put
something down (a custom vmap rule)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.custom_batching import custom_vmap

from jaxtrust.kitchen.observations import PARTNER_FEATURES
from jaxtrust.trust.config import InferenceConfig
from jaxtrust.trust.model import predict


@struct.dataclass
class Belief:
    """The trustor's belief about one partner (one environment)."""

    history: jax.Array  # float32 [T, 6] last T partner feature rows, most recent last
    valid: jax.Array  # bool [T] which rows hold real steps
    alpha: jax.Array  # float32 [3] smoothed Beta evidence (Eq. 6), order A, B, I
    beta: jax.Array  # float32 [3]


def init_belief(icfg: InferenceConfig, features: int = PARTNER_FEATURES) -> Belief:
    """Empty history of rows of `features` numbers, alpha = beta = prior: call at every
    episode start (or partner switch)."""
    prior = jnp.full(3, icfg.prior, jnp.float32)
    return Belief(
        jnp.zeros((icfg.window, features), jnp.float32),
        jnp.zeros(icfg.window, bool),
        prior,
        prior,
    )


def reset_belief(belief: Belief, done, icfg: InferenceConfig) -> Belief:
    """init_belief where `done` (an episode ended), else belief unchanged."""
    fresh = init_belief(icfg, belief.history.shape[-1])
    return jax.tree.map(lambda f, b: jnp.where(done, f, b), fresh, belief)


def smooth(alpha, beta, mu, kappa, rho: float):
    """Eq. 6: alpha <- rho alpha + kappa mu, beta <- rho beta + kappa (1 - mu)."""
    return rho * alpha + kappa * mu, rho * beta + kappa * (1 - mu)


def evidence(
    model_params, history, valid, icfg: InferenceConfig, variant: str = "beta"
):
    """(mu [3], kappa [3]) of one snapshot: kappa = min(S_model, kappa_max); the sigmoid
    variant, which has no S, takes kappa_max."""
    p, s = predict(model_params, history, valid, icfg, variant)
    kappa = (
        jnp.minimum(s, icfg.kappa_max)
        if variant == "beta"
        else jnp.full(3, icfg.kappa_max)
    )
    return p, kappa


def signals_of(belief: Belief, icfg: InferenceConfig | None = None) -> jax.Array:
    """float32 [6] (A, B, I values, A, B, I confidences) of a belief.

    value = alpha / (alpha + beta); confidence = E / (E + conf_s0) with
    E = max(S - 2 prior, 0) the evidence gathered beyond the prior (0 before any
    put-down, towards 1 as evidence grows). icfg defaults to InferenceConfig(); pass the
    run's to honour its prior and conf_s0.
    """
    icfg = icfg or InferenceConfig()
    s = belief.alpha + belief.beta
    e = jnp.maximum(s - 2 * icfg.prior, 0.0)
    return jnp.concatenate([belief.alpha / s, e / (e + icfg.conf_s0)]).astype(
        jnp.float32
    )


def belief_step(
    model_params,
    belief: Belief,
    feat6,
    put_down,
    icfg: InferenceConfig,
    variant: str = "beta",
):
    """Push one partner feature row; at a put-down, run the model and apply Eq. 6.

    Returns (belief, signals float32 [6]); alpha and beta (and so the signals) change
    only at put-down steps. One env: a ``lax.cond`` skips the model when nothing was
    put down. Under ``jax.vmap`` over envs (a custom vmap rule) the model runs only for
    the envs that put something down, in blocks of ``online_block`` of the batch, as
    many blocks as needed, instead of for every env as a plain vmapped cond would.
    """
    return _step_fn(icfg, variant)(model_params, belief, feat6, put_down)


def _push(belief: Belief, feat6):
    f = jnp.asarray(feat6, jnp.float32)
    return (
        jnp.concatenate([belief.history[..., 1:, :], f[..., None, :]], axis=-2),
        jnp.concatenate(
            [belief.valid[..., 1:], jnp.ones(belief.valid.shape[:-1] + (1,), bool)],
            axis=-1,
        ),
    )


def step_one(
    model_params, belief: Belief, feat6, put_down, icfg, variant: str = "beta"
):
    """belief_step for one env without the custom vmap rule (vmapped, the model runs for
    every env: the reference the sparse rule is tested and measured against)."""
    history, valid = _push(belief, feat6)

    def update(_):
        mu, kappa = evidence(model_params, history, valid, icfg, variant)
        return smooth(belief.alpha, belief.beta, mu, kappa, icfg.rho)

    alpha, beta = jax.lax.cond(
        put_down, update, lambda _: (belief.alpha, belief.beta), None
    )
    new = Belief(history, valid, alpha, beta)
    return new, signals_of(new, icfg)


def _step_many(model_params, beliefs: Belief, feats, put, icfg, variant):
    """All envs at once (leading axis B): the model only on the envs with a put-down."""
    b = put.shape[0]
    block = max(1, int(np.ceil(b * icfg.online_block)))
    history, valid = _push(beliefs, feats)
    fn = jax.vmap(lambda h, m: evidence(model_params, h, m, icfg, variant))

    def body(carry):
        todo, alpha, beta = carry
        idx = jnp.nonzero(todo, size=block, fill_value=b)[0]  # b: an empty slot
        safe = jnp.minimum(idx, b - 1)
        mu, kappa = fn(history[safe], valid[safe])
        a, bb = smooth(alpha[safe], beta[safe], mu, kappa, icfg.rho)
        return (
            todo.at[idx].set(False, mode="drop"),
            alpha.at[idx].set(a, mode="drop"),
            beta.at[idx].set(bb, mode="drop"),
        )

    _, alpha, beta = jax.lax.while_loop(
        lambda c: c[0].any(), body, (put, beliefs.alpha, beliefs.beta)
    )
    new = Belief(history, valid, alpha, beta)
    return new, jax.vmap(lambda x: signals_of(x, icfg))(new)


@functools.lru_cache(maxsize=16)
def _step_fn(icfg: InferenceConfig, variant: str):
    @custom_vmap
    def step(model_params, belief, feat6, put_down):
        return step_one(model_params, belief, feat6, put_down, icfg, variant)

    @step.def_vmap
    def _rule(axis_size, in_batched, model_params, belief, feat6, put_down):
        params_b, belief_b, feat_b, put_b = in_batched
        if any(jax.tree.leaves(params_b)):  # several models: the generic vmap
            axes = jax.tree.map(lambda x: 0 if x else None, tuple(in_batched))
            out = jax.vmap(lambda *a: step_one(*a, icfg, variant), in_axes=axes)(
                model_params, belief, feat6, put_down
            )
        else:

            def full(x, batched):
                return (
                    x if batched else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))
                )

            belief = jax.tree.map(full, belief, belief_b)
            out = _step_many(
                model_params,
                belief,
                full(feat6, feat_b),
                full(put_down, put_b),
                icfg,
                variant,
            )
        return out, jax.tree.map(lambda _: True, out)

    return step
