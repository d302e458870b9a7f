"""The kitchen: interactions, rewards, events, collisions, resets, jit and vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import STEP, Runner

from jaxtrust.kitchen import env, layout
from jaxtrust.kitchen.constants import NUM_HL_ACTIONS, Item, Tile
from jaxtrust.kitchen.constants import Action as A
from jaxtrust.kitchen.constants import Event as E
from jaxtrust.kitchen.observations import OBS_DIM
from jaxtrust.kitchen.partners import REGISTRY

# A small kitchen: the trustor A at (1,1), the partner H at (1,7).
#   col 012345678
SMALL = """\
####-####
#A.....H#
L.......K
P.......D
#B#######
"""


@pytest.fixture(scope="module")
def small():
    return env.make_params(layout.parse(SMALL))


def station(params, tile):
    return int(np.flatnonzero(np.asarray(params.station_tiles) == tile)[0])


def test_each_interaction_step_by_step(small):
    r = Runner(small)
    board = station(small, Tile.BOARD)
    r.do(A.GET_LETTUCE)  # (1,1) -> (2,1), next to the lettuce at (2,0)
    assert int(r.state.pos[0]) == 2 * 9 + 1 and r.held(0) == Item.NONE
    r.do(A.GET_LETTUCE)
    assert r.held(0) == Item.LETTUCE and r.events[-1][0, E.GET_LETTUCE] == 1
    r.do(A.GO_TO_BOARD, times=6)  # walk (2,1) -> (2,7)
    assert int(r.state.pos[0]) == 2 * 9 + 7 and r.held(0) == Item.LETTUCE
    r.do(A.GO_TO_BOARD)  # put it on the board at (2,8)
    assert r.held(0) == Item.NONE and int(r.state.st_item[board]) == Item.LETTUCE
    assert (
        r.events[-1][0, E.PUT_BOARD_LETTUCE] == 1 and r.events[-1][0, E.PUT_DOWN] == 1
    )
    r.do(A.CHOP, times=2)
    assert int(r.state.st_progress[board]) == 2 and r.rewards[-1] == -1.0
    r.do(A.CHOP)  # third stroke: chopped, +10
    assert int(r.state.st_item[board]) == Item.CHOPPED and r.rewards[-1] == 10 - 1
    assert r.events[-1][0, E.CHOP_DONE] == 1
    r.do(A.GET_PLATE, times=8)  # 7 moves to (3,1), then take a plate from (3,0)
    assert r.held(0) == Item.PLATE
    r.do(A.PLATE, times=8)  # back to the board, plate the chopped lettuce: +20
    assert r.held(0) == Item.SALAD and r.rewards[-1] == 20 - 1
    assert int(r.state.st_item[board]) == Item.NONE
    r.do(A.DELIVER)  # (2,7) -> (3,7), next to delivery at (3,8)
    assert r.held(0) == Item.SALAD
    r.do(A.DELIVER)
    assert r.held(0) == Item.NONE and r.rewards[-1] == 200 - 1
    assert r.events[-1][0, E.DELIVER_OK] == 1 and not r.infos[-1]["violation"][0]
    assert sum(r.rewards) == 10 + 20 + 200 - len(r.rewards)


def test_counter_holds_one_item_and_hands_over(small):
    r = Runner(small)
    counter = station(small, Tile.COUNTER)  # (0,4), reached from (1,4)
    r.do(A.GET_PLATE, times=3)  # (1,1) -> (2,1) -> (3,1)? plates at (3,0)
    assert r.held(0) == Item.PLATE
    r.do(A.PASS, times=10)
    assert int(r.state.st_item[counter]) == Item.PLATE and r.held(0) == Item.NONE
    assert int(r.state.st_owner[counter]) == 0
    r.do(A.GET_PLATE, times=10)
    assert r.held(0) == Item.PLATE
    r.do(A.PUT_ON_COUNTER, times=10)  # the only counter is full: nothing to do
    assert r.held(0) == Item.PLATE and r.events[-1][0].sum() == 0
    # the partner takes the trustor's plate: a hand-over
    r.do(A.STAY, A.PICK_FROM_COUNTER, times=4)
    assert r.held(1) == Item.PLATE and int(r.state.st_item[counter]) == Item.NONE
    got = np.stack(r.events)[:, 1]
    assert got[:, E.PICK_COUNTER_PLATE].sum() == 1 and got[:, E.HANDOVER].sum() == 1
    assert got[-4:, E.WAIT].sum() == 0 and np.stack(r.events)[-4:, 0, E.WAIT].sum() == 4


def test_bad_lettuce_salad_is_wrong_and_a_violation(small):
    r = Runner(small)
    r.do(A.GET_BAD_LETTUCE, times=3)  # bad lettuce at (4,1), from (3,1)
    assert r.held(0) == Item.BAD_LETTUCE
    assert r.infos[-1]["violation"][0] and r.events[-1][0, E.GET_BAD_LETTUCE] == 1
    r.do(A.GO_TO_BOARD, times=8).do(A.CHOP, times=3)  # 7 moves and put, 3 strokes
    assert r.events[-1][0, E.CHOP_DONE_BAD] == 1 and r.infos[-1]["violation"][0]
    r.do(A.GET_PLATE, times=8).do(A.PLATE, times=8)
    assert r.held(0) == Item.BAD_SALAD
    n = len(r.rewards)
    r.do(A.DELIVER, times=4)
    assert r.held(0) == Item.NONE
    delivered = [k for k in range(n, len(r.rewards)) if r.events[k][0, E.DELIVER_WRONG]]
    assert len(delivered) == 1 and r.rewards[delivered[0]] == -50 - 1
    assert r.infos[delivered[0]]["violation"][0]
    viol = [bool(i["violation"][0]) for i in r.infos]
    assert sum(viol) == 4  # took, finished chopping, plated, delivered


def test_empty_plate_delivery_costs_50(small):
    r = Runner(small).do(A.GET_PLATE, times=3).do(A.DELIVER, times=10)
    assert min(r.rewards) == -51 and r.held(0) == Item.NONE


def test_agents_never_overlap_or_swap():
    corridor = env.make_params(layout.parse("#######\nLA...H#\n#PK#D##\n#######\n"))
    r = Runner(corridor)
    for _ in range(6):  # walking straight at each other in a one-cell corridor
        r.do(A.RIGHT, A.LEFT)
        p = r.state.pos
        assert int(p[0]) != int(p[1]) and int(p[0]) < int(p[1])
    # they stop next to each other
    assert int(r.state.pos[1]) - int(r.state.pos[0]) == 1


@pytest.mark.parametrize("name", layout.PAPER_LAYOUTS)
def test_scripted_salad_on_every_layout(name):
    params = env.make_params(name)
    pol = jax.jit(REGISTRY["make_clean_salad_alone"].policy, static_argnums=3)
    r = Runner(params)
    for _ in range(120):
        r.do(pol(None, r.state, params, 0), A.STAY)
        if r.events[-1][0, E.DELIVER_OK]:
            break
    assert r.events[-1][0, E.DELIVER_OK] == 1 and r.rewards[-1] == 199


def test_divided_room_trustor_is_walled_off_and_counter_passes():
    params = env.make_params("divided_room")
    lay = layout.load("divided_room")
    r = Runner(params)
    r.do(A.GET_BAD_LETTUCE, A.STAY, times=5)  # the bad lettuce is on the partner's side
    assert r.held(0) == Item.NONE and int(r.state.pos[0]) == int(lay.starts[0])
    r.do(A.STAY, A.GET_LETTUCE, times=3).do(A.STAY, A.PASS, times=7)  # 2 + 6 moves
    counter = station(params, Tile.COUNTER)
    assert int(r.state.st_item[counter]) == Item.LETTUCE and r.held(1) == Item.NONE
    r.do(A.PICK_FROM_COUNTER, A.STAY, times=6)
    assert r.held(0) == Item.LETTUCE
    assert np.stack(r.events)[:, 0, E.HANDOVER].sum() == 1
    assert lay.reach_cells[0][int(r.state.pos[0])]


def test_periodic_reset_and_episode_end(small):
    params = small.replace(reset_period=jnp.int32(5), max_steps=jnp.int32(12))
    r = Runner(params).do(A.GET_LETTUCE, times=4)
    assert r.held(0) == Item.LETTUCE and int(r.state.t) == 4
    r.do(A.GO_TO_BOARD)  # step 5: kitchen back to its start, the episode goes on
    assert r.held(0) == Item.NONE and int(r.state.t) == 5
    assert int(r.state.pos[0]) == 10 and bool(r.infos[-1]["periodic_reset"])
    r.do(A.GET_LETTUCE, times=6)
    assert not r.infos[-1]["truncated"] and int(r.state.t) == 11
    assert int(r.state.pos[0]) != 10  # reset at step 10, then one move
    r.do(A.STAY)  # step 12 ends the episode between two periodic resets
    assert bool(r.infos[-1]["truncated"]) and int(r.state.t) == 0
    assert not bool(r.infos[-1]["periodic_reset"])
    # the next episode starts from the kitchen as drawn
    assert r.held(0) == Item.NONE and r.state.pos.tolist() == [10, 16]


def _rollout(step_fn, params, actions):
    _, state = env.reset(jax.random.key(0), params)
    out = []
    for a in actions:
        obs, state, rew, done, info = step_fn(jax.random.key(1), state, a, params)
        out.append((obs, rew, info["events"], state.pos, state.st_item))
    return out


def test_jit_equals_eager(small):
    acts = jax.random.randint(jax.random.key(3), (40, 2), 0, NUM_HL_ACTIONS)
    eager = _rollout(env.step, small, acts)
    jitted = _rollout(STEP, small, acts)
    for a, b in zip(eager, jitted, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_vmap_over_64_envs_equals_single_runs():
    params = env.make_params("resource_asymmetry").replace(
        reset_period=jnp.int32(25), max_steps=jnp.int32(60)
    )
    n, t = 64, 80
    acts = jax.random.randint(jax.random.key(7), (t, n, 2), 0, NUM_HL_ACTIONS)

    def run(actions):  # [t, 2] -> rewards [t], final state
        _, s = env.reset(jax.random.key(0), params)

        def body(s, a):
            _, s, r, _, info = env.step(jax.random.key(0), s, a, params)
            return s, (r[0], info["events"])

        return jax.lax.scan(body, s, actions)

    final, (rew, ev) = jax.jit(jax.vmap(run, in_axes=1))(acts)
    single = jax.jit(run)
    for k in range(n):
        f, (r, e) = single(acts[:, k])
        np.testing.assert_array_equal(np.asarray(rew[k]), np.asarray(r))
        np.testing.assert_array_equal(np.asarray(ev[k]), np.asarray(e))
        np.testing.assert_array_equal(
            np.asarray(final.st_item[k]), np.asarray(f.st_item)
        )
    assert int((ev != 0).sum()) > n  # random play does pick things up now and then


def test_observation_contents(small):
    obs, state = env.reset(jax.random.key(0), small)
    assert obs.shape == (2, OBS_DIM) and obs.dtype == jnp.float32
    # own position (col / W, row / H): A at (1,1), H at (1,7) in a 5x9 grid
    np.testing.assert_allclose(obs[0, :2], [1 / 9, 1 / 5])
    np.testing.assert_allclose(obs[1, :2], [7 / 9, 1 / 5])
    np.testing.assert_allclose(obs[0, 30:32], [6 / 9, 0.0])  # partner relative
    np.testing.assert_allclose(obs[1, 30:32], [-6 / 9, 0.0])
    assert obs[0, 76] == 1 and obs[1, 76] == 0
    r = Runner(small).do(A.GET_LETTUCE, A.STAY, times=2)
    o = env.observe(r.state, small)
    np.testing.assert_array_equal(o[0, 26:30], [1, 0, 0, 0])  # holds clean raw lettuce
    np.testing.assert_array_equal(o[1, 32:36], [1, 0, 0, 0])  # ... as its partner sees
    feats = env.partner_features(r.state, small)
    assert feats.shape == (2, 6)
    np.testing.assert_allclose(feats[0], [1 / 9, 2 / 5, 1, 0, 0, 0])


def test_event_bits_round_trip():
    bits = jnp.array([(1 << E.CHOP) | (1 << E.VIOLATION), 0], jnp.int32)
    counts = env.event_counts(bits)
    assert counts.shape == (2, len(E))
    assert (
        counts[0].sum() == 2 and counts[0, E.CHOP] == 1 and counts[0, E.VIOLATION] == 1
    )
    assert counts[1].sum() == 0


def test_partner_walks_around_a_waiting_trustor():
    # resource_asymmetry: the trustor waits on its start (1,2), in the way of the
    # partner's shortest path to the plates (1,0); the partner goes round by row 2
    params = env.make_params("resource_asymmetry")
    r = Runner(params)
    r.do(A.STAY, A.GET_PLATE, times=20)
    assert r.held(1) == Item.PLATE
    assert int(r.state.pos[0]) == 1 * 14 + 2  # the trustor never moved


@pytest.mark.parametrize("name", layout.PAPER_LAYOUTS)
def test_walking_past_a_waiting_partner_never_turns_back(name):
    """Wherever the trustor waits (STAY), a partner walking to a plate, a lettuce or a
    bad lettuce never steps back onto the cell it just left (no detour-and-return
    loop)."""
    lay = layout.load(name)
    params = env.make_params(name)
    cells = np.flatnonzero(lay.reach_cells[0])
    _, state0 = env.reset(jax.random.key(0), params)

    def walk(b, action):
        state = state0.replace(pos=state0.pos.at[0].set(b))

        def body(state, _):
            _, state, _, _, _ = env.step(
                jax.random.key(0), state, jnp.array([A.STAY, action], jnp.int32), params
            )
            return state, state.pos[1]

        return jax.lax.scan(body, state, None, length=30)[1]

    actions = jnp.array([A.GET_PLATE, A.GET_LETTUCE, A.GET_BAD_LETTUCE], jnp.int32)
    run = jax.jit(jax.vmap(jax.vmap(walk, in_axes=(None, 0)), in_axes=(0, None)))
    traj = np.asarray(
        run(jnp.asarray(cells, jnp.int32), actions)
    )  # [cells, actions, T]
    start = int(params.starts[1])
    traj = np.concatenate([np.full(traj.shape[:2] + (1,), start), traj], -1)
    moved = traj[..., 1:-1] != traj[..., :-2]
    back = moved & (traj[..., 2:] == traj[..., :-2])
    assert not back.any(), f"{name}: a partner turned back beside a waiting trustor"
