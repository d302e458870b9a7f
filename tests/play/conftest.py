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
