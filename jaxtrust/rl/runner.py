"""Stages and the host loop that trains them: compiled chunks, checkpoints, progress,
metrics, summary.

A stage of either game is one ``Stage`` record: its name, the stages whose outputs it
reads, the config fields it reads, and two functions. ``build(cfg, run_dir, resume,
log) -> Built`` makes its ``Program`` (an ``init() -> carry`` and a jitted
``chunk(carry) -> (carry, metrics)`` run ``num_chunks`` times) with the metrics reader
for progress lines; ``save(cfg, run_dir, carry, context, summary) -> dict`` writes
what the stage leaves (its models) and returns what its summary adds (``summary``: the
training loop's, with its last metrics). ``train_stage`` is the one
runner of every stage: ``run_stage`` runs the chunks, checks the metrics for NaN/inf
on the host (costing nothing inside the scan), appends them to metrics.jsonl,
checkpoints the carry with orbax after every chunk and resumes from the last
checkpoint. A game registers its stages as a ``StageSet``.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from jaxtrust.rl import checkpoint
from jaxtrust.rl.devices import to_host, writer


class Program(NamedTuple):
    """A stage's compiled training program: ``init() -> carry`` and ``chunk(carry) ->
    (carry, metrics)``, the latter run ``num_chunks`` times, each ``steps_per_chunk``
    steps (env steps summed over the vmapped runs, or the inference model's samples)."""

    init: Callable
    chunk: Callable
    num_chunks: int
    steps_per_chunk: int


class BoundChunk(NamedTuple):
    """``chunk(carry) = fn(carry, inputs)``: a compiled chunk with its array inputs
    (e.g. the PPO values of each row, ppo.Hyper) bound; ``rebind`` gives the same
    compiled program other values of the same shapes, without compiling again."""

    fn: Callable
    inputs: Any

    def __call__(self, carry):
        return self.fn(carry, self.inputs)

    def rebind(self, inputs) -> BoundChunk:
        return self._replace(inputs=inputs)

    def compile(self, carry) -> BoundChunk:
        """The chunk compiled ahead of time for `carry` (a jitted fn's lower and
        compile), its inputs bound."""
        return self._replace(fn=self.fn.lower(carry, self.inputs).compile())


class BoundInit(NamedTuple):
    """``init() = fn(*inputs)``: a compiled init with its inputs (keys, env params)
    bound; ``rebind`` gives the same compiled program others of the same shapes."""

    fn: Callable
    inputs: tuple

    def __call__(self):
        return self.fn(*self.inputs)

    def rebind(self, *inputs) -> BoundInit:
        return self._replace(inputs=inputs)


class Built(NamedTuple):
    """A stage's built program, its metrics reader (``describe(metrics) -> (row,
    progress text)``) and whatever its ``save`` needs besides the carry."""

    program: Program
    describe: Callable[[dict], tuple[dict, str]]
    context: Any = None


class Stage(NamedTuple):
    """One stage of a game's pipeline.

    ``needs``: the stages whose outputs it reads (they train first). ``reads``: the
    top-level config fields and sections (a section: all its fields) whose values its
    result depends on; ``ignores``: dotted fields inside those sections it does not
    read (``train.py --from`` copies a finished stage only if nothing it reads
    changed). ``method``: it trains agents that the evaluation plays. ``parts``: other
    model and checkpoint directories it writes (a population it trains first).
    ``save_reads``: dotted fields among those it reads that only its ``save`` reads,
    not its program (settings that differ only in them share one training, each
    saved with its own config)."""

    name: str
    build: Callable[..., Built]
    save: Callable[..., dict]
    needs: tuple[str, ...] = ()
    reads: tuple[str, ...] = ()
    ignores: tuple[str, ...] = ()
    method: bool = False
    parts: tuple[str, ...] = ()
    save_reads: tuple[str, ...] = ()


class StageSet:
    """A game's stages in pipeline order, by name."""

    def __init__(self, *stages: Stage):
        self.by_name = {s.name: s for s in stages}
        if len(self.by_name) != len(stages):
            raise ValueError("two stages share a name")
        for s in stages:
            before = tuple(self.by_name)[: tuple(self.by_name).index(s.name)]
            for n in s.needs:
                if n not in before:
                    raise ValueError(f"stage {s.name} needs {n}, not an earlier stage")

    def __getitem__(self, name: str) -> Stage:
        return self.by_name[name]

    def __iter__(self):
        return iter(self.by_name.values())

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.by_name)

    @property
    def methods(self) -> tuple[str, ...]:
        return tuple(s.name for s in self if s.method)

    @property
    def needs(self) -> dict[str, tuple[str, ...]]:
        return {s.name: s.needs for s in self if s.needs}

    def reads(
        self,
        stage: str,
        field: str,
        unread: tuple[str, ...] = (),
        program: bool = False,
    ) -> bool:
        """Whether `stage` reads the dotted config `field`: not if the stage ignores
        it or it is in `unread` (fields no stage's result depends on), nor, with
        `program`, if only its save reads it; a top-level field that no stage names
        counts as read by all."""
        head = field.split(".")[0]
        skip = self[stage].ignores + (self[stage].save_reads if program else ())
        if head in unread or any(field == f or field.startswith(f + ".") for f in skip):
            return False
        if not any(head in s.reads for s in self):
            return True
        return head in self[stage].reads


def train_stage(stage: Stage, cfg, run_dir: Path, resume: bool, log=print) -> dict:
    """Build, run (resuming from its checkpoint) and save one stage; its summary."""
    built = stage.build(cfg, run_dir, resume, log)
    carry, summary = run_stage(
        run_dir, stage.name, built.program, resume, built.describe, log
    )
    summary.update(stage.save(cfg, run_dir, carry, built.context, summary))
    return summary


class StageError(RuntimeError):
    """Training cannot go on (non-finite losses or parameters)."""


def digest(tree) -> str:
    """sha256 over the bytes of every leaf of a pytree, in tree order."""
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return h.hexdigest()


def learning_curves(
    run_dir: Path, stages, key: str = "team_reward_per_episode"
) -> dict:
    """{stage: (env steps per seed [N], metrics[key] [N, seeds])} from metrics.jsonl for
    the stages whose rows carry `key` (one value per seed); a chunk written twice (a
    resumed or retrained stage) counts with its last row. {} without metrics.jsonl."""
    path = Path(run_dir) / "metrics.jsonl"
    rows: dict = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except ValueError:  # a line cut short by a stopped run
                continue
            if r.get("stage") in stages and isinstance(r.get(key), list) and r[key]:
                rows.setdefault(r["stage"], {})[r["chunk"]] = r
    out = {}
    for stage in stages:
        chunks = [rows[stage][c] for c in sorted(rows.get(stage, {}))]
        if chunks and len({len(r[key]) for r in chunks}) == 1:
            seeds = len(chunks[0][key])
            out[stage] = (
                np.array([r["env_steps"] / seeds for r in chunks]),
                np.array([r[key] for r in chunks], np.float64),
            )
    return out


def _fmt_time(s: float) -> str:
    s = max(0, int(s))
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


class Progress:
    """One line per chunk: steps, steps per second, time left, and stage-specific
    fields.

    The rate counts from the end of the first chunk run here, so that compilation
    (which the first chunk pays) does not distort it; the first line reports it.
    """

    def __init__(self, stage: str, total_steps: int, stream=None):
        self.stage, self.total = stage, total_steps
        self.stream = stream or sys.stderr
        self.created = time.perf_counter()
        self.t0 = self.start_steps = None

    def update(self, steps: int, extra: str = "") -> None:
        now = time.perf_counter()
        if self.start_steps is None:
            self.start_steps, self.t0 = steps, now
            speed = f"first chunk (with compilation) {now - self.created:.1f}s"
            left = ""
        else:
            rate = (steps - self.start_steps) / max(now - self.t0, 1e-9)
            speed = f"{rate:,.0f} steps/s"
            left = (
                f"  left {_fmt_time((self.total - steps) / rate)}" if rate > 0 else ""
            )
        pct = 100.0 * steps / max(self.total, 1)
        print(
            f"[{self.stage}] {steps:,}/{self.total:,} env steps ({pct:5.1f}%)  "
            f"{speed}{left}  {extra}",
            file=self.stream,
            flush=True,
        )


def run_stage(
    run_dir: Path,
    stage: str,
    program: Program,
    resume: bool,
    describe: Callable[[dict], tuple[dict, str]],
    log=print,
):
    """Run a stage's program to its end; return (final carry, summary dict for
    summary.json)."""
    init, chunk, num_chunks, steps_per_chunk = program
    ckpt_dir = run_dir / "checkpoints" / stage
    carry = init()
    start = 0
    if resume and checkpoint.latest_step(str(ckpt_dir)) is not None:
        start = checkpoint.latest_step(str(ckpt_dir))
        carry = checkpoint.restore(str(ckpt_dir), start, carry)
        log(f"[{stage}] resumed from checkpoint {start}/{num_chunks}")
    total = num_chunks * steps_per_chunk
    progress = Progress(stage, total)
    t0 = time.perf_counter()
    last = {}
    # process 0 alone writes the metrics of a run over several processes
    metrics_path = run_dir / "metrics.jsonl" if writer() else os.devnull
    with open(metrics_path, "a") as mfile:
        for c in range(start, num_chunks):
            new, metrics = chunk(carry)
            metrics = jax.device_get(to_host(metrics))
            finite = np.asarray(metrics["finite"])  # [..., updates in the chunk]
            ok = finite.reshape(-1, finite.shape[-1]).all(axis=0)
            if not ok.all():
                update = c * ok.size + int(np.argmin(ok)) + 1
                raise StageError(
                    f"[{stage}] non-finite loss or parameters at update {update} "
                    f"(chunk {c + 1}); stopped, and checkpoint {c} stays the latest"
                )
            carry = new
            checkpoint.save(str(ckpt_dir), c + 1, to_host(carry))
            row, extra = describe(metrics)
            steps = (c + 1) * steps_per_chunk
            last = dict(
                row,
                stage=stage,
                chunk=c + 1,
                env_steps=steps,
                wall_s=round(time.perf_counter() - t0, 3),
            )
            mfile.write(json.dumps(last) + "\n")
            mfile.flush()
            progress.update(steps, extra)
    summary = {
        "wall_s": round(time.perf_counter() - t0, 3),
        "env_steps": total,
        "chunks": num_chunks,
        "resumed_from": start,
        "last_metrics": last,
    }
    return to_host(carry), summary
