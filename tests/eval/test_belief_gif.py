"""The belief demo: one episode of a shipped TrustPOMDP learner with its belief traced
and drawn beside the kitchen (jaxtrust.demo, eval.belief_gif)."""

import numpy as np
import pytest
from PIL import Image

from jaxtrust import pretrained
from jaxtrust.demo import main as demo
from jaxtrust.eval import belief_gif, evaluation
from jaxtrust.kitchen.layout import load
from jaxtrust.pipeline.cli import load_run

NAME = "divided_room"


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    run = pretrained.materialise(NAME, tmp_path_factory.mktemp("demo") / NAME)
    return load_run(run), run


def test_the_traced_belief_starts_at_the_prior_and_moves_only_after_put_downs(
    shipped,
):
    cfg, run = shipped
    ep = evaluation.belief_episode(cfg, run, "trustpomdp", "pass_chopped_lettuce")
    steps = load(cfg.layout).max_steps
    assert ep["belief"].shape == (steps, 3) and ep["put_down"].shape == (steps,)
    np.testing.assert_allclose(ep["belief"][0], 0.5)  # Beta(1, 1) before evidence
    np.testing.assert_array_equal(ep["confidence"][0], 0.0)
    moved = np.any(ep["belief"][1:] != ep["belief"][:-1], axis=1)
    assert moved.any() and ep["put_down"].any()
    # the belief the learner knows at step t+1 changes only through a put-down at t
    assert not (moved & ~ep["put_down"][:-1]).any()
    # the same episode as the evaluation's (greedy learner, deterministic partner)
    rewards = evaluation.evaluate_method(
        cfg, run, "trustpomdp", 1, names=("pass_chopped_lettuce",)
    )
    assert ep["return"] == rewards[0, 0, 0]

    frames = belief_gif.frames(ep, load(cfg.layout), "t", every=100)
    assert len(frames) == 5  # steps 0, 100, 200, 300 and the last
    kitchen_w = load(cfg.layout).width * 32
    assert {f.width for f in frames} == {kitchen_w + belief_gif.PANEL_W}


def test_the_demo_writes_one_frame_per_step_and_refuses_bad_input(
    shipped, tmp_path, capsys
):
    _, run = shipped
    out = tmp_path / "b.gif"
    args = ["--run", str(run), "--steps", "12", "--gif", str(out)]
    assert demo(args) == 0
    assert "belief at the end" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.n_frames == 12
    for bad, says in [
        (["--partner", "nobody"], "no such partner"),
        (["--partner", "switch:sideways"], "no switching kind"),
        (["--method", "pomdp"], "not a belief method"),
        (["--seed-index", "4"], "has 4 learners"),
        (["--steps", "0"], "must be positive"),
        (["--partners", str(tmp_path / "none.py")], "no such file"),
    ]:
        assert demo(["--run", str(run), *bad]) == 2
        err = capsys.readouterr().err
        assert says in err and len(err.strip().splitlines()) == 1
    assert demo(["--run", "pretrained:nowhere"]) == 2
    assert "no pretrained run 'nowhere'" in capsys.readouterr().err
    assert demo(["--run", str(tmp_path / "empty")]) == 2
    assert "not a run directory" in capsys.readouterr().err
