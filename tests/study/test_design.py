"""The assignment: a Williams Latin square of the methods, layouts balanced."""

import itertools
from collections import Counter

import pytest

from jaxtrust.kitchen.layout import PAPER_LAYOUTS
from jaxtrust.study.design import METHODS, SQUARE, assign, williams_square


@pytest.mark.parametrize("k", [2, 4, 6, 8])
def test_williams_square_puts_each_condition_in_each_position_once(k):
    square = williams_square(k)
    assert len(square) == k
    for row in square:
        assert sorted(row) == list(range(k))
    for column in zip(*square, strict=True):
        assert sorted(column) == list(range(k))


@pytest.mark.parametrize("k", [2, 4, 6, 8])
def test_williams_square_balances_first_order_carryover(k):
    # every ordered pair (a then b, a != b) stands next to each other exactly once
    follows = Counter(
        (row[i], row[i + 1]) for row in williams_square(k) for i in range(k - 1)
    )
    assert follows == Counter(itertools.permutations(range(k), 2))


def test_the_four_method_square_by_hand():
    # row 0 of Williams' construction: 0, 1, k-1, 2 = 0 1 3 2; row i adds i mod 4
    assert SQUARE == ((0, 1, 3, 2), (1, 2, 0, 3), (2, 3, 1, 0), (3, 0, 2, 1))


@pytest.mark.parametrize("k", [0, 3, 5])
def test_williams_square_refuses_an_odd_or_empty_design(k):
    with pytest.raises(ValueError, match="even"):
        williams_square(k)


def test_assignment_cycles_rows_then_layouts():
    slots = [assign(k) for k in range(32)]
    # the rows cycle with k mod 4; the layout changes every 4 participants
    assert [a.row for a in slots[:8]] == [0, 1, 2, 3, 0, 1, 2, 3]
    assert [a.layout for a in slots[:16:4]] == list(PAPER_LAYOUTS)
    # every 16 consecutive participants hold each (order, layout) pair once
    assert Counter((a.row, a.layout) for a in slots[:16]) == Counter(
        itertools.product(range(4), PAPER_LAYOUTS)
    )
    # and each method stands in each task position equally often within a layout
    for lay in PAPER_LAYOUTS:
        positions = Counter(
            (i, m) for a in slots if a.layout == lay for i, m in enumerate(a.methods)
        )
        assert set(positions.values()) == {2}
        assert len(positions) == len(METHODS) ** 2


def test_assignment_spells_the_square_row_in_methods():
    a = assign(6)  # row 2: 2 3 1 0
    assert a.methods == ("fcp", "mep", "pomdp", "trustpomdp")
    assert a.layout == PAPER_LAYOUTS[1]
    assert assign(5, layouts=("divided_room",)).layout == "divided_room"


def test_assignment_refuses_a_negative_slot_or_no_layouts():
    with pytest.raises(ValueError):
        assign(-1)
    with pytest.raises(ValueError):
        assign(0, layouts=())
