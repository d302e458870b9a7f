"""Hidden quality (kitchen.hidden_quality): the trustor reads the "bad" attribute of no
item it does not hold; the partner's view and the dynamics are the paper's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import Runner

from jaxtrust.kitchen import env, layout
from jaxtrust.kitchen.constants import Action as A
from jaxtrust.kitchen.constants import Item, Tile
from jaxtrust.kitchen.observations import unseen_quality
from jaxtrust.pipeline import config

# the trustor A at (1,1), the partner H at (1,7); bad lettuce B at (4,1), a board K,
# one counter (0,4) both can reach
SMALL = """\
####-####
#A.....H#
L.......K
P.......D
#B#######
"""
PARTNER_BAD, OWN_BAD, FEATURE_BAD = 33, 27, 3  # observations' layout


def slot_bad(params, tile):
    """The observation index of the bad bit of the slot holding station `tile`."""
    st = int(np.flatnonzero(np.asarray(params.station_tiles) == tile)[0])
    k = int(np.flatnonzero(np.asarray(params.slots) == st)[0])
    return st, 36 + 5 * k + 1


def play(params):
    """The partner fetches bad lettuce, chops it on the board, puts it on the counter
    and steps aside; the trustor picks it up and puts it back. Returns, per phase, the
    trustor's observation, the partner's observation and the belief model's input
    (partner_features row 1), each at the phase's last step."""
    r = Runner(params)
    seen = {}

    def until(name, a0, a1, cond, most=40):
        for _ in range(most):
            r.do(a0, a1)
            if cond(r.state):
                obs = env.observe(r.state, params)
                feat = r.infos[-1]["partner_features"][1]
                seen[name] = (np.asarray(obs[0]), np.asarray(obs[1]), np.asarray(feat))
                return
        raise AssertionError(f"{name}: not reached in {most} steps")

    board, _ = slot_bad(params, Tile.BOARD)
    counter, _ = slot_bad(params, Tile.COUNTER)
    until("held", A.STAY, A.GET_BAD_LETTUCE, lambda s: s.held[1] == Item.BAD_LETTUCE)
    until(
        "chopped", A.STAY, A.GO_TO_BOARD, lambda s: s.st_item[board] == Item.BAD_LETTUCE
    )
    until("chopped", A.STAY, A.CHOP, lambda s: s.st_item[board] == Item.CHOPPED_BAD)
    until("carried", A.STAY, A.GO_TO_BOARD, lambda s: s.held[1] == Item.CHOPPED_BAD)
    until("counter", A.STAY, A.PASS, lambda s: s.st_item[counter] == Item.CHOPPED_BAD)
    for _ in range(3):  # the partner steps aside, out of the trustor's way
        r.do(A.STAY, A.RIGHT)
    until("taken", A.PICK_FROM_COUNTER, A.STAY, lambda s: s.held[0] == Item.CHOPPED_BAD)
    until(
        "returned",
        A.PUT_ON_COUNTER,
        A.STAY,
        lambda s: s.st_item[counter] == Item.CHOPPED_BAD,
    )
    return seen


@pytest.fixture(scope="module")
def both():
    lay = layout.parse(SMALL)
    return (
        env.make_params(lay),
        env.make_params(lay, hide_quality=True),
    )


def test_a_partners_bad_lettuce_reads_clean_until_the_trustor_holds_it(both):
    paper, hidden = both
    _, board = slot_bad(paper, Tile.BOARD)
    _, counter = slot_bad(paper, Tile.COUNTER)
    p, h = play(paper), play(hidden)
    # in the paper's kitchen the trustor reads every bad bit
    assert p["held"][0][PARTNER_BAD] == 1 and p["held"][2][FEATURE_BAD] == 1
    assert p["chopped"][0][board] == 1 and p["counter"][0][counter] == 1
    # hidden: the partner's bad lettuce in its hands, on the board and on the counter
    # reads as clean, to the policy's observation and to the belief model's input
    assert h["held"][0][PARTNER_BAD] == 0 and h["held"][2][FEATURE_BAD] == 0
    assert h["chopped"][0][board] == 0 and h["carried"][2][FEATURE_BAD] == 0
    assert h["counter"][0][counter] == 0
    # ... and as bad once the trustor holds it, and after it put it down itself
    assert h["taken"][0][OWN_BAD] == 1 and h["returned"][0][counter] == 1
    for phase in p:  # only the trustor's bad bits differ; the partner sees all
        np.testing.assert_array_equal(p[phase][1], h[phase][1])
        differ = np.flatnonzero(p[phase][0] != h[phase][0])
        assert set(differ) <= {PARTNER_BAD, board, counter}, (phase, differ)


def test_the_dynamics_are_the_same_with_hidden_quality(both):
    paper, hidden = both
    key = jax.random.key(3)
    acts = jax.random.randint(key, (300, 2), 0, 11)

    def roll(params):
        def step(state, a):
            obs, state, reward, _, info = env.step(key, state, a, params)
            return state, (reward, info["events"], state.st_item, obs[:, 1])

        _, state = env.reset(key, params)
        return jax.lax.scan(step, state, acts)[1]

    for a, b in zip(roll(paper), roll(hidden), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_unseen_quality_by_who_put_it_down():
    n, bad, ch, plate = Item.NONE, Item.BAD_LETTUCE, Item.CHOPPED_BAD, Item.PLATE
    old = jnp.array([[n], [n], [plate], [ch], [bad]])
    new = jnp.array([[bad], [bad], [Item.BAD_SALAD], [n], [bad]])
    was = jnp.array([[False], [False], [False], [True], [True]])

    def unseen(partner_station):
        return np.asarray(unseen_quality(old, new, was, jnp.array([partner_station])))

    # the partner puts bad lettuce on station 0: unseen; nobody touches the others:
    # station 1's put-down is the trustor's (seen), the plate stays seen, the picked
    # item is gone, station 4 keeps its unseen item
    np.testing.assert_array_equal(unseen(0)[:, 0], [True, False, False, False, True])
    # the partner puts bad lettuce on the trustor's plate (station 2): unseen
    np.testing.assert_array_equal(unseen(2)[:, 0], [False, False, True, False, True])


def test_the_setting_reaches_the_trustor_stages_only():
    from jaxtrust.methods import trustor
    from jaxtrust.pipeline import stages

    base = config.preset("tiny")
    cfg = config.apply_overrides(base, ["kitchen.hidden_quality=true"])
    assert cfg.kitchen.hidden_quality and not base.kitchen.hidden_quality
    reading = [s for s in stages.STAGES if stages.stage_reads(s, "kitchen")]
    assert reading == ["inference", "trustpomdp", "trustpomdp_continuous", "pomdp"] + [
        "fcp",
        "mep",
    ]
    env_, params = trustor.pool_env(cfg, jnp.zeros(()), jnp.zeros(()), False)
    assert bool(params.env.hide_quality) and not bool(
        trustor.pool_env(base, jnp.zeros(()), jnp.zeros(()), False)[1].env.hide_quality
    )
    with pytest.raises(config.ConfigError, match="kitchen.hidden_quality"):
        config.apply_overrides(base, ["kitchen.hidden_quality=maybe"])
