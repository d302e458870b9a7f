"""Orbax checkpoint round trips: bit-identical restore, resume == uninterrupted, tmp
dirs ignored."""

import json
import os

import jax
import numpy as np
import pytest

try:
    from toy_env import ToyEnv
except ImportError:  # tests/ imported as a package
    from tests.rl.toy_env import ToyEnv

from jaxtrust.rl import checkpoint
from jaxtrust.rl.ppo import PPOConfig, make_train

# default bootstrap_truncation=False path (test_ppo uses True) and lr annealing
CFG = PPOConfig(
    num_envs=8,
    num_steps=8,
    num_minibatches=2,
    update_epochs=2,
    hidden=(16,),
    total_steps=8 * 8 * 4,
    updates_per_chunk=2,
    anneal_lr=True,
)


def _leaves(tree):
    """Leaves with typed keys turned into their raw data, for exact comparison."""
    return [
        np.asarray(
            jax.random.key_data(x)
            if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
            else x
        )
        for x in jax.tree.leaves(tree)
    ]


def _assert_identical(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(_leaves(a), _leaves(b), strict=True):
        assert x.dtype == y.dtype and np.array_equal(x, y)


@pytest.fixture(scope="module")
def engine():
    env = ToyEnv(num_agents=2, max_steps=5)
    init, chunk = make_train(CFG, env, env.default_params())
    return jax.jit(init), jax.jit(chunk)


def test_round_trip_bit_identical(engine, tmp_path):
    init, chunk = engine
    rs, _ = chunk(init(jax.random.key(3)))  # non-trivial params, Adam moments, counts
    checkpoint.save(tmp_path, 2, rs)
    assert checkpoint.latest_step(tmp_path) == 2
    like = init(jax.random.key(99))
    restored = checkpoint.restore(tmp_path, 2, like)
    _assert_identical(restored, rs)
    assert jax.dtypes.issubdtype(restored.key.dtype, jax.dtypes.prng_key)
    assert jax.random.key_impl(restored.key) == jax.random.key_impl(rs.key)


def test_resume_equals_uninterrupted(engine, tmp_path):
    init, chunk = engine
    rs0 = init(jax.random.key(4))
    straight, m_straight = chunk(chunk(rs0)[0])

    rs1, _ = chunk(rs0)
    checkpoint.save(tmp_path, 1, rs1)
    del rs1
    resumed = checkpoint.restore(tmp_path, checkpoint.latest_step(tmp_path), rs0)
    n_compiled = chunk._cache_size()
    resumed, m_resumed = chunk(resumed)
    assert chunk._cache_size() == n_compiled  # restored arrays do not force a recompile
    _assert_identical(resumed, straight)
    _assert_identical(m_resumed, m_straight)


def test_latest_step_ignores_unfinished(engine, tmp_path):
    init, _ = engine
    assert checkpoint.latest_step(tmp_path / "missing") is None
    rs = init(jax.random.key(5))
    checkpoint.save(tmp_path, 1, rs)
    checkpoint.save(tmp_path, 3, rs)
    # an interrupted orbax save leaves "<step>.orbax-checkpoint-tmp-<ts>"; a bare dir
    # has no metadata
    partial = tmp_path / "7.orbax-checkpoint-tmp-1700000000"
    (partial / "default").mkdir(parents=True)
    (partial / "default" / "junk").write_bytes(b"\0" * 10)
    (tmp_path / "9").mkdir()
    assert checkpoint.all_steps(tmp_path) == [1, 3]
    assert checkpoint.latest_step(tmp_path) == 3
    _assert_identical(checkpoint.restore(tmp_path, 3, rs), rs)


def test_write_json_atomic(tmp_path):
    path = tmp_path / "sub" / "m.json"
    checkpoint.write_json(path, {"a": np.float32(1.5), "b": np.arange(3)})
    checkpoint.write_json(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 2}
    assert os.listdir(path.parent) == ["m.json"]  # no tmp leftovers


def test_restore_into_another_shape_names_the_checkpoint(tmp_path):
    checkpoint.save(tmp_path, 0, {"w": np.zeros((3, 4), np.float32)})
    with pytest.raises(checkpoint.CheckpointMismatch, match=r"step 0\) does not match"):
        checkpoint.restore(tmp_path, 0, {"w": np.zeros((3, 5), np.float32)})
    ok = checkpoint.restore(tmp_path, 0, {"w": np.ones((3, 4), np.float32)})
    np.testing.assert_array_equal(ok["w"], np.zeros((3, 4)))
