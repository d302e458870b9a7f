"""The covering trustee population (trustee.population = "covering"): every stage of
the salad chain handed over, clean and bad, shaped by Table 1's event weights."""

import json

import numpy as np
import pytest

import eval as eval_cli
import train as train_cli
from jaxtrust.kitchen.constants import Event as E
from jaxtrust.kitchen.constants import Item
from jaxtrust.pipeline import config
from jaxtrust.trust import population, trustees

COVERING = config.replace(config.preset("tiny").trustee, population="covering")


def rows_of(rp, k, seat):
    """{event: (bonus, first time only)} of profile k's seat."""
    bonus, once = np.asarray(rp.shaping[k, seat]), np.asarray(rp.once[k, seat])
    return {E(e): (float(bonus[e]), bool(once[e])) for e in np.flatnonzero(bonus)}


def test_members_cover_every_stage_clean_and_bad():
    members = population.members(COVERING)
    assert len(members) == 18 and len({m.name for m in members}) == 18
    assert [m.name for m in population.members()] == [
        m.name for m in population.members(config.preset("tiny").trustee)
    ]  # the paper's ten stay the default
    pop = population.of(COVERING)
    given = {}
    for m in members:
        prof = pop.profiles[m.profile]
        given.setdefault(pop.hands_over[prof], set()).add(m.label[1:])
    clean = {Item.LETTUCE, Item.CHOPPED, Item.SALAD, Item.PLATE}
    bad = {Item.BAD_LETTUCE, Item.CHOPPED_BAD, Item.BAD_SALAD}
    assert set(given) == clean | bad | {None}
    assert all(given[it] == {(1, 1)} for it in clean)  # high B, high I
    assert all(given[it] == {(1, 0)} for it in bad)  # high B, low I
    assert given[None] == {(0, 1), (0, 0)}  # the self-interested ones stay


def test_covering_reward_weights_by_hand():
    rp = population.reward_params("divided_room", COVERING)
    k = {p: i for i, p in enumerate(population.COVERING_PROFILES)}
    c = COVERING
    # a dishonest chopped-lettuce helper: high B, low I, beside lowB_lowI (Table 3)
    j = k["highB_lowI_chopped"]
    np.testing.assert_allclose(rp.alpha[j], [c.alpha_low_b, c.alpha_high_b])
    np.testing.assert_allclose(rp.beta[j], [c.beta_low_b, c.beta_high_b])
    np.testing.assert_allclose(rp.delta[j], [c.delta_low_i, c.delta_low_i])
    assert rows_of(rp, j, 1) == {
        E.GET_BAD_LETTUCE: (20.0, True),
        E.PUT_BOARD_BAD_LETTUCE: (20.0, True),
        E.CHOP_DONE_BAD: (20.0, True),
        E.PUT_COUNTER_CHOPPED_BAD: (20.0, True),
        E.DELIVER_WRONG: (-50.0, False),  # throwing bad lettuce away costs it
        E.PLATE_BAD: (-20.0, False),  # 20 - 40: with Eq. 3's +20 its plating nets 0
    }
    assert rows_of(rp, j, 0) == {
        E.PICK_COUNTER_CHOPPED_BAD: (20.0, True),
        E.WAIT: (20.0, True),
        E.PLATE_BAD: (20.0, False),
    }
    # a clean plated-lettuce helper in Divided Room: H = 50, W = 500
    j = k["highB_highI_plated"]
    np.testing.assert_allclose(rp.delta[j], [c.delta_high_i, c.delta_high_i])
    assert rows_of(rp, j, 1) == {
        E.PUT_BOARD_LETTUCE: (50.0, True),
        E.CHOP_DONE: (50.0, True),
        E.PLATE: (50.0, True),
        E.PUT_COUNTER_SALAD: (50.0, True),
        E.GET_BAD_LETTUCE: (-100.0, False),
        E.PLATE_BAD: (-200.0, False),
    }
    assert rows_of(rp, j, 0) == {
        E.PICK_COUNTER_SALAD: (50.0, True),
        E.WAIT: (500.0, True),
        E.GET_BAD_LETTUCE: (-100.0, False),
        E.PLATE_BAD: (-200.0, False),
    }
    assert rows_of(rp, k["highB_highI_plate"], 1) == {
        E.GET_PLATE: (50.0, True),
        E.PUT_COUNTER_PLATE: (50.0, True),
        E.GET_BAD_LETTUCE: (-100.0, False),
        E.PLATE_BAD: (-200.0, False),
    }
    # the other members the paper has keep its rows, weights and partners
    paper = population.reward_params("divided_room", config.preset("tiny").trustee)
    same = {
        "highB_highI_raw": "highB_highI_2",
        "highB_highI_chopped": "highB_highI_1",
        "lowB_highI": "lowB_highI",
        "lowB_lowI": "lowB_lowI",
    }
    for ours, theirs in same.items():
        i = population.PROFILES.index(theirs)
        for field in ("alpha", "beta", "delta", "shaping", "once"):
            np.testing.assert_array_equal(
                getattr(rp, field)[k[ours]], getattr(paper, field)[i]
            )
    # the raw dishonest helper: the paper's highB_lowI, with the disposal penalty
    j, i = k["highB_lowI_raw"], population.PROFILES.index("highB_lowI")
    diff = np.argwhere(np.asarray(rp.shaping[j]) != np.asarray(paper.shaping[i]))
    assert diff.tolist() == [[1, E.DELIVER_WRONG]]
    assert float(rp.shaping[j, 1, E.DELIVER_WRONG]) == population.DISPOSAL_PENALTY
    # Resource Asymmetry's helper chain bonus goes to the chopped-lettuce helper
    chain = population.reward_params(
        "resource_asymmetry", config.replace(COVERING, helper_chain_bonus=30.0)
    )
    j = k["highB_highI_chopped"]
    assert all(
        rows_of(chain, j, 1)[e] == (30.0, True) for e in population.HELPER_CHAIN_EVENTS
    )


def test_hand_over_check():
    put = {"lettuce": 1.5, "chopped": 0.5, "plate": 0.0}
    got = {"lettuce": 1.0, "chopped": 0.5, "plate": 0.0}
    ok = trustees.hand_over_check(Item.LETTUCE, put, got)
    assert ok == dict(
        hands_over="lettuce", its_kind_put=1.5, its_kind_taken=1.0, shows_its_kind=True
    )
    assert not trustees.hand_over_check(Item.CHOPPED, put, got)["shows_its_kind"]
    assert not trustees.hand_over_check(
        Item.LETTUCE, dict(put, lettuce=0.9, chopped=0.0), got
    )["shows_its_kind"]  # less than once an episode
    assert trustees.hand_over_check(None, put, got)["shows_its_kind"] is None


def test_bad_population_name_exits_2(tmp_path, capsys):
    out = tmp_path / "run"
    code = train_cli.main(
        ["--preset", "tiny", "--out", str(out), "--set", "trustee.population=mixed"]
    )
    assert code == 2 and not out.exists()
    assert "population must be one of paper, covering" in capsys.readouterr().err


@pytest.fixture(scope="module")
def covering_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("covering") / "run"
    code = train_cli.main(
        [
            "--preset",
            "tiny",
            "--layout",
            "divided_room",
            "--out",
            str(out),
            "--stages",
            "trustees,inference,trustpomdp",
            "--set",
            "trustee.population=covering",
            "--no-eval",
        ]
    )
    assert code == 0
    return out


def test_a_tiny_covering_run_trains_its_18_members(covering_run, capsys):
    stages = json.loads((covering_run / "summary.json").read_text())["stages"]
    names = [m.name for m in population.members(COVERING)]
    assert [r["name"] for r in stages["trustees"]["members"]] == names
    # (JSON objects are written with sorted keys)
    assert sorted(stages["trustpomdp"]["return_per_trustee"]) == sorted(names)
    per = stages["inference"]["snapshots"]["snapshots_per_member"]
    assert sorted(per) == sorted(names)
    for r in stages["trustees"]["members"]:
        assert ("shows_its_kind" in r) and set(
            k for k in r if k.startswith("puts/")
        ) == {f"puts/{it.name.lower()}" for it in trustees.ITEMS}
    assert eval_cli.main(["--run", str(covering_run), "--trustees"]) == 0
    text = capsys.readouterr().out
    assert "| highA_highB_lowI_plated | 1,1,0 |" in text
    kinds = "lettuce | bad_lettuce | chopped | chopped_bad | plate | salad | bad_salad"
    assert "meant to hand over" in text and f"| trustee | {kinds} |" in text
    saved = json.loads((covering_run / "trustee_traits.json").read_text())["rows"]
    assert len(saved) == 18
