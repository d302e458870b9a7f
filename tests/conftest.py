"""Shared fixtures: compiled kitchen functions, reused across tests.

The tests compile as the tiny preset does (RunConfig.fast_compile): their time is
XLA compilation, not running."""

import atexit
import os
import shutil
import tempfile

from jaxtrust.rl.devices import FAST_COMPILE_FLAGS

# one XLA compilation cache per pytest run (JAX's persistent cache), made by the
# first process that reads this file and inherited by the xdist workers and the
# subprocesses the tests start: the many tiny runs compile the same programs, and a
# program compiled once is loaded by the others; removed when its maker exits
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="jaxtrust-test-xla-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)

# one host device: the tests' runs keep their seeds on one device (the split over two
# is tested in a subprocess, tests/pipeline/test_pipeline.py)
os.environ["XLA_FLAGS"] = " ".join(
    [
        os.environ.get("XLA_FLAGS", ""),
        *FAST_COMPILE_FLAGS,
        "--xla_force_host_platform_device_count=1",
    ]
).strip()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

from jaxtrust.kitchen import env  # noqa: E402

STEP = jax.jit(env.step)
RESET = jax.jit(env.reset)


class Runner:
    """Play joint actions through the jitted step, keeping what happened."""

    def __init__(self, params):
        self.params = params
        _, self.state = RESET(jax.random.key(0), params)
        self.rewards, self.events, self.infos = [], [], []

    def do(self, a0, a1=0, times=1):
        for _ in range(times):
            _, self.state, r, _, info = STEP(
                jax.random.key(0),
                self.state,
                jnp.array([a0, a1], jnp.int32),
                self.params,
            )
            self.rewards.append(float(r[0]))
            self.events.append(env.event_counts(info["events"]))
            self.infos.append(info)
        return self

    def held(self, agent):
        return int(self.state.held[agent])


@pytest.fixture
def runner():
    return Runner


def pytest_collection_modifyitems(config, items):
    """With pytest-xdist's `--dist loadgroup` (pyproject's addopts): every test file is
    one group, so that its module fixtures compile once, and the tests that read the
    tiny run (tests/pipeline's package fixture) are one, so that it trains once, and
    so are tests/play's (their own tiny run)."""
    for item in items:
        path = item.path.relative_to(config.rootpath)
        package = path.parts[:2] == ("tests", "pipeline")
        tiny = package and "tiny_run" in item.fixturenames
        group = "tests/pipeline: tiny_run" if tiny else str(path)
        if path.parts[:2] == ("tests", "play"):
            group = "tests/play"
        item.add_marker(pytest.mark.xdist_group(group))
