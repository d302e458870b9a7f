"""The play engine: the human's keys in the partner seat, masked slots, no compiles
after startup."""

import numpy as np

from jaxtrust.kitchen.constants import Action, Event, Item
from jaxtrust.play.engine import KEYS

# divided_room: H starts at row 1, column 9 (cell 1 * 13 + 9 = 22); the lettuce
# dispenser is at row 1, column 12, three steps to the right
RIGHT = KEYS["right"]


def test_an_arrow_into_a_station_interacts(pools):
    pool = pools["divided_room", "trustpomdp"]
    pool.reset(0)
    assert pool.frame(0)["pos"][1] == 22
    out = [pool.step({0: RIGHT})[0] for _ in range(3)]
    # two moves (cells 23, 24), then the dispenser in front: an interaction
    assert [o["action_human"] for o in out] == [Action.RIGHT] * 2 + [Action.INTERACT]
    frame = pool.frame(0)
    assert frame["pos"][1] == 24
    assert frame["facing"][1] == 3  # right
    assert frame["held"][1] == Item.LETTUCE
    assert out[2]["events"][1] & (1 << int(Event.GET_LETTUCE))
    # the team reward is the step cost (no chop, plate or delivery yet)
    assert [o["reward"] for o in out] == [-1.0] * 3
    # the trustpomdp belief is logged: three values in [0, 1]
    assert all(0.0 <= b <= 1.0 for b in out[2]["belief"])


def test_a_salad_by_arrows_alone(pools, salad):
    pool = pools["divided_room", "still"]
    pool.reset(0)
    outs, held = [], []
    for key in salad:
        outs.append(pool.step({0: KEYS[key]})[0])
        held.append(pool.frame(0)["held"][1])
    assert held[2] == Item.LETTUCE and held[7] == Item.NONE  # on the board
    assert held[11] == Item.CHOPPED and held[14] == Item.SALAD
    assert held[-1] == Item.NONE
    assert outs[-1]["events"][1] & (1 << int(Event.DELIVER_OK))
    # 19 steps at -1, chop done +10, plate +20, delivery +200 (B.1): 211
    assert sum(o["reward"] for o in outs) == 211.0


def test_only_the_masked_slots_move(pools):
    pool = pools["divided_room", "trustpomdp"]
    pool.reset(0)
    pool.reset(1)
    pool.step({1: KEYS["down"]})
    assert pool.frame(0)["pos"][1] == 22  # slot 0 did not step
    assert pool.frame(1)["pos"][1] == 35  # one row down: 22 + 13
    pool.reset(1)
    assert pool.frame(1)["pos"][1] == 22


def test_the_still_teammate_waits(pools):
    pool = pools["divided_room", "still"]
    pool.reset(0)
    start = pool.frame(0)["pos"][0]
    outs = [pool.step({0: KEYS["left"]})[0] for _ in range(4)]
    assert [o["action_agent"] for o in outs] == [Action.STAY] * 4
    assert pool.frame(0)["pos"][0] == start
    assert all(o["belief"] is None for o in outs)


def test_no_step_compiles(pools):
    """A key press runs the programs compiled at startup and nothing else."""
    from jax._src import monitoring

    compiled = []

    def listen(event, *args, **kw):
        if "backend_compile" in event:
            compiled.append(event)

    monitoring.register_event_duration_secs_listener(listen)
    try:
        pool = pools["divided_room", "trustpomdp"]
        pool.reset(1)
        for key in KEYS.values():
            pool.step({0: key, 1: key})
            pool.frame(1)
    finally:
        monitoring.unregister_event_duration_listener(listen)
    assert compiled == []
    assert np.isfinite(pool.step({0: 0})[0]["reward"])
