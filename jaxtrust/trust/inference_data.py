"""Labelled snapshots for the ABI inference model (4.4, B.3), from the trained
trustees.

Each of the ten trustees (ability applied) plays whole episodes beside its paired
partner (greedy, agent 0). Agent 1's partner features (position, held item: 6 numbers)
are kept for every step; each time agent 1 puts an item down, the last ``window`` rows
up to and including that step form a snapshot, labelled with the member's (A, B, I).
The history restarts at each episode start (rows before it are padding, ``valid``
False) and runs on through the kitchen's periodic resets. Shapes are static: every
episode yields ``max_snapshots`` slots with an ``ok`` mask; put-downs beyond that are
counted, not kept. Training and held-out episodes come from different rollout keys
(``split``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen import env as kitchen
from jaxtrust.rl.ppo import network_of
from jaxtrust.trust import population, trustees

SPLITS = {"train": 0, "eval": 1}  # folded into the rollout key: disjoint episode keys


class Rollouts(NamedTuple):
    """Agent 1's per-step record: feats float32 [M, E, L, 6], put_down bool
    [M, E, L]."""

    feats: jax.Array
    put_down: jax.Array


class Snapshots(NamedTuple):
    """Snapshot slots: x float32 [..., K, T, 6], valid bool [..., K, T], ok bool
    [..., K], ordinal int32 [..., K] (1 for an episode's first put-down)."""

    x: jax.Array
    valid: jax.Array
    ok: jax.Array
    ordinal: jax.Array


class Dataset(NamedTuple):
    """Kept snapshots, flat: x [N, T, 6], valid [N, T], y float32 [N, 3], member
    int32 [N], ordinal int32 [N]."""

    x: np.ndarray
    valid: np.ndarray
    y: np.ndarray
    member: np.ndarray
    ordinal: np.ndarray


def labels(tcfg=None) -> np.ndarray:
    """float32 [members, 3]: each member's (A, B, I) label (tcfg: the TrusteeConfig
    whose population; None: the paper's)."""
    return np.array([m.label for m in population.members(tcfg)], np.float32)


def names(tcfg=None) -> list[str]:
    """The members' names, in the order of `labels`."""
    return [m.name for m in population.members(tcfg)]


def rollouts(cfg, pairs, episodes: int, split: str) -> Rollouts:
    """Roll out every member for `episodes` episodes of the layout (jitted, vmapped)."""
    members = population.members(cfg.trustee)
    key = jax.random.fold_in(jax.random.key(cfg.seed), 7919 + SPLITS[split])
    keys = jax.random.split(key, (len(members), episodes))
    feats, put = _rollout_fn(cfg.layout, cfg.kitchen, cfg.trustee)(pairs, keys)
    return Rollouts(feats, put)


@functools.lru_cache(maxsize=8)
def _rollout_fn(layout: str, kcfg, tcfg):
    """Jitted (pairs [profiles, 2, ...], keys [members, E]) -> (feats, put_down) for
    a layout, the features as the trustor reads them under kcfg (a KitchenConfig)."""
    params = kitchen.make_params(layout, hide_quality=kcfg.hidden_quality)
    net = network_of(tcfg.ppo, kitchen.NUM_HL_ACTIONS)
    members = population.members(tcfg)
    prof = jnp.array([m.profile for m in members])
    high_a = jnp.array([m.high_ability for m in members])
    episode = trustees.pair_episode(
        net,
        params,
        tcfg.low_ability_beta,
        lambda reward, info, logits, high: (
            info["partner_features"][1],
            info["put_down"][1],
        ),
    )
    run = jax.vmap(jax.vmap(episode, in_axes=(None, None, 0)), in_axes=(0, 0, 0))
    return jax.jit(
        lambda pairs, keys: run(jax.tree.map(lambda x: x[prof], pairs), high_a, keys)
    )


def episode_snapshots(
    feats: jax.Array, put_down: jax.Array, window: int, max_snapshots: int
) -> Snapshots:
    """Snapshots of one episode: feats [L, 6], put_down [L] -> slots [K, T, ...]."""
    idx = jnp.nonzero(put_down, size=max_snapshots, fill_value=0)[
        0
    ]  # [K] put-down steps
    ok = jnp.arange(max_snapshots) < put_down.sum()
    rows = (
        idx[:, None] + jnp.arange(window)[None, :] - (window - 1)
    )  # [K, T] step of a row
    valid = (rows >= 0) & ok[:, None]
    x = jnp.where(valid[..., None], feats[jnp.maximum(rows, 0)], 0.0)
    return Snapshots(x, valid, ok, jnp.arange(1, max_snapshots + 1, dtype=jnp.int32))


@functools.partial(jax.jit, static_argnums=(2, 3))
def _all_snapshots(feats, put_down, window: int, max_snapshots: int) -> Snapshots:
    one = functools.partial(
        episode_snapshots, window=window, max_snapshots=max_snapshots
    )
    return jax.vmap(jax.vmap(one))(feats, put_down)


def snapshots(ro: Rollouts, icfg) -> Snapshots:
    """Snapshot slots of every episode: [M, E, K, ...]."""
    return _all_snapshots(ro.feats, ro.put_down, icfg.window, icfg.max_snapshots)


def dataset(ro: Rollouts, icfg, member_labels, names) -> tuple[Dataset, dict]:
    """Flatten the kept snapshots with their labels; also a record of counts.

    member_labels float [M, 3] and names [M]: the rollout's members (`labels`, `names`
    of the kitchen's population; another game passes its own)."""
    lab = np.asarray(member_labels, np.float32)
    snap = jax.device_get(snapshots(ro, icfg))
    m, e, k = snap.ok.shape
    member = np.broadcast_to(np.arange(m)[:, None, None], (m, e, k))
    keep = snap.ok.reshape(-1)
    flat = lambda a: a.reshape((m * e * k,) + a.shape[3:])[keep]  # noqa: E731
    data = Dataset(
        x=flat(snap.x).astype(np.float32),
        valid=flat(snap.valid),
        y=lab[flat(member)],
        member=flat(member).astype(np.int32),
        ordinal=flat(np.broadcast_to(snap.ordinal, (m, e, k))),
    )
    record = put_record(
        np.asarray(ro.put_down), k, names
    )  # kept = min(put-downs, k) per episode
    record["label_share_high"] = (
        [round(float(v), 3) for v in data.y.mean(0)] if len(data.y) else [0.0] * 3
    )
    return data, record


def put_record(put_down: np.ndarray, max_snapshots: int, names) -> dict:
    """Counts of a rollout's put-downs (bool [M, E, L]) per member and episode (names:
    the members')."""
    puts = put_down.sum(-1)  # [M, E]
    names = list(names)
    return {
        "snapshots": int(np.minimum(puts, max_snapshots).sum()),
        "episodes_per_member": int(put_down.shape[1]),
        "env_steps": int(np.prod(put_down.shape)),
        "dropped_over_max": int(np.maximum(puts - max_snapshots, 0).sum()),
        "max_in_an_episode": int(puts.max()) if puts.size else 0,
        "snapshots_per_member": dict(
            zip(names, np.minimum(puts, max_snapshots).sum(1).tolist(), strict=True)
        ),
        "episodes_without_put_down": dict(
            zip(names, (puts == 0).sum(1).tolist(), strict=True)
        ),
    }
