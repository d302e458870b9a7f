"""Per-agent feature vectors and the 6-number partner feature of the trust model.

The observation of agent i (OBS_DIM = 79 numbers; appendix B.1's four groups,
extended so that item states and the layout's stations are visible):
  [0:2]    own position (col / W, row / H)
  [2:10]   relative position (dcol / W, drow / H) of the nearest lettuce, bad lettuce,
           plates and delivery (by walking distance; zeros if none can be reached)
  [10:26]  relative position of the MAX_SLOTS item slots (counters, cutting boards)
  [26:30]  own held item: present, bad, chopped, plated
  [30:32]  partner position relative to own
  [32:36]  partner held item attributes
  [36:76]  contents of each item slot: attributes (4) and chop progress (1)
  [76]     ego flag: 1 for the trustor (agent 0), 0 for the partner
  [77:79]  phase within the reset period, progress through the episode
Unused slots are zeros. The position-only part [0:26] is one table row per cell,
precomputed with the layout, so a step gathers it instead of computing it.

Hidden quality (``EnvParams.hide_quality``, ``kitchen.hidden_quality``): the trustor
(row 0) reads the "bad" attribute of no item it does not hold. Its partner's held item
[33] and every slot item whose quality it has not seen (``EnvState.st_unseen``) read as
clean in [36:76], and so does the partner's held item in the partner feature the trust
model reads (``partner_features`` row 1, [3]). The partner's row is never masked.
"""

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen.constants import ITEM_ATTRS, Item, Tile
from jaxtrust.kitchen.layout import MAX_SLOTS
from jaxtrust.kitchen.tables import INF

STATIC_DIM = 2 + 8 + 2 * MAX_SLOTS
OBS_DIM = STATIC_DIM + 10 + 5 * MAX_SLOTS + 3
PARTNER_FEATURES = 6
NEAREST_TILES = (Tile.LETTUCE, Tile.BAD_LETTUCE, Tile.PLATES, Tile.DELIVERY)


def nearest_rel(lay, cell_rc) -> np.ndarray:
    """float32 [N, 4, 2]: (dcol / W, drow / H) to the nearest station of each
    NEAREST_TILES kind by walking distance, zeros where none can be reached."""
    n, (h, w) = len(cell_rc), (lay.height, lay.width)
    nearest = np.zeros((n, len(NEAREST_TILES), 2), np.float32)
    for k, tile in enumerate(NEAREST_TILES):
        idx = np.flatnonzero(lay.station_tiles == tile)
        if idx.size == 0:
            continue
        best = idx[np.argmin(lay.dist[:, idx], axis=1)]
        delta = cell_rc[lay.station_cells[best]] - cell_rc
        reachable = lay.dist[np.arange(n), best] < INF
        nearest[:, k] = np.where(reachable[:, None], delta[:, ::-1] / [w, h], 0.0)
    return nearest


def static_features(cell_rc, shape, nearest_rel, slot_rc, slot_valid) -> np.ndarray:
    """Host-side table float32 [N, STATIC_DIM] of the position-only features."""
    h, w = shape
    xy = cell_rc[:, ::-1] / np.array([w, h], np.float32)  # [N, 2]
    rel = (slot_rc[None, :, ::-1] - cell_rc[:, None, ::-1]) / np.array(
        [w, h], np.float32
    )
    rel = np.where(slot_valid[None, :, None], rel, 0.0)
    return np.concatenate(
        [xy, nearest_rel.reshape(len(xy), -1), rel.reshape(len(xy), -1)], axis=1
    ).astype(np.float32)


# ITEM_ATTRS as bits: attribute k of item c is bit c of ATTR_MASKS[k]
ATTR_MASKS = (
    (ITEM_ATTRS.T.astype(np.int32) << np.arange(len(ITEM_ATTRS)))
    .sum(1)
    .astype(np.int32)
)


BAD_ITEMS = int(ATTR_MASKS[1])  # bit c set for every bad item c


def unseen_quality(old_item, new_item, old_unseen, partner_station) -> jax.Array:
    """bool [S, B]: the station items whose quality the trustor has not seen.

    An item is unseen from the step the partner puts it down, or changes an item's
    quality (adds bad lettuce to a plate), until it leaves the station: a pick-up, by
    the trustor (which then holds it and reads its quality) or by the partner. The
    trustor's own put-downs, and its chopping or plating of an item, keep what it had
    seen. When both agents touch one station in a step, the partner's touch counts.
    old_item, new_item, old_unseen are [S, B]; partner_station int32 [B] (-1: none).
    """
    at = jnp.arange(old_item.shape[0])[:, None]
    by_partner = (partner_station[None] == at) & (new_item != old_item)
    bad_old, bad_new = (BAD_ITEMS >> old_item) & 1, (BAD_ITEMS >> new_item) & 1
    quality_new = (old_item == Item.NONE) | (bad_new != bad_old)
    return (new_item != Item.NONE) & (old_unseen | (by_partner & quality_new))


def item_attrs(item: jax.Array) -> jax.Array:
    """float32 [4, ...]: the ITEM_ATTRS of each item (present, bad, chopped, plated)."""
    masks = jnp.asarray(ATTR_MASKS).reshape((-1,) + (1,) * item.ndim)
    return ((masks >> item) & 1).astype(jnp.float32)


def observe_soa(state, params) -> jax.Array:
    """float32 [B, 2, OBS_DIM] for a state whose arrays carry a trailing env axis B.

    The position-only part is one table row per agent; everything else is computed
    feature by feature as vector operations over the envs ([F, 2, B]) and transposed
    into place. ``observe`` is the B = 1 case.
    """
    static = params.cell_static[state.pos.T]  # [B, 2, STATIC_DIM]
    xy = static[..., :2]
    held = item_attrs(state.held)  # [4, 2, B]
    b = held.shape[-1]
    slot = jnp.maximum(params.slots, 0)
    valid = (params.slots >= 0)[None, :, None]
    attrs = item_attrs(state.st_item[slot])  # [4, MAX_SLOTS, B]
    # hidden quality: the trustor's copy of each slot's bad bit, and of its partner's
    hide = params.hide_quality
    seen_bad = jnp.where(hide & state.st_unseen[slot], 0.0, attrs[1])
    both = jnp.concatenate(
        [attrs, (state.st_progress[slot] / params.chop_steps)[None]], axis=0
    )  # [5, MAX_SLOTS, B]: what the partner reads
    contents = jnp.stack([both.at[1].set(seen_bad), both], axis=2)  # [5, MS, 2, B]
    contents = (
        jnp.where(valid[..., None], contents, 0.0)
        .transpose(1, 0, 2, 3)
        .reshape(-1, 2, b)
    )
    other = held[:, ::-1]
    other = other.at[1, 0].set(jnp.where(hide, 0.0, other[1, 0]))
    phase = (state.t % params.reset_period) / params.reset_period
    progress = state.t / params.max_steps
    ego = jnp.array([1.0, 0.0])[:, None]
    flags = jnp.stack(
        [
            jnp.broadcast_to(ego, held.shape[1:]),
            jnp.stack([phase, phase]),
            jnp.stack([progress, progress]),
        ]
    )

    def envs_first(x):  # [F, 2, B] -> [B, 2, F]
        return jnp.broadcast_to(x, x.shape[:1] + held.shape[1:]).transpose(2, 1, 0)

    parts = [
        static,
        envs_first(held),
        xy[:, ::-1] - xy,
        envs_first(other),
        envs_first(contents),
        envs_first(flags),
    ]
    return jnp.concatenate(parts, axis=-1).astype(jnp.float32)


def partner_features_soa(state, params) -> jax.Array:
    """float32 [B, 2, PARTNER_FEATURES]: ``partner_features`` with a trailing env
    axis."""
    xy = params.cell_static[state.pos.T, :2]
    held = item_attrs(state.held)  # [4, 2, B]
    held = held.at[1, 1].set(jnp.where(params.hide_quality, 0.0, held[1, 1]))
    return jnp.concatenate([xy, held.transpose(2, 1, 0)], axis=-1)


def _one_env(fn, state, params):
    """Run a trailing-env-axis function on one state."""
    return fn(jax.tree.map(lambda x: x[..., None], state), params)[0]


def observe(state, params) -> jax.Array:
    """Return float32 [2, OBS_DIM]: each agent's feature vector."""
    return _one_env(observe_soa, state, params)


def partner_features(state, params) -> jax.Array:
    """Return float32 [2, 6]: each agent's own (col / W, row / H, held attributes).

    Row 1 is what the trustor's inference model reads about its partner: position
    and held item only, so the trustor's own behaviour cannot leak in (with hidden
    quality, the held item's bad attribute reads 0).
    """
    return _one_env(partner_features_soa, state, params)
