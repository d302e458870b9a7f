"""The learner programs' device mesh (rl.devices): --mesh parsing and its checks, and
toy PPO in subprocesses with four host devices: rows over 'replicate', envs over 'env',
and a carry saved on four devices restored on two and on one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxtrust.rl import devices
from jaxtrust.rl.devices import (
    FAST_COMPILE_FLAGS as FAST_COMPILE,
)
from jaxtrust.rl.devices import MeshError, MeshSpec, check_mesh, parse_mesh

HERE = Path(__file__).parent


def test_parse_mesh():
    assert parse_mesh("replicate=4,env=2") == MeshSpec(4, 2)
    assert parse_mesh("env=2") == MeshSpec(None, 2)
    assert parse_mesh(" replicate = 3 ") == MeshSpec(3, 1)


@pytest.mark.parametrize(
    "text, says",
    [
        ("replicate=0", "replicate=0 must be at least 1"),
        ("env=two", "env='two' is not an integer"),
        ("batch=2", "give replicate=R and/or env=E"),
        ("replicate=2,replicate=2", "replicate given twice"),
        ("4", "give replicate=R and/or env=E"),
    ],
)
def test_bad_mesh_is_one_message(text, says):
    with pytest.raises(MeshError, match=says):
        parse_mesh(text)


def test_check_mesh_names_both_numbers():
    with pytest.raises(MeshError, match="replicate=3 does not divide the 4 learner"):
        check_mesh(MeshSpec(3, 1), 4, 16)
    with pytest.raises(MeshError, match="env=3 does not divide num_envs=16"):
        check_mesh(MeshSpec(1, 3), 4, 16)
    with pytest.raises(MeshError, match="needs 64 devices"):
        check_mesh(MeshSpec(8, 8), 8, 16)
    check_mesh(MeshSpec(None, 1), 3, 16)  # the default takes what divides


def test_default_layout_on_one_device_is_none():
    if len(__import__("jax").devices()) == 1:
        assert devices.layout(4, 16) is None


def _run(tmp, n: int, *jobs) -> dict:
    """mesh_run.py's jobs in one process with n host devices: {name: its record}."""
    flags = " ".join((f"--xla_force_host_platform_device_count={n}", *FAST_COMPILE))
    out = subprocess.run(
        [sys.executable, str(HERE / "mesh_run.py"), str(tmp), *jobs],
        env=dict(os.environ, XLA_FLAGS=flags),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    recs = [json.loads(line) for line in out.stdout.splitlines() if line[:1] == "{"]
    return {r["job"].split(":")[1]: r for r in recs}


def _leaves(path) -> list[np.ndarray]:
    with np.load(path) as z:
        return [z[k] for k in sorted(z.files, key=lambda k: int(k.split("_")[1]))]


def _max_rel(a, b) -> float:
    return max(
        float(np.max(np.abs(x - y)) / np.max(np.abs(x)))
        for x, y in zip(a, b, strict=True)
    )


@pytest.mark.slow
def test_rows_and_envs_sharded_match_one_device_and_resume_anywhere(tmp_path):
    """Four toy learners, 3 PPO updates. Rows over 4 devices (one each) against each
    row trained alone, the same per-device shapes; envs over 4 devices (XLA averages
    the gradients and advantage statistics across them) and 2 x 2 against the four
    rows on one device. Within 1e-5 relative (the largest |difference| of a leaf
    over its largest |value|): the partitioned programs sum in another order. Then
    the carry saved on 4 devices (2 x 2) is restored on 2 and on 1, identical, and
    trains on alike."""
    four = _run(
        tmp_path,
        4,
        "train:rep4:replicate=4",
        "train:env4:env=4",
        "save:both:replicate=2,env=2",
        "layout:default:env=1",
    )
    one = _run(tmp_path, 1, "alone:alone", "train:one", "resume:r1:replicate=1:both")
    two = _run(tmp_path, 2, "resume:r2:replicate=2:both")
    assert one["one"]["mesh"] == {"replicate": 1, "env": 1}
    leaves = lambda name: _leaves(tmp_path / f"{name}.npz")  # noqa: E731
    for name, shape, ref in (
        ("rep4", {"replicate": 4, "env": 1}, "alone"),
        ("env4", {"replicate": 1, "env": 4}, "one"),
        ("both", {"replicate": 2, "env": 2}, "one"),
    ):
        assert four[name]["mesh"] == shape
        if shape["env"] > 1:  # each row's envs really split
            assert "'replicate', 'env'" in four[name]["obs_sharding"]
        assert _max_rel(leaves(ref), leaves(name)) < 1e-5, name
    # the default mesh: the rows over every visible device that divides them
    assert four["default"]["mesh"] == {"replicate": 4, "env": 1}
    assert two["r2"]["mesh"] == {"replicate": 2, "env": 1}
    saved = leaves("both")
    for name in ("r1", "r2"):
        for a, b in zip(saved, leaves(f"{name}.restored"), strict=True):
            np.testing.assert_array_equal(a, b)  # identical parameters
    assert _max_rel(leaves("r1"), leaves("r2")) < 1e-5
    assert _max_rel(saved, leaves("r1")) > 1e-6  # it did train on
