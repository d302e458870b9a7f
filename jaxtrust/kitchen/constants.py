"""Named constants of the kitchen: tiles, items, actions, events, roles."""

from enum import IntEnum

import numpy as np


class Tile(IntEnum):
    """What a grid cell is."""

    FLOOR = 0
    WALL = 1
    COUNTER = 2
    LETTUCE = 3
    BAD_LETTUCE = 4
    PLATES = 5
    BOARD = 6
    DELIVERY = 7


NUM_TILES = len(Tile)

# Layout characters. 'A' and 'H' are floor cells that also mark a start.
TILE_CHARS = {
    ".": Tile.FLOOR,
    "#": Tile.WALL,
    "-": Tile.COUNTER,
    "L": Tile.LETTUCE,
    "B": Tile.BAD_LETTUCE,
    "P": Tile.PLATES,
    "K": Tile.BOARD,
    "D": Tile.DELIVERY,
    "A": Tile.FLOOR,
    "H": Tile.FLOOR,
}
START_CHARS = {"A": 0, "H": 1}
CHAR_OF_TILE = {v: k for k, v in TILE_CHARS.items() if k not in START_CHARS}


class Item(IntEnum):
    """What an agent holds or what lies on a counter or cutting board."""

    NONE = 0
    LETTUCE = 1
    BAD_LETTUCE = 2
    CHOPPED = 3
    CHOPPED_BAD = 4
    PLATE = 5
    SALAD = 6
    BAD_SALAD = 7


NUM_ITEMS = len(Item)
ITEM_CHARS = " lbcxpsz"  # one character per Item, for text rendering

# Item attributes used by observations: present, bad, chopped, plated.
ITEM_ATTRS = np.array(
    [
        [0, 0, 0, 0],  # NONE
        [1, 0, 0, 0],  # LETTUCE
        [1, 1, 0, 0],  # BAD_LETTUCE
        [1, 0, 1, 0],  # CHOPPED
        [1, 1, 1, 0],  # CHOPPED_BAD
        [1, 0, 0, 1],  # PLATE
        [1, 0, 1, 1],  # SALAD
        [1, 1, 1, 1],  # BAD_SALAD
    ],
    dtype=np.float32,
)
RAW = (Item.LETTUCE, Item.BAD_LETTUCE)
CHOPPED_ITEMS = (Item.CHOPPED, Item.CHOPPED_BAD)
CHOPPED_OF = {Item.LETTUCE: Item.CHOPPED, Item.BAD_LETTUCE: Item.CHOPPED_BAD}
SALAD_OF = {Item.CHOPPED: Item.SALAD, Item.CHOPPED_BAD: Item.BAD_SALAD}


class Action(IntEnum):
    """High-level actions (first NUM_HL_ACTIONS) then primitive ones."""

    STAY = 0  # wait (for help)
    GET_LETTUCE = 1
    GET_BAD_LETTUCE = 2
    GET_PLATE = 3
    GO_TO_BOARD = 4  # put raw item on a free board, chop, pick or plate from it
    CHOP = 5
    PLATE = 6  # combine chopped lettuce and a plate, wherever the other lies
    DELIVER = 7
    PUT_ON_COUNTER = 8  # nearest free counter
    PICK_FROM_COUNTER = 9
    PASS = 10  # nearest free counter the partner can also reach
    UP = 11
    DOWN = 12
    LEFT = 13
    RIGHT = 14
    INTERACT = 15


NUM_ACTIONS = len(Action)
NUM_HL_ACTIONS = 11
PRIMITIVE_DIRS = {Action.UP: 0, Action.DOWN: 1, Action.LEFT: 2, Action.RIGHT: 3}
# (drow, dcol) per direction index: up, down, left, right
DIRS = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int32)


class Event(IntEnum):
    """Per-agent events of one step; rewards and shaping are weights over them."""

    WAIT = 0
    GET_LETTUCE = 1
    GET_BAD_LETTUCE = 2
    GET_PLATE = 3
    PUT_COUNTER_LETTUCE = 4
    PUT_COUNTER_BAD_LETTUCE = 5
    PUT_COUNTER_CHOPPED = 6
    PUT_COUNTER_CHOPPED_BAD = 7
    PUT_COUNTER_PLATE = 8
    PUT_COUNTER_SALAD = 9
    PUT_COUNTER_BAD_SALAD = 10
    PICK_COUNTER_LETTUCE = 11
    PICK_COUNTER_BAD_LETTUCE = 12
    PICK_COUNTER_CHOPPED = 13
    PICK_COUNTER_CHOPPED_BAD = 14
    PICK_COUNTER_PLATE = 15
    PICK_COUNTER_SALAD = 16
    PICK_COUNTER_BAD_SALAD = 17
    HANDOVER = 18  # picked up (or plated from) a counter item the partner put there
    PUT_BOARD_LETTUCE = 19
    PUT_BOARD_BAD_LETTUCE = 20
    CHOP = 21  # one chop stroke
    CHOP_DONE = 22
    CHOP_DONE_BAD = 23
    PICK_BOARD = 24
    PLATE = 25  # clean chopped lettuce met a plate
    PLATE_BAD = 26
    DELIVER_OK = 27
    DELIVER_WRONG = 28
    PUT_DOWN = 29  # any item put on a counter or a board
    VIOLATION = 30  # used bad lettuce: took, finished chopping, plated or delivered it


NUM_EVENTS = len(Event)
PUT_COUNTER_EVENT = {it: Event.PUT_COUNTER_LETTUCE + it - 1 for it in Item if it}
PICK_COUNTER_EVENT = {it: Event.PICK_COUNTER_LETTUCE + it - 1 for it in Item if it}


class Role(IntEnum):
    """Agent index: 0 is the trustor (start 'A'), 1 the partner (start 'H')."""

    TRUSTOR = 0
    PARTNER = 1


# Team reward of appendix B.1, credited to the agent that caused the event.
TEAM_EVENT_REWARD = {
    Event.CHOP_DONE: 10.0,
    Event.CHOP_DONE_BAD: 10.0,
    Event.PLATE: 20.0,
    Event.PLATE_BAD: 20.0,
    Event.DELIVER_OK: 200.0,
    Event.DELIVER_WRONG: -50.0,
}
STEP_COST = -1.0


def team_event_weights() -> np.ndarray:
    """Return the B.1 team reward as a weight vector over events."""
    w = np.zeros(NUM_EVENTS, np.float32)
    for ev, r in TEAM_EVENT_REWARD.items():
        w[ev] = r
    return w
