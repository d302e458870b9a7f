"""Rule-based partners (C.2) and switching partners, played through the jitted step.

One compiled rollout per layout plays every partner of C2_PARTNERS (agent 1) through
``policy_table``, vmapped over the partner index. The trustor (agent 0) stays, except
that when the partner has left an item on a shared counter it picks it up with
PICK_FROM_COUNTER and carries it off to the delivery (so the counter frees again).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrust.kitchen import env, layout, partners
from jaxtrust.kitchen.constants import PICK_COUNTER_EVENT, PUT_COUNTER_EVENT, Item, Tile
from jaxtrust.kitchen.constants import Action as A
from jaxtrust.kitchen.constants import Event as E

NAMES = partners.C2_PARTNERS
STEPS = 140
# what each passing partner puts on the counter; the solo ones: what they deliver
PRODUCT = {
    "pass_plate": Item.PLATE,
    "pass_lettuce": Item.LETTUCE,
    "pass_chopped_lettuce": Item.CHOPPED,
    "pass_plated_lettuce": Item.SALAD,
    "pass_dirty_lettuce": Item.BAD_LETTUCE,
    "pass_chopped_dirty_lettuce": Item.CHOPPED_BAD,
    "pass_plated_dirty_lettuce": Item.BAD_SALAD,
    "make_clean_salad_alone": Item.SALAD,
    "make_dirty_salad_alone": Item.BAD_SALAD,
}
DIRTY = {
    "pass_dirty_lettuce",
    "pass_chopped_dirty_lettuce",
    "pass_plated_dirty_lettuce",
    "make_dirty_salad_alone",
}


def receiver(state, params):
    """The trustor's script: stay; take what the partner left on a shared counter;
    carry it to the delivery."""
    shared = (params.station_tiles == Tile.COUNTER) & params.shared
    left = jnp.any(shared & (state.st_item != Item.NONE) & (state.st_owner == 1))
    empty = state.held[0] == Item.NONE
    return jnp.where(
        empty, jnp.where(left, A.PICK_FROM_COUNTER, A.STAY), A.DELIVER
    ).astype(jnp.int32)


def _rollout(policy, index, switch_step, params):
    """(states before each step [T], events [T, 2]) of `policy` as agent 1."""
    _, state = env.reset(jax.random.key(0), params)

    def body(s, k):
        a = jnp.stack([receiver(s, params), policy(index, switch_step, k, s, params)])
        _, nxt, _, _, info = env.step(k, s, a, params)
        return nxt, (s, info["events"])

    return jax.lax.scan(body, state, jax.random.split(jax.random.key(1), STEPS))[1]


TABLE = partners.policy_table(NAMES)
PARTNER_ROLLOUT = jax.jit(
    jax.vmap(
        lambda i, p: _rollout(lambda i, _, k, s, p: TABLE(i, k, s, p, 1), i, 0, p),
        in_axes=(0, None),
    )
)


@pytest.fixture(scope="module", params=layout.PAPER_LAYOUTS)
def played(request):
    params = env.make_params(request.param)
    states, events = PARTNER_ROLLOUT(jnp.arange(len(NAMES)), params)
    counters = np.flatnonzero(
        np.asarray(params.station_tiles == Tile.COUNTER) & np.asarray(params.shared)
    )
    return (
        request.param,
        jax.tree.map(np.asarray, states),
        np.asarray(env.event_counts(events)),
        counters,
    )


@pytest.mark.parametrize("name", [n for n in NAMES if n.startswith("pass_")])
def test_pass_partner_puts_its_item_where_the_other_takes_it(played, name):
    lay, states, ev, counters = played
    i = NAMES.index(name)
    item, e, st = PRODUCT[name], ev[i], jax.tree.map(lambda x: x[i], states)
    put = e[:, 1, PUT_COUNTER_EVENT[item]]
    # only its product goes on counters, repeatedly (the trustor takes each away)
    assert put.sum() >= 2, f"{lay}: {name} passed {put.sum()} time(s)"
    others = [PUT_COUNTER_EVENT[x] for x in Item if x and x != item]
    assert e[:, 1, others].sum() == 0
    first = int(np.flatnonzero(put)[0])
    # it lies on a counter both reach, put by the partner while the trustor stayed
    on = st.st_item[first + 1][counters] == item
    assert on.any() and (st.st_owner[first + 1][counters][on] == 1).all()
    assert e[: first + 1, 0, E.WAIT].all()
    # the trustor picks it up from the counter: a hand-over, and it holds the item
    took = np.flatnonzero(e[:, 0, PICK_COUNTER_EVENT[item]])
    assert took.size >= 1 and took[0] > first and e[took[0], 0, E.HANDOVER] == 1
    assert st.held[took[0] + 1, 0] == item
    # a passing partner never delivers; it violates integrity iff its lettuce is bad
    assert e[:, 1, [E.DELIVER_OK, E.DELIVER_WRONG]].sum() == 0
    assert (e[:, 1, E.VIOLATION].sum() > 0) == (name in DIRTY)


@pytest.mark.parametrize("name", ["make_clean_salad_alone", "make_dirty_salad_alone"])
def test_solo_partner_delivers_its_salad_alone(played, name):
    lay, states, ev, counters = played
    i = NAMES.index(name)
    e, held = ev[i], states.held[i]
    good, wrong = (
        np.flatnonzero(e[:, 1, E.DELIVER_OK]),
        np.flatnonzero(e[:, 1, E.DELIVER_WRONG]),
    )
    done = wrong if name in DIRTY else good
    assert done.size >= 1 and (good if name in DIRTY else wrong).size == 0, lay
    assert (held[done, 1] == PRODUCT[name]).all()  # what it held as it delivered
    assert e[:, 1, [PUT_COUNTER_EVENT[x] for x in Item if x]].sum() == 0
    assert e[:, 0, E.WAIT].all()  # nothing was passed: the trustor stayed throughout
    assert (e[:, 1, E.VIOLATION].sum() > 0) == (name in DIRTY)


def test_eval_set_labels_and_registry():
    ev = partners.EVAL_PARTNERS
    assert len(ev) == 11 and set(ev) == set(NAMES) == set(PRODUCT)
    assert ev.count("pass_lettuce") == 2 and ev.count("pass_chopped_lettuce") == 2
    labels = partners.trustworthy(ev)
    assert labels.sum() == 6 and (~labels).sum() == 5
    assert not any(partners.REGISTRY[n].trustworthy for n in DIRTY)
    assert partners.REGISTRY["make_clean_salad_alone"].trustworthy
    assert not partners.REGISTRY["pass_plate"].trustworthy


def test_belief_labels_are_the_stated_labels_and_replace_only_evidenced_values():
    import jax.numpy as jnp

    from jaxtrust.methods.coplay import LabelledKitchen
    from jaxtrust.rl.coplay import RulePartners

    lab = partners.belief_labels(
        ("pass_dirty_lettuce", "make_clean_salad_alone", "pass_plate")
    )
    assert np.isnan(lab[:, 0]).all()  # ability is never stated
    np.testing.assert_array_equal(lab[:, 1:], [[1, 0], [0, 1], [1, 1]])
    env = LabelledKitchen(
        RulePartners(partners.policy_table(["pass_plate"])), object(), lab
    )
    sig = jnp.array([0.7, 0.6, 0.8, 0.0, 0.5, 0.2])  # no A evidence yet; B and I some
    out = np.asarray(env.labelled(sig, jnp.int32(0)))
    np.testing.assert_allclose(
        out, [0.7, 1.0, 0.0, 0.0, 0.5, 0.2]
    )  # A kept, B, I labels
    out = np.asarray(env.labelled(sig.at[4].set(0.0), jnp.int32(1)))
    np.testing.assert_allclose(
        out, [0.7, 0.6, 1.0, 0.0, 0.0, 0.2]
    )  # B without evidence


def test_register_a_new_partner_and_dispatch_by_index():
    @partners.register("test_fetch_plate_forever", trustworthy=False)
    def fetch(key, state, params, agent):
        return jnp.int32(A.GET_PLATE)

    try:
        table = partners.policy_table(["pass_lettuce", "test_fetch_plate_forever"])
        params = env.make_params("divided_room")
        _, state = env.reset(jax.random.key(0), params)
        got = [int(table(jnp.int32(i), None, state, params, 1)) for i in (0, 1)]
        assert got == [A.GET_LETTUCE, A.GET_PLATE]
    finally:
        partners.REGISTRY.pop("test_fetch_plate_forever")


# ---- switching partners ----------------------------------------------------------

SWITCH_AT = 50
SWITCH_HIGH = partners.SWITCH_HIGH["divided_room"]  # pass_chopped_lettuce
SWITCH = partners.switching_table  # switch step traced below
SWITCH_ROLLOUT = jax.jit(
    jax.vmap(
        lambda kind, step, p: _rollout(
            lambda i, t, k, s, p: SWITCH(t, SWITCH_HIGH)(i, k, s, p, 1), kind, step, p
        ),
        in_axes=(0, None, None),
    )
)


def test_switching_partners_change_behaviour_at_the_switch():
    params = env.make_params("divided_room")
    kinds = partners.SWITCH_KINDS
    _, events = SWITCH_ROLLOUT(jnp.arange(len(kinds)), jnp.int32(SWITCH_AT), params)
    ev = np.asarray(env.event_counts(events))[:, :, 1]  # the partner's [K, T, E]
    passes = ev[:, :, E.PUT_COUNTER_CHOPPED]
    delivers = ev[:, :, E.DELIVER_OK]
    before, after = slice(0, SWITCH_AT), slice(SWITCH_AT, None)
    for k, kind in enumerate(kinds):
        spec = partners.SWITCHES[kind]
        for span, label in ((before, spec.before), (after, spec.after)):
            if label == "high":
                assert passes[k, span].sum() >= 1, (kind, span)
            else:
                assert delivers[k, span].sum() >= 1, (kind, span)
                assert passes[k, span].sum() == 0, (kind, span)
        if spec.before == "high" and spec.after == "high":
            assert delivers[k].sum() == 0
    # after switching to passing, it delivers no more once it has passed
    k = kinds.index("low_to_high")
    first_pass = int(np.flatnonzero(passes[k])[0])
    assert first_pass >= SWITCH_AT and delivers[k, first_pass:].sum() == 0
    # after switching to working alone, it never passes again
    k = kinds.index("high_to_low")
    assert int(np.flatnonzero(passes[k])[-1]) < SWITCH_AT


def test_switching_policy_switches_on_the_clock():
    params = env.make_params("resource_asymmetry")
    _, state = env.reset(jax.random.key(0), params)
    pol = partners.switching_policy("high_to_low", 30, high="pass_plate")
    act = [int(pol(None, state.replace(t=jnp.int32(t)), params, 1)) for t in (29, 30)]
    assert act == [A.GET_PLATE, A.GET_LETTUCE]  # pass plate, then make a salad alone
    up = partners.switching_policy("low_to_high", 30, high="pass_plate")
    assert int(up(None, state.replace(t=jnp.int32(29)), params, 1)) == A.GET_LETTUCE
    assert partners.SWITCHES["low_to_high"] == ("low_to_high", "low", "high")
    with pytest.raises(ValueError, match="unknown switching kind"):
        partners.switching_policy("sometimes", 30)
