"""Stage 'inference': the Beta ABI inference model (4.3, 4.4, B.3), its training by
Eq. 5, and its online use by the trustor with the smoothing of Eq. 6.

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
import shutil
from pathlib import Path
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.custom_batching import custom_vmap
from jax.scipy.special import betaln, digamma

from . import checkpoint, inference_data
from .config import InferenceConfig
from .observations import PARTNER_FEATURES
from .runner import StageError, digest, run_stage

STAGE = "inference"
VARIANTS = ("beta", "sigmoid")
DIMS = ("A", "B", "I")
_NEG = -1e9  # masked attention logit: exp() underflows to exactly 0 beside any real row


def _masked_softmax(logits, mask):
    return jax.nn.softmax(jnp.where(mask, logits, _NEG), axis=-1)


class EncoderLayer(nn.Module):
    """Post-norm Transformer encoder layer, ReLU, no dropout: h [T, H], keys [T] -> [T, H]."""

    hidden: int
    heads: int
    ff: int

    @nn.compact
    def __call__(self, h, keys):
        t, dh = h.shape[0], self.hidden // self.heads
        q, k, v = nn.Dense(3 * self.hidden, name="in_proj")(h).reshape(
            t, 3, self.heads, dh).transpose(1, 0, 2, 3)
        w = _masked_softmax(jnp.einsum("qhd,khd->hqk", q, k) / np.sqrt(dh), keys[None, None])
        att = jnp.einsum("hqk,khd->qhd", w, v).reshape(t, self.hidden)
        h = nn.LayerNorm(epsilon=1e-5, name="norm1")(h + nn.Dense(self.hidden,
                                                                   name="out_proj")(att))
        f = nn.Dense(self.hidden, name="linear2")(nn.relu(nn.Dense(self.ff, name="linear1")(h)))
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
        encoder = EncoderLayer(self.hidden, self.heads, self.ff, name="encoder")  # shared
        v = self.param("pool", nn.initializers.normal(self.hidden ** -0.5), (self.hidden,))
        shared = None if self.window_in_encoder else encoder(h0, valid)
        encoded, pooled = {}, []
        for k in self.windows:
            if k not in encoded:  # rows older than k are masked: leave them out altogether
                encoded[k] = encoder(h0[t - k:], valid[t - k:]) if shared is None \
                    else shared[t - k:]
            w = _masked_softmax(encoded[k] @ v, valid[t - k:])  # [k]
            pooled.append(w @ encoded[k])
        # per-dimension heads: parameters stacked on a leading axis of 3 (A, B, I)
        dense = nn.vmap(nn.Dense, variable_axes={"params": 0}, split_rngs={"params": True})
        z = nn.relu(dense(self.head_hidden, name="heads")(jnp.stack(pooled)))
        return dense(self.outputs, name="outputs")(z)


def make_model(icfg: InferenceConfig, variant: str = "beta") -> TrustModel:
    """The flax module of a variant ('beta' or 'sigmoid')."""
    return TrustModel(icfg.hidden, icfg.heads, icfg.ff, icfg.head_hidden, icfg.windows,
                      2 if variant == "beta" else 1, icfg.window_in_encoder)


def init_params(key, icfg: InferenceConfig, variant: str = "beta",
                features: int = PARTNER_FEATURES):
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
    """KL(Beta(a, b) || Beta(1, 1)) = -entropy of Beta(a, b) (the uniform density is 1)."""
    return (-betaln(a, b) + (a - 1) * digamma(a) + (b - 1) * digamma(b)
            + (2 - a - b) * digamma(a + b))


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


# ---- online belief (Eq. 6) --------------------------------------------------------------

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
    return Belief(jnp.zeros((icfg.window, features), jnp.float32),
                  jnp.zeros(icfg.window, bool), prior, prior)


def reset_belief(belief: Belief, done, icfg: InferenceConfig) -> Belief:
    """init_belief where `done` (an episode ended), else belief unchanged."""
    fresh = init_belief(icfg, belief.history.shape[-1])
    return jax.tree.map(lambda f, b: jnp.where(done, f, b), fresh, belief)


def smooth(alpha, beta, mu, kappa, rho: float):
    """Eq. 6: alpha <- rho alpha + kappa mu, beta <- rho beta + kappa (1 - mu)."""
    return rho * alpha + kappa * mu, rho * beta + kappa * (1 - mu)


def evidence(model_params, history, valid, icfg: InferenceConfig, variant: str = "beta"):
    """(mu [3], kappa [3]) of one snapshot: kappa = min(S_model, kappa_max); the sigmoid
    variant, which has no S, takes kappa_max."""
    p, s = predict(model_params, history, valid, icfg, variant)
    kappa = jnp.minimum(s, icfg.kappa_max) if variant == "beta" else jnp.full(3, icfg.kappa_max)
    return p, kappa


def signals_of(belief: Belief, icfg: InferenceConfig | None = None) -> jax.Array:
    """float32 [6] (A, B, I values, A, B, I confidences) of a belief.

    value = alpha / (alpha + beta); confidence = E / (E + conf_s0) with E = max(S - 2 prior,
    0) the evidence gathered beyond the prior (0 before any put-down, towards 1 as
    evidence grows). icfg defaults to InferenceConfig(); pass the run's to honour its
    prior and conf_s0.
    """
    icfg = icfg or InferenceConfig()
    s = belief.alpha + belief.beta
    e = jnp.maximum(s - 2 * icfg.prior, 0.0)
    return jnp.concatenate([belief.alpha / s, e / (e + icfg.conf_s0)]).astype(jnp.float32)


def belief_step(model_params, belief: Belief, feat6, put_down, icfg: InferenceConfig,
                variant: str = "beta"):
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
    return (jnp.concatenate([belief.history[..., 1:, :], f[..., None, :]], axis=-2),
            jnp.concatenate([belief.valid[..., 1:], jnp.ones(belief.valid.shape[:-1] + (1,),
                                                             bool)], axis=-1))


def step_one(model_params, belief: Belief, feat6, put_down, icfg, variant: str = "beta"):
    """belief_step for one env without the custom vmap rule (vmapped, the model runs for
    every env: the reference the sparse rule is tested and measured against)."""
    history, valid = _push(belief, feat6)

    def update(_):
        mu, kappa = evidence(model_params, history, valid, icfg, variant)
        return smooth(belief.alpha, belief.beta, mu, kappa, icfg.rho)

    alpha, beta = jax.lax.cond(put_down, update, lambda _: (belief.alpha, belief.beta), None)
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
        return (todo.at[idx].set(False, mode="drop"), alpha.at[idx].set(a, mode="drop"),
                beta.at[idx].set(bb, mode="drop"))

    _, alpha, beta = jax.lax.while_loop(lambda c: c[0].any(), body,
                                        (put, beliefs.alpha, beliefs.beta))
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
                model_params, belief, feat6, put_down)
        else:
            def full(x, batched):
                return x if batched else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))

            belief = jax.tree.map(full, belief, belief_b)
            out = _step_many(model_params, belief, full(feat6, feat_b), full(put_down, put_b),
                             icfg, variant)
        return out, jax.tree.map(lambda _: True, out)

    return step


# ---- training stage ----------------------------------------------------------------------

class TrainCarry(NamedTuple):
    """Both variants' parameters and Adam states (dicts keyed by variant), and the key."""

    params: dict
    opt: dict
    key: jax.Array


def _optimizer(icfg):
    return optax.adam(icfg.lr)


def make_chunk(icfg: InferenceConfig, n: int, features: int = PARTNER_FEATURES):
    """(init(key) -> TrainCarry, chunk(carry, data) -> (carry, metrics [U])) for n snapshots
    of rows of `features` numbers."""
    tx = _optimizer(icfg)
    mb = min(icfg.minibatch, n)
    nb = n // mb
    losses = {"beta": beta_loss, "sigmoid": sigmoid_loss}

    def init(key):
        k_b, k_s, key = jax.random.split(key, 3)
        params = {"beta": init_params(k_b, icfg, "beta", features),
                  "sigmoid": init_params(k_s, icfg, "sigmoid", features)}
        return TrainCarry(params, {v: tx.init(params[v]) for v in VARIANTS}, key)

    def minibatch(carry, idx, data):
        params, opt = carry
        x, valid, y = data.x[idx], data.valid[idx], data.y[idx]
        new_p, new_o, m = {}, {}, {}
        for v in VARIANTS:
            def loss_fn(p, v=v):
                return losses[v](apply(p, x, valid, icfg, v), y, icfg)

            (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params[v])
            upd, new_o[v] = tx.update(grads, opt[v], params[v])
            new_p[v] = optax.apply_updates(params[v], upd)
            m[f"loss_{v}"] = loss
            if v == "beta":
                m["bce_beta"], m["kl_beta"] = aux
            else:
                m["bce_sigmoid"] = aux
        finite = jnp.all(jnp.stack([jnp.isfinite(x).all() for x in jax.tree.leaves(new_p)]))
        m["finite"] = finite & jnp.isfinite(m["loss_beta"]) & jnp.isfinite(m["loss_sigmoid"])
        return (new_p, new_o), m

    def epoch(carry, _, data):
        key, k = jax.random.split(carry.key)
        order = jax.random.permutation(k, n)[: nb * mb].reshape(nb, mb)
        (params, opt), m = jax.lax.scan(lambda c, i: minibatch(c, i, data),
                                        (carry.params, carry.opt), order)
        return TrainCarry(params, opt, key), m

    def chunk(carry, data):
        carry, m = jax.lax.scan(lambda c, _: epoch(c, _, data), carry, None,
                                length=icfg.epochs_per_chunk)
        return carry, jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:]), m)

    return init, chunk, nb * mb


@functools.lru_cache(maxsize=4)
def _compiled(icfg: InferenceConfig, n: int, features: int = PARTNER_FEATURES):
    init, chunk, per_epoch = make_chunk(icfg, n, features)
    return jax.jit(init), jax.jit(chunk), per_epoch


def _stage_key(cfg):
    return jax.random.fold_in(jax.random.key(cfg.seed), 4)


def collect(cfg, run_dir: Path, split: str):
    """(Rollouts, Dataset, record) of one split from the run's trained trustees."""
    from . import trustees

    icfg = cfg.inference
    episodes = icfg.train_episodes if split == "train" else icfg.eval_episodes
    ro = inference_data.rollouts(cfg, trustees.load_pairs(cfg, run_dir), episodes, split)
    data, record = inference_data.dataset(ro, icfg)
    return ro, data, record


def build(cfg, data: inference_data.Dataset):
    """(init, chunk, num_chunks, snapshots per chunk) of the stage on a dataset (of any
    feature width: the model is built for data.x's last axis)."""
    icfg = cfg.inference
    n = len(data.y)
    if n == 0:
        raise StageError(f"[{STAGE}] no snapshots: the trustees never put an item down")
    jinit, jchunk, per_epoch = _compiled(icfg, n, int(data.x.shape[-1]))
    jdata = jax.tree.map(jnp.asarray, data)
    return (lambda: jinit(_stage_key(cfg))), (lambda c: jchunk(c, jdata)), \
        icfg.epochs // icfg.epochs_per_chunk, icfg.epochs_per_chunk * per_epoch


def _describe(metrics):
    row = {k: [round(float(x), 4) for x in np.atleast_1d(np.asarray(v).mean(0))]
           for k, v in metrics.items() if k != "finite"}
    extra = (f"loss beta {row['loss_beta'][0]:.3f} sigmoid {row['loss_sigmoid'][0]:.3f}  "
             "bce A,B,I " + ",".join(f"{x:.3f}" for x in row["bce_beta"]))
    return row, extra


def train(cfg, run_dir: Path, resume: bool, log=print) -> dict:
    """Collect snapshots, train both variants, save them, score them on held-out data."""
    import time

    t0 = time.perf_counter()
    _, data, record = collect(cfg, run_dir, "train")
    log(f"[{STAGE}] {record['snapshots']} training snapshots from {record['env_steps']:,} "
        f"env steps ({time.perf_counter() - t0:.1f}s)")
    init, chunk, num_chunks, steps = build(cfg, data)
    carry, summary = run_stage(run_dir, STAGE, init, chunk, num_chunks, steps, resume,
                               _describe, log)
    model_dir = run_dir / "models" / STAGE
    if model_dir.exists():  # a resumed run that had finished: the carry is the same
        shutil.rmtree(model_dir)
    checkpoint.save(str(model_dir), 0, carry.params)
    from .inference_report import eval_model

    result = eval_model(cfg, run_dir, carry.params)
    summary.update(wall_s=round(time.perf_counter() - t0, 3), snapshots=record,
                   eval_snapshots=result["data"], heldout=result["metrics"],
                   final_losses={k: v for k, v in summary["last_metrics"].items()
                                 if k.startswith(("loss", "bce", "kl"))},
                   digest=digest(carry.params))
    return summary


def load(cfg, run_dir: Path, variant: str = "beta", features: int = PARTNER_FEATURES):
    """Trained parameters of one variant ('beta', what the trustor uses, or 'sigmoid')."""
    like = jax.eval_shape(lambda: {v: init_params(jax.random.key(0), cfg.inference, v,
                                                  features) for v in VARIANTS})
    like = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), like)
    return checkpoint.restore(str(run_dir / "models" / STAGE), 0, like)[variant]


def report(cfg, run_dir: Path) -> tuple[dict, str]:
    """(held-out report dict, markdown) for eval.py --inference (inference_report)."""
    from . import inference_report

    res = inference_report.eval_model(cfg, run_dir)
    return res, inference_report.markdown(res)
