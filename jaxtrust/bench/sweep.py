"""Sweep throughput: ``python -m jaxtrust.bench sweep --points 8 [--json]``.

A co-play learner of the fast preset (random trustee networks and belief model, as
``bench coplay`` without ``--run``) trained for the same short budget at `points`
learning rates, three ways, compile included:
- ``sequential``: one standalone run per point, each built and compiled anew (what
  `points` separate ``train.py --set trustor.ppo.lr=...`` runs pay);
- ``one_program``: one build, the points run one after the other through the same
  compiled program with their values rebound (``train.py --grid ... --max-batch 1``);
- ``vmapped``: one build, all points as rows of one program (``train.py --grid``).
The variants run in that order, each once (a compile-included time cannot be repeated
in one process without XLA's caches). Each reports its wall time and its compile time
(the first chunk's, less a later chunk's).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxtrust.bench.coplay import random_env
from jaxtrust.methods import trustor
from jaxtrust.pipeline import config
from jaxtrust.pipeline.provenance import cpu_model
from jaxtrust.pipeline.sweep import stage_hypers


def _train(program, chunks: int) -> tuple[float, float]:
    """(wall s of init and `chunks` chunks, the first chunk's extra time over the
    last: its compilation)."""
    t0 = time.perf_counter()
    rs = program.init()
    times = []
    for _ in range(chunks):
        t = time.perf_counter()
        rs, _ = program.chunk(rs)
        jax.block_until_ready(rs)
        times.append(time.perf_counter() - t)
    return time.perf_counter() - t0, times[0] - times[-1]


def bench_sweep(
    layout: str = "resource_asymmetry",
    points: int = 8,
    learner: str = "pomdp",
    updates: int = 2,
    chunks: int = 2,
    seeds: int = 1,
    **_,
) -> dict:
    """Wall time of a `points`-point sweep over trustor.ppo.lr (log-spaced 1e-4 to
    1e-3) of `learner`, `chunks` chunks of `updates` PPO updates each, `seeds` seeds
    per point, three ways (module docstring)."""
    base = config.apply_overrides(
        config.replace(config.preset("fast", layout), seeds=seeds),
        [f"trustor.ppo.updates_per_chunk={updates}"],
    )
    lrs = np.geomspace(1e-4, 1e-3, points)
    cfgs = [config.apply_overrides(base, [f"trustor.ppo.lr={lr}"]) for lr in lrs]
    here = Path(".")
    out = {
        "bench": "sweep",
        "layout": base.layout,
        "learner": learner,
        "points": points,
        "seeds": seeds,
        "updates_per_chunk": updates,
        "chunks": chunks,
    }

    def log(msg):
        print(f"[bench sweep] {msg}", file=sys.stderr, flush=True)

    # sequential standalone runs: a build and a compilation each
    total, comp = 0.0, []
    for cfg in cfgs:
        program = trustor.build(cfg, learner, here, random_env).program
        wall, c = _train(program, chunks)
        total += wall
        comp.append(c)
    out.update(sequential_s=total, sequential_compile_s=float(np.sum(comp)))
    log(f"sequential: {total:.1f} s")

    # one build, the points through the same compiled program one at a time
    hypers = stage_hypers(learner, cfgs)
    one = trustor.build(cfgs[0], learner, here, random_env)
    t0, comp = time.perf_counter(), []
    for g in range(points):
        row = jax.tree.map(lambda h, g=g: np.repeat(h[g : g + 1], seeds), hypers)
        program = one.program._replace(chunk=one.program.chunk.rebind(row))
        comp.append(_train(program, chunks)[1])
    out.update(one_program_s=time.perf_counter() - t0, one_program_compile_s=comp[0])
    log(f"one program: {out['one_program_s']:.1f} s")

    # all points as rows of one program
    wide = trustor.build(base, learner, here, random_env, hypers=hypers)
    wall, c = _train(wide.program, chunks)
    out.update(vmapped_s=wall, vmapped_compile_s=c)
    log(f"vmapped: {wall:.1f} s")
    out.update(
        vmapped_over_sequential=out["vmapped_s"] / out["sequential_s"],
        one_program_over_sequential=out["one_program_s"] / out["sequential_s"],
        env_steps_per_point=chunks * updates * base.trustor.ppo.batch_size * seeds,
        jax=jax.__version__,
        device=str(jax.devices()[0].device_kind),
        devices=len(jax.devices()),
        cpu=cpu_model(),
    )
    return out
