"""Shortest paths: tables over walkable cells, computed once per layout in numpy and
read by the jitted routing (routing.py)."""

from collections import deque

import numpy as np

from jaxtrust.kitchen.constants import DIRS

INF = np.int32(10_000)
HORIZONTAL_FIRST = (2, 3, 0, 1)  # left, right, up, down (indices into DIRS)


def neighbours(walk: np.ndarray) -> np.ndarray:
    """Return nbr[c, d]: the cell one step from c in direction d, or c if blocked."""
    h, w = walk.shape
    n = h * w
    nbr = np.repeat(np.arange(n, dtype=np.int32)[:, None], 4, axis=1)
    for r in range(h):
        for c in range(w):
            if not walk[r, c]:
                continue
            for d, (dr, dc) in enumerate(DIRS):
                rr, cc = r + dr, c + dc
                if 0 <= rr < h and 0 <= cc < w and walk[rr, cc]:
                    nbr[r * w + c, d] = rr * w + cc
    return nbr


def bfs_from(walk: np.ndarray, sources: list[int]) -> np.ndarray:
    """Multi-source BFS distance (INF where unreachable) over walkable cells."""
    h, w = walk.shape
    flat = walk.reshape(-1)
    dist = np.full(h * w, INF, np.int32)
    q = deque()
    for s in sources:
        if flat[s] and dist[s] == INF:
            dist[s] = 0
            q.append(s)
    while q:
        cur = q.popleft()
        r, c = divmod(cur, w)
        for dr, dc in DIRS:
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w:
                nxt = rr * w + cc
                if flat[nxt] and dist[nxt] == INF:
                    dist[nxt] = dist[cur] + 1
                    q.append(nxt)
    return dist


def all_pairs(walk: np.ndarray) -> np.ndarray:
    """Return dist[a, b] between every pair of cells (INF if either is not walkable)."""
    n = walk.size
    out = np.full((n, n), INF, np.int32)
    for a in np.flatnonzero(walk.reshape(-1)):
        out[a] = bfs_from(walk, [int(a)])
    return out


def adjacent_walkable(walk: np.ndarray, cell: int) -> list[int]:
    """Walkable cells next to cell (4-neighbourhood)."""
    h, w = walk.shape
    r, c = divmod(cell, w)
    out = []
    for dr, dc in DIRS:
        rr, cc = r + dr, c + dc
        if 0 <= rr < h and 0 <= cc < w and walk[rr, cc]:
            out.append(rr * w + cc)
    return out


def station_tables(walk: np.ndarray, station_cells: np.ndarray, nbr: np.ndarray):
    """Distance and next-step tables from every cell to every station.

    dist[c, s] is the number of moves from walkable cell c to a cell next to station s
    (0 when already next to it, INF when unreachable). step1[c, s] is the next cell on a
    shortest path, preferring horizontal moves (left, right, then up, down), so that
    paths to targets in the same direction share their first steps. step2[c, s] is the
    best other neighbour: a second shortest path where one exists, else the cheapest
    step aside, perpendicular to step1 where it can be; c itself when c has no other
    neighbour.
    """
    n = walk.size
    s_count = len(station_cells)
    dist = np.full((n, s_count), INF, np.int32)
    for s, cell in enumerate(station_cells):
        dist[:, s] = bfs_from(walk, adjacent_walkable(walk, int(cell)))
    step1 = np.repeat(np.arange(n, dtype=np.int32)[:, None], s_count, axis=1)
    step2 = step1.copy()
    for c in np.flatnonzero(walk.reshape(-1)):
        for s in range(s_count):
            d = dist[c, s]
            if d == 0 or d >= INF:
                continue
            moves = [(int(nbr[c, k]), k) for k in HORIZONTAL_FIRST if nbr[c, k] != c]
            first, k1 = min(moves, key=lambda mk: dist[mk[0], s])  # first of ties
            step1[c, s] = first
            axis = k1 // 2  # 0: vertical, 1: horizontal
            others = [(dist[m, s], k // 2 == axis, m) for m, k in moves if m != first]
            if others:
                step2[c, s] = min(others)[2]
    return dist, step1, step2


# Packed routing tables for the jitted step: one lookup per question.
STATION_BITS = 7  # a station index (< MAX_STATIONS = 128) fits in 7 bits
CELL_BITS = 10  # a flat cell (< MAX_CELLS = 1024) fits in 10 bits
CELL_MASK = (1 << CELL_BITS) - 1
NO_TARGET = INF << STATION_BITS  # key of no target; unreachable stations key above it
STEP2_SHIFT = CELL_BITS
FACE_SHIFT = 2 * CELL_BITS


def avoid_tables(walk: np.ndarray, station_cells: np.ndarray, step1: np.ndarray):
    """avoid[b, c, s]: the next cell from c toward station s while another agent stands
    on cell b: a shortest path of the grid without b; c itself where b cuts c off from
    s, step1 where b is not walkable or b == c."""
    n = walk.size
    out = np.repeat(step1[None], n, axis=0)
    for b in np.flatnonzero(walk.reshape(-1)):
        w = walk.copy()
        w.flat[b] = False
        _, s1, _ = station_tables(w, station_cells, neighbours(w))
        out[b] = s1
        out[b, b] = step1[b]
    return out


def facing_towards(cell_rc: np.ndarray, station_rc: np.ndarray) -> np.ndarray:
    """int32 [N, S]: the direction (up, down, left, right) from a cell towards a
    station."""
    dr = station_rc[None, :, 0] - cell_rc[:, None, 0]
    dc = station_rc[None, :, 1] - cell_rc[:, None, 1]
    return np.where(dr < 0, 0, np.where(dr > 0, 1, np.where(dc < 0, 2, 3))).astype(
        np.int32
    )


def route_tables(dist, step1, step2, cell_rc, station_rc):
    """Return (dkey int32 [S, N], route int32 [N * S]) for the jitted step.

    dkey[s, c] = dist[c, s] << STATION_BITS | s orders the stations by distance, then
    by index (the order of argmin); unreachable ones (INF) key at or above NO_TARGET.
    route[c * S + s] packs step1, step2 and the facing towards s.
    """
    n, s_count = dist.shape
    assert s_count <= 1 << STATION_BITS and n <= 1 << CELL_BITS
    idx = np.arange(s_count, dtype=np.int32)
    route = (
        step1 | step2 << STEP2_SHIFT | facing_towards(cell_rc, station_rc) << FACE_SHIFT
    )
    dkey = (dist << STATION_BITS | idx).T
    return dkey.astype(np.int32), route.astype(np.int32).reshape(-1)
