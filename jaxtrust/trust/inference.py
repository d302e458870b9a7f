"""Stage 'inference': the inference model (trust/model.py) trained by Eq. 5 on the
trustee population's behaviour (trust/inference_data.py), checkpointed and resumable."""

from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxtrust.kitchen.observations import PARTNER_FEATURES
from jaxtrust.rl import checkpoint
from jaxtrust.rl.runner import (
    Built,
    Program,
    Stage,
    StageError,
    digest,
    train_stage,
)
from jaxtrust.trust import inference_data, inference_report, population, trustees
from jaxtrust.trust.config import InferenceConfig
from jaxtrust.trust.model import (
    MODEL_DIR,
    VARIANTS,
    apply,
    beta_loss,
    init_params,
    sigmoid_loss,
)

STAGE = MODEL_DIR  # the stage writes models/inference, which model.load reads


class TrainCarry(NamedTuple):
    """Both variants' parameters and Adam states (dicts keyed by variant), and the
    key."""

    params: dict
    opt: dict
    key: jax.Array


def _optimizer(icfg):
    return optax.adam(icfg.lr)


def make_chunk(icfg: InferenceConfig, n: int, features: int = PARTNER_FEATURES):
    """(init(key) -> TrainCarry, chunk(carry, data) -> (carry, metrics [U])) for n
    snapshots of rows of `features` numbers."""
    tx = _optimizer(icfg)
    mb = min(icfg.minibatch, n)
    nb = n // mb
    losses = {"beta": beta_loss, "sigmoid": sigmoid_loss}

    def init(key):
        k_b, k_s, key = jax.random.split(key, 3)
        params = {
            "beta": init_params(k_b, icfg, "beta", features),
            "sigmoid": init_params(k_s, icfg, "sigmoid", features),
        }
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
        finite = jnp.all(
            jnp.stack([jnp.isfinite(x).all() for x in jax.tree.leaves(new_p)])
        )
        m["finite"] = (
            finite & jnp.isfinite(m["loss_beta"]) & jnp.isfinite(m["loss_sigmoid"])
        )
        return (new_p, new_o), m

    def epoch(carry, _, data):
        key, k = jax.random.split(carry.key)
        order = jax.random.permutation(k, n)[: nb * mb].reshape(nb, mb)
        (params, opt), m = jax.lax.scan(
            lambda c, i: minibatch(c, i, data), (carry.params, carry.opt), order
        )
        return TrainCarry(params, opt, key), m

    def chunk(carry, data):
        carry, m = jax.lax.scan(
            lambda c, _: epoch(c, _, data), carry, None, length=icfg.epochs_per_chunk
        )
        return carry, jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:]), m)

    return init, chunk, nb * mb


@functools.lru_cache(maxsize=4)
def _compiled(icfg: InferenceConfig, n: int, features: int = PARTNER_FEATURES):
    init, chunk, per_epoch = make_chunk(icfg, n, features)
    return jax.jit(init), jax.jit(chunk), per_epoch


def _stage_key(cfg):
    return population.replicate_key(
        cfg, jax.random.fold_in(jax.random.key(cfg.seed), 4)
    )


def collect(cfg, run_dir: Path, split: str):
    """(Rollouts, Dataset, record) of one split from the run's trained trustees."""
    icfg = cfg.inference
    episodes = icfg.train_episodes if split == "train" else icfg.eval_episodes
    ro = inference_data.rollouts(
        cfg, trustees.load_pairs(cfg, run_dir), episodes, split
    )
    data, record = inference_data.dataset(
        ro,
        icfg,
        inference_data.labels(cfg.trustee),
        inference_data.names(cfg.trustee),
    )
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
    return Program(
        lambda: jinit(_stage_key(cfg)),
        lambda c: jchunk(c, jdata),
        icfg.epochs // icfg.epochs_per_chunk,
        icfg.epochs_per_chunk * per_epoch,
    )


def describe(metrics):
    """Metrics row and progress text of the inference stage."""
    row = {
        k: [round(float(x), 4) for x in np.atleast_1d(np.asarray(v).mean(0))]
        for k, v in metrics.items()
        if k != "finite"
    }
    extra = (
        f"loss beta {row['loss_beta'][0]:.3f} sigmoid {row['loss_sigmoid'][0]:.3f}  "
        "bce A,B,I " + ",".join(f"{x:.3f}" for x in row["bce_beta"])
    )
    return row, extra


def _build(cfg, run_dir: Path, resume: bool, log=print) -> Built:
    """Collect the training snapshots from the trained trustees; the program on them."""
    t0 = time.perf_counter()
    _, data, record = collect(cfg, run_dir, "train")
    log(
        f"[{STAGE}] {record['snapshots']} training snapshots from "
        f"{record['env_steps']:,} "
        f"env steps ({time.perf_counter() - t0:.1f}s)"
    )
    return Built(build(cfg, data), describe, (t0, record))


def save_model(run_dir: Path, params) -> None:
    """Write both variants' parameters to models/inference (replacing a copy that a
    resumed, finished run wrote: the carry is the same)."""
    checkpoint.save_model(str(run_dir / "models" / STAGE), params)


def _save(cfg, run_dir: Path, carry, context, summary) -> dict:
    """Save both variants; score them on held-out data."""
    t0, record = context
    save_model(run_dir, carry.params)
    result = inference_report.eval_model(cfg, run_dir, carry.params)
    return dict(
        wall_s=round(time.perf_counter() - t0, 3),
        snapshots=record,
        eval_snapshots=result["data"],
        heldout=result["metrics"],
        final_losses={
            k: v
            for k, v in summary["last_metrics"].items()
            if k.startswith(("loss", "bce", "kl"))
        },
        digest=digest(carry.params),
    )


SPEC = Stage(
    STAGE,
    _build,
    _save,
    needs=("trustees",),
    reads=("layout", "seed", "population", "kitchen", "trustee", "inference"),
)


def train(cfg, run_dir: Path, resume: bool, log=print) -> dict:
    """Collect snapshots, train both variants, save them, score them on held-out
    data."""
    return train_stage(SPEC, cfg, run_dir, resume, log)


def report(cfg, run_dir: Path, population=None, source=None) -> tuple[dict, str]:
    """(held-out report dict, markdown) for eval.py --inference (inference_report);
    `population`, `source` as inference_report.eval_model's."""
    res = inference_report.eval_model(
        cfg, run_dir, population=population, source=source
    )
    return res, inference_report.markdown(res)
