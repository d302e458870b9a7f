"""Policy/value networks (flax.linen). Each maps obs [..., obs_dim] -> (logits,
value)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.rl.grouped import grouped_matmul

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
    """Plain MLP trunk: hidden layers with orthogonal(sqrt 2) init; [..., D] -> [...,
    hidden[-1]]. `tie_streams` = (stream width, pairs): the first layer's kernel starts
    with the rows of each minus stream equal to its plus stream's (``tied_streams``)."""

    hidden: Sequence[int] = (256, 128, 64)
    activation: str = "tanh"
    prefix: str = "dense"
    tie_streams: tuple[int, int] | None = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation]
        for i, h in enumerate(self.hidden):
            tie = self.tie_streams if i == 0 else None
            # _dense calls wrap at once, in this iteration: bind this layer's tie
            wrap = (
                None
                if tie is None
                else (lambda init, tie=tie: tied_streams(init, *tie))
            )
            x = act(_dense(h, np.sqrt(2.0), f"{self.prefix}_{i}", wrap)(x))
        return x


def tie_kernel(k: jax.Array, width: int, pairs: int) -> jax.Array:
    """A first-layer kernel [..., in, out] over gated features with each minus
    stream's rows replaced by its plus stream's (tied_streams' transform)."""
    n = 2 * pairs * width
    rows = k[..., :n, :].reshape(k.shape[:-2] + (pairs, 2, width, k.shape[-1]))
    rows = rows.at[..., 1, :, :].set(rows[..., 0, :, :])
    return k.at[..., :n, :].set(rows.reshape(k.shape[:-2] + (n, k.shape[-1])))


def tie_gated_heads(variables, width: int, pairs: int = 3):
    """ABIGatedActorCritic variables (any leading axes) initialised "independent" made
    those of gate_init "tied" from the same key: the heads' first-layer kernels tied
    (tie_kernel); everything else unchanged. Bit for bit what the tied initialiser
    gives, since both draw the kernel from the same key first."""
    p = variables["params"]
    heads = {
        head: dict(
            p[head],
            **{
                first: dict(
                    p[head][first],
                    kernel=tie_kernel(p[head][first]["kernel"], width, pairs),
                )
            },
        )
        for head, first in (("actor", "pi_0"), ("critic", "vf_0"))
    }
    return dict(variables, params=dict(p, **heads))


def tied_streams(init, width: int, pairs: int):
    """Kernel initializer over gated features [plus_1, minus_1, ..., plus_k, minus_k,
    rest] (streams of `width` rows): `init`'s kernel with each minus stream's rows
    replaced by its plus stream's, so that at initialisation the layer's output does not
    depend on which gate of a pair is open."""

    def f(key, shape, dtype=jnp.float32):
        return tie_kernel(init(key, shape, dtype), width, pairs)

    return f


class ActorCritic(nn.Module):
    """Separate actor and critic MLPs; obs [..., D] -> (logits [..., num_actions], value
    [...])."""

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


# (A, B, I values, A, B, I confidences) appended to the trustor's observation
NUM_SIGNALS = 6


class ABIGatedExtractor(nn.Module):
    """ABIGatedExtractorWithConf (B.3): obs [..., D + 6] -> features [..., 6 * 64 + 6].

    The last six numbers of the observation are the ABI signals (A, B, I values in
    [0, 1], then their confidences). A ReLU backbone encodes the rest into f
    (backbone[-1] = 64 numbers); six signed gates from A, B, I give the streams
    f*A+, f*A-, f*B+, f*B-, f*I+, f*I-, concatenated with the six raw signals.
    gating "binary": binary(v) = +1 if v > 0.5 else -1, g+ = ReLU(binary), g- =
    ReLU(-binary) (PAPER-NOTES); gating "continuous" (C.5): g+ = v, g- = 1 - v.
    gate_prior "plus" gates v = 0.5 exactly (the belief's prior, before any evidence) as
    +1 instead. `shared` (ours) also passes f itself, ungated, between the streams and
    the signals ([..., 7 * 64 + 6]): what the gated policies have in common can then be
    learned from every partner, and the gated streams carry only the differences.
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
            b = jnp.where(gates_high(v, self.gate_prior), 1.0, -1.0)
            plus, minus = nn.relu(b), nn.relu(-b)
        else:
            plus, minus = v, 1.0 - v
        # A+,A-,B+,..
        gates = jnp.stack([plus, minus], axis=-1).reshape(v.shape[:-1] + (6,))
        streams = (f[..., None, :] * gates[..., :, None]).reshape(f.shape[:-1] + (-1,))
        return jnp.concatenate(
            [streams, f, sig] if self.shared else [streams, sig], axis=-1
        )


GATE_IMPLS = ("grouped", "factored", "copies")


class ABIGatedActorCritic(nn.Module):
    """The TrustPOMDP network: the gated extractor, then separate policy and value MLPs
    (heads, [128, 64] in B.3) on its 390 features (the extractor is shared, as in SB3).

    The parameters are those of the gated features fed to two MLPs (``impl`` "copies",
    the reference: it builds the 390 features and multiplies them by the heads' first
    kernels). The other ``impl``s compute the same function from the same parameters
    without the copies of f (``gated_heads_first_layer``): "grouped" (binary gates:
    one combined kernel per gate configuration, rows grouped by configuration;
    continuous gates fall back to "factored") and "factored" (f times the sum of the
    minus kernels, plus each value times f times its plus-minus difference).
    """

    num_actions: int
    heads: Sequence[int] = (128, 64)
    backbone: Sequence[int] = (64, 64)
    activation: str = "tanh"  # of the heads (SB3's default); the backbone is ReLU (B.3)
    gating: str = "binary"
    gate_prior: str = "minus"
    # "tied": the heads start blind to the gates (tied_streams)
    gate_init: str = "independent"
    # the heads also see the ungated features (ABIGatedExtractor)
    gate_shared: bool = False
    impl: str = "grouped"  # GATE_IMPLS: how the heads' first layer is computed

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        if self.impl not in GATE_IMPLS:
            raise ValueError(
                f"unknown gate impl {self.impl!r} (choose from {', '.join(GATE_IMPLS)})"
            )
        if self.impl != "copies" and not self.is_initializing():
            return _gated_apply(self, self.variables["params"], obs)
        feat = ABIGatedExtractor(
            tuple(self.backbone),
            self.gating,
            self.gate_prior,
            self.gate_shared,
            name="extractor",
        )(obs)
        tie = (self.backbone[-1], 3) if self.gate_init == "tied" else None
        pi = MLP(tuple(self.heads), self.activation, "pi", tie, name="actor")(feat)
        logits = _dense(self.num_actions, 0.01, "policy_head")(pi)
        vf = MLP(tuple(self.heads), self.activation, "vf", tie, name="critic")(feat)
        value = _dense(1, 1.0, "value_head")(vf)[..., 0]
        return logits, value


def _mlp_apply(layers, x, act):
    for layer in layers:
        x = act(x @ layer["kernel"] + layer["bias"])
    return x


def _gated_apply(net: ABIGatedActorCritic, p, obs: jax.Array):
    """ABIGatedActorCritic's function from its parameters `p`, without the gated copies
    (the heads' first layer by gated_heads_first_layer)."""
    obs = obs.astype(jnp.float32)
    lead = obs.shape[:-1]
    obs = obs.reshape((-1, obs.shape[-1]))
    x, sig = obs[:, :-NUM_SIGNALS], obs[:, -NUM_SIGNALS:]
    bb = p["extractor"]["backbone"]
    f = _mlp_apply([bb[f"backbone_{i}"] for i in range(len(net.backbone))], x, nn.relu)
    actor, critic = p["actor"], p["critic"]
    kernels = [actor["pi_0"]["kernel"], critic["vf_0"]["kernel"]]
    biases = [actor["pi_0"]["bias"], critic["vf_0"]["bias"]]
    act = ACTIVATIONS[net.activation]
    h, rest = net.heads[0], range(1, len(net.heads))
    ph, vh = p["policy_head"], p["value_head"]

    def heads(first):  # first-layer pre-activations [M, 2h] -> [M, num_actions + 1]
        pi = _mlp_apply([actor[f"pi_{i}"] for i in rest], act(first[:, :h]), act)
        vf = _mlp_apply([critic[f"vf_{i}"] for i in rest], act(first[:, h:]), act)
        return jnp.concatenate(
            [pi @ ph["kernel"] + ph["bias"], vf @ vh["kernel"] + vh["bias"]], axis=-1
        )

    out = heads(
        gated_heads_first_layer(
            f,
            sig,
            kernels,
            biases,
            net.gating,
            net.gate_prior,
            net.gate_shared,
            "factored" if net.impl == "factored" else "grouped",
        )
    )
    return out[:, :-1].reshape(lead + (-1,)), out[:, -1].reshape(lead)


# the 8 binary gate configurations: row c is (A, B, I) high (bit 2, 1, 0 of c)
_CONFIGS = np.array([[(c >> (2 - d)) & 1 for d in range(3)] for c in range(8)], bool)


def gates_high(values, gate_prior: str = "minus"):
    """Which binary gates are high (bool, the shape of `values`): above 0.5, or from
    0.5 on with gate_prior "plus" (ABIGatedExtractor)."""
    return values >= 0.5 if gate_prior == "plus" else values > 0.5


def gate_configs(values, gate_prior: str = "minus"):
    """The binary gate configuration (0-7, A B I high as bits 2 1 0) of belief values
    [N, 3]."""
    high = gates_high(values, gate_prior).astype(jnp.int32)
    return (high * jnp.array([4, 2, 1], jnp.int32)).sum(-1)


def split_gated_kernels(kernels, biases, width: int, shared: bool):
    """Dense layers over the gated features (kernels [R, H_i], concatenated along H):
    (streams [3, 2, F, H]: per dimension its plus and minus rows, the shared rows
    [F, H] or None, the signals' rows [6, H], the bias [H])."""
    w = jnp.concatenate(kernels, axis=-1)
    streams = w[: 6 * width].reshape(3, 2, width, w.shape[-1])
    w_f = w[6 * width : 7 * width] if shared else None
    w_sig = w[7 * width :] if shared else w[6 * width :]
    return streams, w_f, w_sig, jnp.concatenate(biases, axis=-1)


def config_kernels(streams, w_f=None):
    """[8, F, H]: for each binary gate configuration the sum of its open streams'
    kernels (plus the shared rows): f times it is the gated features' layer."""
    # static slices (their gradient adds, where a gather's would scatter)
    k = jnp.stack(
        [
            sum(streams[d, 0 if high else 1] for d, high in enumerate(row))
            for row in _CONFIGS
        ]
    )
    return k if w_f is None else k + w_f


def gated_heads_first_layer(
    f,
    sig,
    kernels,
    biases,
    gating: str = "binary",
    gate_prior: str = "minus",
    shared: bool = False,
    impl: str = "grouped",
    tile: int | None = None,
):
    """The pre-activations [N, sum H] of dense layers (kernels [R, H], biases [H],
    concatenated along H) over the gated features of ABIGatedExtractor, from the
    backbone features f [N, F] and the signals sig [N, 6], without building them.

    Rows of each kernel: the streams A+, A-, B+, B-, I+, I- (F each), with `shared` f
    itself (F), then the six signals. A pair (plus, minus) of a dimension contributes
    f (g+ W+ + g- W-). Binary gates are (1, 0) or (0, 1): per gate configuration c
    the layer is f K_c (config_kernels), so "grouped" runs one matrix product per
    configuration (grouped_matmul). Continuous gates are (v, 1 - v): f W- +
    v f (W+ - W-), one product of f with the minus sum and the three differences
    (F x 4H: "factored", also possible for binary gates with v in {0, 1}).
    """
    streams, w_f, w_sig, b = split_gated_kernels(kernels, biases, f.shape[-1], shared)
    out = sig @ w_sig + b
    if gating == "binary":
        if impl == "grouped":
            code = gate_configs(sig[:, :3], gate_prior)
            return out + grouped_matmul(f, code, config_kernels(streams, w_f), tile)
        v = gates_high(sig[:, :3], gate_prior).astype(f.dtype)
    else:
        v = sig[:, :3]
    base = streams[:, 1].sum(0)
    if shared:
        base = base + w_f
    m = jnp.concatenate([base[None], streams[:, 0] - streams[:, 1]])  # [4, F, H]
    width = f.shape[-1]
    y = (f @ jnp.moveaxis(m, 0, 1).reshape(width, -1)).reshape(f.shape[0], 4, -1)
    return out + y[:, 0] + jnp.einsum("nd,ndh->nh", v, y[:, 1:])


class BackboneActorCritic(nn.Module):
    """The POMDP ablation's network: the gated network's ReLU backbone over the whole
    observation and the same policy and value heads, without ABI input or gates."""

    num_actions: int
    heads: Sequence[int] = (128, 64)
    backbone: Sequence[int] = (64, 64)
    activation: str = "tanh"

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        f = MLP(tuple(self.backbone), "relu", "backbone", name="backbone")(
            obs.astype(jnp.float32)
        )
        pi = MLP(tuple(self.heads), self.activation, "pi", name="actor")(f)
        logits = _dense(self.num_actions, 0.01, "policy_head")(pi)
        vf = MLP(tuple(self.heads), self.activation, "vf", name="critic")(f)
        value = _dense(1, 1.0, "value_head")(vf)[..., 0]
        return logits, value


NETWORKS = ("mlp", "abi_gated", "abi_gated_continuous", "backbone_mlp")


def make_network(
    name: str,
    num_actions: int,
    hidden: Sequence[int],
    activation: str,
    backbone: Sequence[int] = (64, 64),
    gate_prior: str = "minus",
    gate_init: str = "independent",
    gate_shared: bool = False,
    gate_impl: str = "grouped",
) -> nn.Module:
    """Build a registered network by name; `hidden` is the MLP trunk ("mlp") or the
    policy/value head sizes (the others, whose shared ReLU trunk is `backbone`);
    `gate_prior`: the binary gates a signal of exactly 0.5 opens (ABIGatedExtractor);
    `gate_init`: "tied" starts the gated heads' plus and minus streams equal;
    `gate_shared`: the gated heads also see the ungated backbone features;
    `gate_impl`: how the gated heads' first layer is computed (GATE_IMPLS, the same
    function of the same parameters)."""
    if name == "mlp":
        return ActorCritic(
            num_actions=num_actions, hidden=tuple(hidden), activation=activation
        )
    if name in ("abi_gated", "abi_gated_continuous"):
        return ABIGatedActorCritic(
            num_actions,
            tuple(hidden),
            tuple(backbone),
            activation,
            "binary" if name == "abi_gated" else "continuous",
            gate_prior,
            gate_init,
            gate_shared,
            gate_impl,
        )
    if name == "backbone_mlp":
        return BackboneActorCritic(
            num_actions, tuple(hidden), tuple(backbone), activation
        )
    raise ValueError(f"unknown network {name!r} (choose from {', '.join(NETWORKS)})")
