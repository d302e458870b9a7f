"""The play tests' tiny run (trained once per test run) and a server over it.

The run trains the stages the TrustPOMDP learner needs only (trustees, inference,
trustpomdp): the scripted participant (slot 0, square row 0) plays TrustPOMDP in its
first task and the still teammate in the introduction, the only pools the app
compiles here; the missing pomdp, fcp and mep are what the command line refuses."""

import pytest

import train

# the tiny preset on divided_room, one seed, the stages of the TrustPOMDP learner
TRAIN = "--preset tiny --seeds 1 --layout divided_room --no-eval --stages " + ",".join(
    ("trustees", "inference", "trustpomdp")
)


@pytest.fixture(scope="package")
def play_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("play") / "run"
    assert train.main([*TRAIN.split(), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="package")
def pools(play_run):
    """The compiled pools of the scripted participant: {(layout, method): Pool}."""
    from jaxtrust.pipeline.cli import load_run
    from jaxtrust.play.engine import STILL, Pool

    cfg = load_run(play_run)
    return {
        ("divided_room", m): Pool(cfg, play_run, m, slots=2)
        for m in ("trustpomdp", STILL)
    }


# a salad by arrows alone in divided_room's right half: lettuce (1, 12), the board
# above (1, 7) with 3 chops, the plates below (3, 7), the delivery below (3, 10)
SALAD = (
    ["right"] * 3  # two moves, the dispenser: lettuce
    + ["left"] * 4  # to (1, 7)
    + ["up"] * 5  # put it on the board, three chops, take the chopped lettuce
    + ["down"] * 3  # to (3, 7), the plates: plated
    + ["right"] * 3  # to (3, 10)
    + ["down"]  # the delivery
)


@pytest.fixture
def salad():
    """The keys of one salad from H's start to its delivery (SALAD)."""
    return list(SALAD)
