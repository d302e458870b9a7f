"""Stage 'inference' of the coin game: the kitchen's Beta ABI model (inference.py, B.3,
Eq. 5) trained on labelled histories of the eight coin partners.

Data: every member plays ``inference.train_episodes`` streams of
``partner_switch_episodes`` (5) episodes in a row, the time a partner stays in co-play,
beside the scripted ego of partner training (its mode drawn per round: own coin 0.6,
steal 0.2, random 0.2, with 10% random actions), so that the histories cover egos of
several kinds. The partner's feature row (its cell, its BFS moves to its own and to
the ego's coin; 4 numbers) is kept at every step. The belief updates at every step,
so every step gives a snapshot: the last ``window`` (10, D.3) rows up to it, rows
before the stream's start padded (``valid`` False); rows may span an episode end, as
in co-play. Labels: the member's (A, B, I). Held-out streams use other rollout keys.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.coins import population, stage
from jaxtrust.rl.runner import Built, Stage, digest, train_stage
from jaxtrust.trust import belief as online_belief
from jaxtrust.trust import inference, inference_data
from jaxtrust.trust import model as trust_model
from jaxtrust.trust.inference_report import binary_metrics

STAGE = inference.STAGE  # "inference": the same stage name and model directory


def labels(cfg) -> np.ndarray:
    """float32 [8, 3]: each member's (A, B, I)."""
    return np.array([m.label for m in stage.members(cfg)], np.float32)


def names(cfg) -> list[str]:
    return [m.name for m in stage.members(cfg)]


def stream_steps(cfg) -> int:
    """Steps of one stream: partner_switch_episodes episodes of all rounds."""
    return stage.stream_steps(cfg.coins)


def rollouts(cfg, pop, streams: int, split: str) -> inference_data.Rollouts:
    """feats float32 [8, streams, L, 4] (the partner's rows) and update flags (all
    True)."""
    key = jax.random.fold_in(
        jax.random.key(cfg.seed), 7919 + inference_data.SPLITS[split]
    )
    keys = jax.random.split(key, (len(stage.members(cfg)), streams))
    feats = _rollout_fn(cfg.coins, stream_steps(cfg))(pop, keys)
    return inference_data.Rollouts(feats, jnp.ones(feats.shape[:-1], bool))


@functools.lru_cache(maxsize=4)
def _rollout_fn(c, steps: int):
    row = stage.belief_row(c)

    def stream(pop, m, key):
        return population.ego_episode(c, pop, m, key, steps, lambda s, i, e, a: row(i))

    run = jax.vmap(jax.vmap(stream, in_axes=(None, None, 0)), in_axes=(None, 0, 0))
    return jax.jit(lambda pop, keys: run(pop, jnp.arange(keys.shape[0]), keys))


def collect(cfg, pop, split: str):
    """(Rollouts, Dataset, record) of one split."""
    icfg = cfg.inference
    streams = icfg.train_episodes if split == "train" else icfg.eval_episodes
    ro = rollouts(cfg, pop, streams, split)
    data, record = inference_data.dataset(ro, icfg, labels(cfg), names(cfg))
    return ro, data, record


def load(cfg, run_dir: Path, variant: str = "beta"):
    """The trained model of a coin run (rows of coins.belief_features numbers)."""
    return trust_model.load(cfg, run_dir, variant, features=cfg.coins.belief_features)


@functools.lru_cache(maxsize=4)
def _online_fn(icfg, features: int):
    def stream(params, feats):
        def body(b, f):
            return online_belief.belief_step(params, b, f, jnp.bool_(True), icfg)

        b0 = online_belief.init_belief(icfg, features)
        return jax.lax.scan(body, b0, feats)[1][-1]  # signals after the last step

    return jax.jit(jax.vmap(jax.vmap(stream, in_axes=(None, 0)), in_axes=(None, 0)))


def heldout(cfg, pop, params: dict) -> dict:
    """Held-out metrics: per dimension and variant (accuracy, AUC, Brier, ECE) over
    every step's snapshot; per member the mean p (Beta) and the smoothed belief (Eq. 6)
    at the end of a stream."""
    icfg = cfg.inference
    ro, data, record = collect(cfg, pop, "eval")
    metrics, preds = {}, {}
    for v in trust_model.VARIANTS:
        p = np.asarray(trust_model.predict(params[v], data.x, data.valid, icfg, v)[0])
        preds[v] = p
        metrics[v] = {
            d: binary_metrics(p[:, j], data.y[:, j])
            for j, d in enumerate(trust_model.DIMS)
        }
    final = np.asarray(_online_fn(icfg, ro.feats.shape[-1])(params["beta"], ro.feats))
    members = []
    for k, name in enumerate(names(cfg)):
        sel = data.member == k
        p = preds["beta"][sel]
        members.append(
            {
                "name": name,
                "label_ABI": labels(cfg)[k].astype(int).tolist(),
                "snapshots": int(sel.sum()),
                "accuracy": [
                    round(float(((p[:, j] > 0.5) == (data.y[sel, j] > 0.5)).mean()), 3)
                    for j in range(3)
                ],
                "mean_p": [round(float(p[:, j].mean()), 3) for j in range(3)],
                "belief_end": [round(float(x), 3) for x in final[k].mean(0)[:3]],
                "confidence_end": [round(float(x), 3) for x in final[k].mean(0)[3:]],
            }
        )
    return {
        "data": {
            "snapshots": record["snapshots"],
            "streams_per_member": record["episodes_per_member"],
            "env_steps": record["env_steps"],
        },
        "metrics": metrics,
        "members": members,
    }


def heldout_table(res: dict) -> str:
    """Markdown: per member, the Beta model's accuracy and mean p, the belief at the end
    of a five-episode stream."""
    out = [
        "| member | A,B,I | acc A,B,I | mean p A,B,I | belief after 5 episodes A,B,I |",
        "|---|---|---|---|---|",
    ]
    for m in res["members"]:
        out.append(
            f"| {m['name']} | {','.join(map(str, m['label_ABI']))} | "
            + " | ".join(
                ", ".join(f"{x:.2f}" for x in m[k])
                for k in ("accuracy", "mean_p", "belief_end")
            )
            + " |"
        )
    return "\n".join(out)


def _build(cfg, run_dir: Path, resume: bool, log=print) -> Built:
    """Collect the partners' training snapshots; the inference program on them."""
    t0 = time.perf_counter()
    pop = stage.load_partners(cfg, Path(run_dir))
    _, data, record = collect(cfg, pop, "train")
    log(
        f"[{STAGE}] {record['snapshots']} training snapshots from "
        f"{record['env_steps']:,} "
        f"env steps ({time.perf_counter() - t0:.1f}s)"
    )
    return Built(inference.build(cfg, data), inference.describe, (t0, pop, record, log))


def _save(cfg, run_dir: Path, carry, context, summary) -> dict:
    """Save both variants; score them on held-out streams."""
    t0, pop, record, log = context
    inference.save_model(Path(run_dir), carry.params)
    res = heldout(cfg, pop, carry.params)
    log(
        f"[{STAGE}] held out (beta): accuracy A,B,I "
        + ", ".join(
            f"{res['metrics']['beta'][d].get('accuracy', float('nan')):.3f}"
            for d in trust_model.DIMS
        )
    )
    return dict(
        wall_s=round(time.perf_counter() - t0, 3),
        snapshots=record["snapshots"],
        label_share_high=record["label_share_high"],
        heldout=res,
        digest=digest(carry.params),
    )


SPEC = Stage(
    STAGE,
    _build,
    _save,
    needs=("coin_partners",),
    reads=("seed", "coins", "inference"),
)


def train(cfg, run_dir: Path, resume: bool, log=print) -> dict:
    """Collect the partners' snapshots, train both variants, save, score held out."""
    return train_stage(SPEC, cfg, Path(run_dir), resume, log)
