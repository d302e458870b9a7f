"""Policy/value networks (flax.linen). Each maps obs [..., obs_dim] -> (logits, value)."""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "tanh": nn.tanh,
    "relu": nn.relu,
}


def orthogonal(scale: float = 1.0):
    """Orthogonal initializer (as flax's) by Gram-Schmidt in plain XLA ops.

    flax's orthogonal initializer calls LAPACK's batched QR, whose CPU kernel in jaxlib
    0.10 can deadlock when several batched QRs run at once (a vmapped population
    initialising its networks). Gram-Schmidt of Gaussian columns gives the same Haar
    distribution (R's diagonal is positive by construction) with no custom call.
    """

    def init(key, shape, dtype=jnp.float32):
        rows, cols = int(np.prod(shape[:-1])), shape[-1]
        n, m = max(rows, cols), min(rows, cols)
        a = jax.random.normal(key, (n, m), jnp.float32)

        def column(j, q):
            v = a[:, j]
            mask = (jnp.arange(m) < j).astype(jnp.float32)
            for _ in range(2):  # twice is enough (re-orthogonalisation)
                v = v - q @ ((q.T @ v) * mask)
            return q.at[:, j].set(v / jnp.linalg.norm(v))

        q = jax.lax.fori_loop(0, m, column, jnp.zeros((n, m), jnp.float32))
        q = q if rows >= cols else q.T
        return (scale * q).reshape(shape).astype(dtype)

    return init


def _dense(features: int, scale: float, name: str, wrap=None) -> nn.Dense:
    """Dense layer with orthogonal(scale) kernel (passed through `wrap`, an initializer
    transform, if given) and zero bias (SB3/PureJaxRL init)."""
    init = orthogonal(scale)
    return nn.Dense(
        features,
        kernel_init=init if wrap is None else wrap(init),
        bias_init=nn.initializers.zeros,
        name=name,
    )


class MLP(nn.Module):
    """Plain MLP trunk: hidden layers with orthogonal(sqrt 2) init; [..., D] -> [..., hidden[-1]].
    `tie_streams` = (stream width, pairs): the first layer's kernel starts with the rows
    of each minus stream equal to its plus stream's (``tied_streams``)."""

    hidden: Sequence[int] = (256, 128, 64)
    activation: str = "tanh"
    prefix: str = "dense"
    tie_streams: tuple[int, int] | None = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation]
        for i, h in enumerate(self.hidden):
            tie = self.tie_streams if i == 0 else None
            wrap = None if tie is None else (lambda init: tied_streams(init, *tie))  # noqa: B023
            x = act(_dense(h, np.sqrt(2.0), f"{self.prefix}_{i}", wrap)(x))
        return x


def tied_streams(init, width: int, pairs: int):
    """Kernel initializer over gated features [plus_1, minus_1, ..., plus_k, minus_k, rest]
    (streams of `width` rows): `init`'s kernel with each minus stream's rows replaced by
    its plus stream's, so that at initialisation the layer's output does not depend on
    which gate of a pair is open."""

    def f(key, shape, dtype=jnp.float32):
        k = init(key, shape, dtype)
        n = 2 * pairs * width
        rows = k[:n].reshape(pairs, 2, width, shape[-1])
        rows = rows.at[:, 1].set(rows[:, 0])
        return k.at[:n].set(rows.reshape(n, shape[-1]))

    return f


class ActorCritic(nn.Module):
    """Separate actor and critic MLPs; obs [..., D] -> (logits [..., num_actions], value [...])."""

    num_actions: int
    hidden: Sequence[int] = (256, 128, 64)
    activation: str = "tanh"

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        obs = obs.astype(jnp.float32)
        pi = MLP(tuple(self.hidden), self.activation, "pi", name="actor")(obs)
        logits = _dense(self.num_actions, 0.01, "policy_head")(pi)
        vf = MLP(tuple(self.hidden), self.activation, "vf", name="critic")(obs)
        value = _dense(1, 1.0, "value_head")(vf)[..., 0]
        return logits, value


NUM_SIGNALS = 6  # (A, B, I values, A, B, I confidences) appended to the trustor's observation


class ABIGatedExtractor(nn.Module):
    """ABIGatedExtractorWithConf (B.3): obs [..., D + 6] -> features [..., 6 * 64 + 6].

    The last six numbers of the observation are the ABI signals (A, B, I values in
    [0, 1], then their confidences). A ReLU backbone encodes the rest into f
    (backbone[-1] = 64 numbers); six signed gates from A, B, I give the streams
    f*A+, f*A-, f*B+, f*B-, f*I+, f*I-, concatenated with the six raw signals.
    gating "binary": binary(v) = +1 if v > 0.5 else -1, g+ = ReLU(binary), g- = ReLU(-binary)
    (PAPER-NOTES); gating "continuous" (C.5): g+ = v, g- = 1 - v. gate_prior "plus"
    gates v = 0.5 exactly (the belief's prior, before any evidence) as +1 instead.
    `shared` (ours) also passes f itself, ungated, between the streams and the signals
    ([..., 7 * 64 + 6]): what the gated policies have in common can then be learned
    from every partner, and the gated streams carry only the differences.
    """

    backbone: Sequence[int] = (64, 64)
    gating: str = "binary"
    gate_prior: str = "minus"
    shared: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        obs = obs.astype(jnp.float32)
        x, sig = obs[..., :-NUM_SIGNALS], obs[..., -NUM_SIGNALS:]
        f = MLP(tuple(self.backbone), "relu", "backbone", name="backbone")(x)
        v = sig[..., :3]
        if self.gating == "binary":
            high = v >= 0.5 if self.gate_prior == "plus" else v > 0.5
            b = jnp.where(high, 1.0, -1.0)
            plus, minus = nn.relu(b), nn.relu(-b)
        else:
            plus, minus = v, 1.0 - v
        gates = jnp.stack([plus, minus], axis=-1).reshape(v.shape[:-1] + (6,))  # A+,A-,B+,..
        streams = (f[..., None, :] * gates[..., :, None]).reshape(f.shape[:-1] + (-1,))
        return jnp.concatenate([streams, f, sig] if self.shared else [streams, sig], axis=-1)


class ABIGatedActorCritic(nn.Module):
    """The TrustPOMDP network: the gated extractor, then separate policy and value MLPs
    (heads, [128, 64] in B.3) on its 390 features (the extractor is shared, as in SB3)."""

    num_actions: int
    heads: Sequence[int] = (128, 64)
    backbone: Sequence[int] = (64, 64)
    activation: str = "tanh"  # of the heads (SB3's default); the backbone is ReLU (B.3)
    gating: str = "binary"
    gate_prior: str = "minus"
    gate_init: str = "independent"  # "tied": the heads start blind to the gates (tied_streams)
    gate_shared: bool = False  # the heads also see the ungated features (ABIGatedExtractor)

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        feat = ABIGatedExtractor(tuple(self.backbone), self.gating, self.gate_prior,
                                 self.gate_shared, name="extractor")(obs)
        tie = (self.backbone[-1], 3) if self.gate_init == "tied" else None
        pi = MLP(tuple(self.heads), self.activation, "pi", tie, name="actor")(feat)
        logits = _dense(self.num_actions, 0.01, "policy_head")(pi)
        vf = MLP(tuple(self.heads), self.activation, "vf", tie, name="critic")(feat)
        value = _dense(1, 1.0, "value_head")(vf)[..., 0]
        return logits, value


class BackboneActorCritic(nn.Module):
    """The POMDP ablation's network: the gated network's ReLU backbone over the whole
    observation and the same policy and value heads, without ABI input or gates."""

    num_actions: int
    heads: Sequence[int] = (128, 64)
    backbone: Sequence[int] = (64, 64)
    activation: str = "tanh"

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        f = MLP(tuple(self.backbone), "relu", "backbone", name="backbone")(obs.astype(jnp.float32))
        pi = MLP(tuple(self.heads), self.activation, "pi", name="actor")(f)
        logits = _dense(self.num_actions, 0.01, "policy_head")(pi)
        vf = MLP(tuple(self.heads), self.activation, "vf", name="critic")(f)
        value = _dense(1, 1.0, "value_head")(vf)[..., 0]
        return logits, value


NETWORKS = ("mlp", "abi_gated", "abi_gated_continuous", "backbone_mlp")


def make_network(name: str, num_actions: int, hidden: Sequence[int], activation: str,
                 backbone: Sequence[int] = (64, 64), gate_prior: str = "minus",
                 gate_init: str = "independent", gate_shared: bool = False) -> nn.Module:
    """Build a registered network by name; `hidden` is the MLP trunk ("mlp") or the
    policy/value head sizes (the others, whose shared ReLU trunk is `backbone`);
    `gate_prior`: the binary gates a signal of exactly 0.5 opens (ABIGatedExtractor);
    `gate_init`: "tied" starts the gated heads' plus and minus streams equal;
    `gate_shared`: the gated heads also see the ungated backbone features."""
    if name == "mlp":
        return ActorCritic(num_actions=num_actions, hidden=tuple(hidden), activation=activation)
    if name in ("abi_gated", "abi_gated_continuous"):
        return ABIGatedActorCritic(num_actions, tuple(hidden), tuple(backbone), activation,
                                   "binary" if name == "abi_gated" else "continuous",
                                   gate_prior, gate_init, gate_shared)
    if name == "backbone_mlp":
        return BackboneActorCritic(num_actions, tuple(hidden), tuple(backbone), activation)
    raise ValueError(f"unknown network {name!r} (choose from {', '.join(NETWORKS)})")
