"""The stage records and the one runner of every stage (rl.runner): a toy stage trains,
saves, resumes from its checkpoint, and a StageSet answers what each stage reads."""

import json

import jax.numpy as jnp
import pytest

from jaxtrust.rl.runner import Built, Program, Stage, StageSet, train_stage


def _counter(chunks: int, calls: list):
    """A stage whose carry counts the chunks run; save records the final count."""

    def chunk(c):
        calls.append(1)
        return c + 1, {"finite": jnp.ones((1,), bool), "value": c}

    def build(cfg, run_dir, resume, log=print):
        return Built(
            Program(lambda: jnp.int32(cfg["start"]), chunk, chunks, 10),
            lambda m: ({"value": int(m["value"])}, ""),
            context="ctx",
        )

    def save(cfg, run_dir, carry, context, summary):
        return {
            "final": int(carry),
            "context": context,
            "last": summary["last_metrics"],
        }

    return Stage("count", build, save)


def test_train_stage_builds_runs_saves_and_resumes(tmp_path):
    calls = []
    stage = _counter(4, calls)
    summary = train_stage(stage, {"start": 3}, tmp_path, False, log=lambda m: None)
    assert summary["final"] == 7 and summary["context"] == "ctx"
    assert summary["env_steps"] == 40 and summary["last"]["value"] == 6
    text = (tmp_path / "metrics.jsonl").read_text()
    rows = [json.loads(r) for r in text.splitlines()]
    assert [r["chunk"] for r in rows] == [1, 2, 3, 4]
    # resumed: the checkpoint of chunk 4 is the last, so no chunk runs again
    calls.clear()
    again = train_stage(stage, {"start": 3}, tmp_path, True, log=lambda m: None)
    assert again["final"] == 7 and again["resumed_from"] == 4 and not calls
    # a longer program resumes from chunk 4 and runs only the rest
    longer = _counter(6, calls)
    more = train_stage(longer, {"start": 3}, tmp_path, True, log=lambda m: None)
    assert more["final"] == 9 and len(calls) == 2


def _stage(name, needs=(), reads=(), ignores=(), method=False):
    return Stage(name, None, None, needs, reads, ignores, method)


def test_a_stage_set_knows_order_needs_and_what_each_stage_reads():
    game = StageSet(
        _stage("pop", reads=("seed", "pop")),
        _stage("learn", ("pop",), ("seed", "learn", "pop"), ("learn.noise",), True),
        _stage("other", reads=("seed", "learn"), method=True),
    )
    assert game.names == ("pop", "learn", "other")
    assert game.methods == ("learn", "other")
    assert game.needs == {"learn": ("pop",)}
    assert game.reads("learn", "learn.lr") and not game.reads("pop", "learn.lr")
    assert not game.reads("learn", "learn.noise") and game.reads("other", "learn.noise")
    assert not game.reads("learn", "learn.noise.scale")  # inside an ignored field
    assert game.reads("pop", "new_top_level")  # named by no stage: read by all
    assert not game.reads("pop", "preset", unread=("preset",))
    with pytest.raises(ValueError, match="needs pop, not an earlier stage"):
        StageSet(_stage("learn", ("pop",)), _stage("pop"))
    with pytest.raises(ValueError, match="share a name"):
        StageSet(_stage("a"), _stage("a"))


def test_the_kitchen_and_coin_stages_are_records_of_one_interface():
    from jaxtrust.coins.config import COINS
    from jaxtrust.pipeline.stages import KITCHEN

    assert KITCHEN.names == (
        "trustees",
        "inference",
        "trustpomdp",
        "trustpomdp_continuous",
        "pomdp",
        "fcp",
        "mep",
    )
    assert KITCHEN.methods == KITCHEN.names[2:]
    assert COINS.names == ("coin_partners", "inference", "trustpomdp", "pomdp")
    assert COINS.needs["trustpomdp"] == ("coin_partners", "inference")
    # only the belief learners read the gates; FCP and MEP own their populations
    assert KITCHEN.reads("trustpomdp", "trustor.gate_noise")
    assert not KITCHEN.reads("pomdp", "trustor.gate_noise")
    assert not KITCHEN.reads("trustpomdp_continuous", "trustor.ppo.gate_prior")
    assert KITCHEN["fcp"].parts == ("fcp_population",)
    assert all(callable(s.build) and callable(s.save) for s in (*KITCHEN, *COINS))
