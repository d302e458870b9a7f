"""Who plays which methods in which order on which layout (section 6.1).

Within subjects: every participant plays the four methods, one task each. The order
follows a Williams design, a balanced Latin square: for four conditions its four rows
put each method in each position once and let each method be followed by each other
method once (first-order carryover balanced). Participant k (the server's slot, counted
from 0 in arrival order) gets row k mod 4 and layout k // 4 mod L, so every run of
4 L slots holds each (order, layout) pair once; the paper drew the layout at random,
balancing it keeps the per-layout tables (Table 5) close to equal in size.
"""

from __future__ import annotations

from typing import NamedTuple

from jaxtrust.kitchen.layout import PAPER_LAYOUTS

METHODS = ("trustpomdp", "pomdp", "fcp", "mep")
METHOD_LABELS = {
    "trustpomdp": "TrustPOMDP",
    "pomdp": "POMDP",
    "fcp": "FCP",
    "mep": "MEP",
}


def williams_square(k: int) -> tuple[tuple[int, ...], ...]:
    """The Williams Latin square for an even number k of conditions, as k rows.

    Row 0 is 0, 1, k-1, 2, k-2, ... (alternately one up from the start and one down
    from the end); row i adds i to every entry, mod k. For k = 4: 0 1 3 2, 1 2 0 3,
    2 3 1 0, 3 0 2 1.
    """
    if k < 2 or k % 2:
        raise ValueError(f"a single Williams square needs an even k >= 2, got {k}")
    first, lo, hi = [0], 1, k - 1
    while len(first) < k:
        first.append(lo)
        lo += 1
        if len(first) < k:
            first.append(hi)
            hi -= 1
    return tuple(tuple((c + i) % k for c in first) for i in range(k))


SQUARE = williams_square(len(METHODS))


class Assignment(NamedTuple):
    """One participant's conditions: slot k, its square row, methods in task order,
    the layout of all four tasks."""

    slot: int
    row: int
    methods: tuple[str, ...]
    layout: str


def assign(slot: int, layouts=PAPER_LAYOUTS) -> Assignment:
    """The assignment of slot k: square row k mod 4, layout k // 4 mod len(layouts)."""
    if slot < 0:
        raise ValueError(f"a slot counts from 0, got {slot}")
    if not layouts:
        raise ValueError("the study needs at least one layout")
    row = slot % len(SQUARE)
    layout = layouts[(slot // len(SQUARE)) % len(layouts)]
    return Assignment(slot, row, tuple(METHODS[c] for c in SQUARE[row]), layout)
