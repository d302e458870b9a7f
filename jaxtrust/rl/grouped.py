"""Grouped products: each row of a batch multiplied by (or run through) its own
group's parameters, one batched call per tile of rows of one group, so that each of
G parameter sets runs only on its own rows instead of on all of them. Used by the
gated heads (one kernel per gate configuration, networks.py) and by co-play's
per-network partner evaluation (coplay.NetPartners)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def default_tile(n: int, groups: int) -> int:
    """Rows per tile of grouped_matmul for n rows in `groups` groups: a power of two
    near n / (4 groups), so that the padding (at most groups - 1 tiles) stays about a
    quarter of n, and at least 16."""
    t = 16
    while 2 * t * 4 * groups <= n:
        t *= 2
    return t


def tile_layout(group, groups: int, tile: int):
    """Rows of `group` (int [N] in [0, groups)) placed in tiles of `tile` rows, each
    tile holding rows of one group, in order of the groups (the rank of a row among
    its group's rows from a cumulative count, no sort). ceil(N / tile) + groups - 1
    tiles hold any split of the rows. Returns (num_tiles, slot [N]: each row's place,
    source [num_tiles * tile]: each place's row, N where empty, tile_group
    [num_tiles]: each tile's group, clipped to groups - 1 for unused tiles)."""
    n = group.shape[0]
    num_tiles = min(n, -(-n // tile) + groups - 1)
    onehot = (group[:, None] == jnp.arange(groups)).astype(jnp.int32)  # [N, G]
    rank = jnp.sum((jnp.cumsum(onehot, 0) - 1) * onehot, -1)
    tiles = (jnp.sum(onehot, 0) + tile - 1) // tile  # tiles per group [G]
    end = jnp.cumsum(tiles)
    slot = (end - tiles)[group] * tile + rank  # [N] distinct places
    source = (
        jnp.full((num_tiles * tile,), n, jnp.int32)
        .at[slot]
        .set(jnp.arange(n, dtype=jnp.int32), unique_indices=True)
    )
    tile_group = jnp.sum(end[None, :] <= jnp.arange(num_tiles)[:, None], -1)
    return num_tiles, slot, source, jnp.minimum(tile_group, groups - 1)


def grouped_apply(fn, stacked, group, x, tile: int | None = None):
    """fn(tree, rows [T, ...]) -> [T, ...] applied to each row x[n] with the member
    group[n] of `stacked` (a pytree with leading axis G): one call of fn per tile of
    rows of one group (tile_layout) under vmap over the tiles, so each member runs
    only on its own rows (plus at most a tile of padding each), not on all N."""
    n = x.shape[0]
    g = jax.tree.leaves(stacked)[0].shape[0]
    tile = default_tile(n, g) if tile is None else tile
    if n <= tile:  # one tile: every row with its own member
        return jax.vmap(lambda t, r: fn(t, r[None])[0])(
            jax.tree.map(lambda a: a[group], stacked), x
        )
    num_tiles, slot, source, tile_group = tile_layout(group, g, tile)
    members = jax.tree.map(lambda a: a[tile_group], stacked)
    padded = _move_rows(x, source, slot).reshape((num_tiles, tile) + x.shape[1:])
    y = jax.vmap(fn)(members, padded)
    return _move_rows(y.reshape((num_tiles * tile,) + y.shape[2:]), slot, source)


def grouped_matmul(x, group, kernels, tile: int | None = None):
    """Row n of x [N, K] times kernels[group[n]] ([G, K, H]): [N, H], one batched
    product over tiles of rows of one group (grouped_apply), the empty places zero
    rows whose products are dropped. The rows move by gathers both ways
    (``_move_rows``), in the product and in its gradient."""
    return grouped_apply(lambda k, rows: rows @ k, kernels, group, x, tile)


@jax.custom_vjp
def _move_rows(x, index, back):
    """Rows x[index] (a row index of len(x) or more gives zeros), where `back` is the
    inverse map (x's row i went to slot back[i], or to none when back[i] is out of
    range): the gradient is the cotangent's rows at `back`, a gather, not a scatter."""
    return _gather_rows(x, index)


def _gather_rows(x, index):
    return jnp.take(x, index, axis=0, mode="fill", fill_value=0)


def _move_rows_fwd(x, index, back):
    return _gather_rows(x, index), (index, back)


def _move_rows_bwd(res, ct):
    index, back = res
    return _gather_rows(ct, back), None, None


_move_rows.defvjp(_move_rows_fwd, _move_rows_bwd)
