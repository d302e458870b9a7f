"""The Beta ABI inference model (4.3, 4.4, B.3) and its losses (Eq. 5).

The model reads a snapshot (the partner's last T feature rows, most recent last, with a
mask of real rows) and gives, per dimension (A, B, I), a Beta(alpha, beta). Shape of
the network (B.3): Linear(6 -> H), one post-norm Transformer encoder layer (PyTorch's
``nn.TransformerEncoderLayer`` without dropout), attention pooling with one shared
vector v over the last k_d real rows, and per dimension Linear(H -> 64) + ReLU and two
outputs, softplus + eps. Padded rows are hidden from the self-attention keys and from
the pooling, so they cannot change any output. With ``window_in_encoder`` the k_d mask
also limits the keys of the self-attention, so that rows older than k_d cannot reach
dimension d through the encoder either (one encoder pass per distinct k; otherwise one
shared pass, as B.3 reads literally). The sigmoid variant has the same backbone and one
logit per dimension.
"""

from __future__ import annotations

import functools
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.scipy.special import betaln, digamma

from jaxtrust.kitchen.observations import PARTNER_FEATURES
from jaxtrust.rl import checkpoint
from jaxtrust.trust.config import InferenceConfig

VARIANTS = ("beta", "sigmoid")
DIMS = ("A", "B", "I")
_NEG = -1e9  # masked attention logit: exp() underflows to exactly 0 beside any real row


def _masked_softmax(logits, mask):
    return jax.nn.softmax(jnp.where(mask, logits, _NEG), axis=-1)


class EncoderLayer(nn.Module):
    """Post-norm Transformer encoder layer, ReLU, no dropout: h [T, H], keys [T] ->
    [T, H]."""

    hidden: int
    heads: int
    ff: int

    @nn.compact
    def __call__(self, h, keys):
        t, dh = h.shape[0], self.hidden // self.heads
        q, k, v = (
            nn.Dense(3 * self.hidden, name="in_proj")(h)
            .reshape(t, 3, self.heads, dh)
            .transpose(1, 0, 2, 3)
        )
        w = _masked_softmax(
            jnp.einsum("qhd,khd->hqk", q, k) / np.sqrt(dh), keys[None, None]
        )
        att = jnp.einsum("hqk,khd->qhd", w, v).reshape(t, self.hidden)
        h = nn.LayerNorm(epsilon=1e-5, name="norm1")(
            h + nn.Dense(self.hidden, name="out_proj")(att)
        )
        f = nn.Dense(self.hidden, name="linear2")(
            nn.relu(nn.Dense(self.ff, name="linear1")(h))
        )
        return nn.LayerNorm(epsilon=1e-5, name="norm2")(h + f)


class TrustModel(nn.Module):
    """One snapshot x [T, 6], valid bool [T] -> raw outputs [3, outputs] (A, B, I)."""

    hidden: int
    heads: int
    ff: int
    head_hidden: int
    windows: tuple[int, int, int]
    outputs: int  # 2: the Beta's (alpha, beta) before softplus; 1: a sigmoid logit
    window_in_encoder: bool = True

    @nn.compact
    def __call__(self, x, valid):
        t = x.shape[0]
        h0 = nn.Dense(self.hidden, name="proj")(x)
        encoder = EncoderLayer(
            self.hidden, self.heads, self.ff, name="encoder"
        )  # shared
        v = self.param(
            "pool", nn.initializers.normal(self.hidden**-0.5), (self.hidden,)
        )
        shared = None if self.window_in_encoder else encoder(h0, valid)
        encoded, pooled = {}, []
        for k in self.windows:
            if (
                k not in encoded
            ):  # rows older than k are masked: leave them out altogether
                encoded[k] = (
                    encoder(h0[t - k :], valid[t - k :])
                    if shared is None
                    else shared[t - k :]
                )
            w = _masked_softmax(encoded[k] @ v, valid[t - k :])  # [k]
            pooled.append(w @ encoded[k])
        # per-dimension heads: parameters stacked on a leading axis of 3 (A, B, I)
        dense = nn.vmap(
            nn.Dense, variable_axes={"params": 0}, split_rngs={"params": True}
        )
        z = nn.relu(dense(self.head_hidden, name="heads")(jnp.stack(pooled)))
        return dense(self.outputs, name="outputs")(z)


def make_model(icfg: InferenceConfig, variant: str = "beta") -> TrustModel:
    """The flax module of a variant ('beta' or 'sigmoid')."""
    return TrustModel(
        icfg.hidden,
        icfg.heads,
        icfg.ff,
        icfg.head_hidden,
        icfg.windows,
        2 if variant == "beta" else 1,
        icfg.window_in_encoder,
    )


def init_params(
    key, icfg: InferenceConfig, variant: str = "beta", features: int = PARTNER_FEATURES
):
    """Fresh parameters of a variant for feature rows of `features` numbers (the
    kitchen's 6 by default)."""
    x = jnp.zeros((icfg.window, features), jnp.float32)
    return make_model(icfg, variant).init(key, x, jnp.ones(icfg.window, bool))


def apply(params, x, valid, icfg: InferenceConfig, variant: str = "beta"):
    """Raw outputs for a batch: x [..., T, 6], valid [..., T] -> [..., 3, 1 or 2]."""
    fn = make_model(icfg, variant).apply
    for _ in range(x.ndim - 2):
        fn = jax.vmap(fn, in_axes=(None, 0, 0))
    return fn(params, x, valid)


def beta_of(raw, eps: float):
    """(alpha, beta) [..., 3] from raw Beta outputs [..., 3, 2]: softplus + eps."""
    ab = jax.nn.softplus(raw) + eps
    return ab[..., 0], ab[..., 1]


def kl_uniform(a, b):
    """KL(Beta(a, b) || Beta(1, 1)) = -entropy of Beta(a, b) (the uniform density is
    1)."""
    return (
        -betaln(a, b)
        + (a - 1) * digamma(a)
        + (b - 1) * digamma(b)
        + (2 - a - b) * digamma(a + b)
    )


def beta_loss(raw, y, icfg: InferenceConfig):
    """Eq. 5 over a batch: (loss, (bce [3], kl [3])); raw [N, 3, 2], y [N, 3]."""
    a, b = beta_of(raw, icfg.eps)
    log_s = jnp.log(a + b)  # log p = log a - log S, exact where p is near 0 or 1
    bce = -(y * (jnp.log(a) - log_s) + (1 - y) * (jnp.log(b) - log_s)).mean(0)
    kl = kl_uniform(a, b).mean(0)
    w = jnp.asarray(icfg.dim_weights, jnp.float32)
    return (w * (bce + icfg.kl_lambda * kl)).sum(), (bce, kl)


def sigmoid_loss(raw, y, icfg: InferenceConfig):
    """BCE of the sigmoid variant: (loss, bce [3]); raw [N, 3, 1]."""
    bce = optax.sigmoid_binary_cross_entropy(raw[..., 0], y).mean(0)
    return (jnp.asarray(icfg.dim_weights, jnp.float32) * bce).sum(), bce


@functools.partial(jax.jit, static_argnames=("icfg", "variant"))
def predict(params, x, valid, icfg: InferenceConfig, variant: str = "beta"):
    """(p [..., 3] predicted probability of 'high', S [..., 3] Beta strength or NaN)."""
    raw = apply(params, x, valid, icfg, variant)
    if variant == "beta":
        a, b = beta_of(raw, icfg.eps)
        return a / (a + b), a + b
    return jax.nn.sigmoid(raw[..., 0]), jnp.full(raw.shape[:-1], jnp.nan)


MODEL_DIR = "inference"  # the inference stage's models/ entry in a run directory


def load(cfg, run_dir: Path, variant: str = "beta", features: int = PARTNER_FEATURES):
    """Trained parameters of one variant ('beta', what the trustor uses, or
    'sigmoid')."""
    like = jax.eval_shape(
        lambda: {
            v: init_params(jax.random.key(0), cfg.inference, v, features)
            for v in VARIANTS
        }
    )
    like = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), like)
    return checkpoint.restore(str(run_dir / "models" / MODEL_DIR), 0, like)[variant]
