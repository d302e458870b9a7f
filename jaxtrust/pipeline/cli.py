"""Shared command-line plumbing: run directories, configs on disk, clean exits."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

from jaxtrust.pipeline import provenance
from jaxtrust.pipeline.config import ConfigError, RunConfig, from_dict, to_dict
from jaxtrust.pipeline.stages import KITCHEN, UNREAD_FIELDS
from jaxtrust.rl import checkpoint, devices
from jaxtrust.rl.runner import StageSet


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def fail(msg: str, code: int = 2) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return code


class _Absent:
    """A field one of two configs lacks (not the same as one stored as null)."""

    def __repr__(self):
        return "absent"


ABSENT = _Absent()


def changed_fields(
    a: dict, b: dict, prefix: str = ""
) -> list[tuple[str, object, object]]:
    """(dotted name, value in a, value in b) of every leaf field that differs; ABSENT
    for a field (or a whole section) that one side lacks."""
    out = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k, ABSENT), b.get(k, ABSENT)
        if isinstance(x, dict) and isinstance(y, dict):
            out += changed_fields(x, y, f"{prefix}{k}.")
        elif x != y:
            out.append((prefix + k, x, y))
    return out


def as_json(cfg: RunConfig) -> dict:
    """The config as config.json holds it (tuples as lists), for comparisons."""
    return json.loads(json.dumps(to_dict(cfg)))


def _diff(a: dict, b: dict) -> list[str]:
    return [f"{k}: {x!r} there, {y!r} now" for k, x, y in changed_fields(a, b)]


def prepare_run_dir(out: Path, cfg: RunConfig, resume: bool, force: bool) -> None:
    """Check the run directory against the request; write config.json for a new run.
    The processes of a run over several all check before process 0 writes."""
    cfg_path = out / "config.json"
    devices.barrier(f"check {out.resolve()}")
    if resume:
        if not cfg_path.is_file():
            raise UsageError(f"--resume: {out} holds no run (no config.json)")
        try:
            old = json.loads(cfg_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise UsageError(f"--resume: cannot read {cfg_path}: {exc}") from None
        old.pop(provenance.KEY, None)  # the run's own record, not part of its config
        stored = old
        try:  # fields added since the run was made count at their defaults
            old = as_json(from_dict(old, type(cfg)))
        except (ConfigError, TypeError, ValueError):
            pass  # compared as written: the diff names what differs
        diff = _diff(old, as_json(cfg))
        if diff:
            raise UsageError(
                f"--resume: {out} was made with another config ("
                + "; ".join(diff[:4])
                + (" ..." if len(diff) > 4 else "")
                + ")"
            )
        added = [k for k, x, _ in changed_fields(stored, old) if x is ABSENT]
        if added:  # pinned, so that a later change of their defaults is caught here
            record = json.loads(cfg_path.read_text()).get(provenance.KEY)
            written = to_dict(cfg) | ({provenance.KEY: record} if record else {})
            checkpoint.write_json(str(cfg_path), written)
            print(
                f"{cfg_path}: {len(added)} field(s) added since the run was made, "
                f"written at their defaults: {', '.join(added[:6])}"
                + (" ..." if len(added) > 6 else ""),
                file=sys.stderr,
            )
        return
    if out.exists() and any(out.iterdir()):
        if not force:
            raise UsageError(
                f"{out} already holds results; pass --resume to continue "
                "that run or --force to replace it"
            )
    devices.barrier(f"checked {out.resolve()}")  # every process has looked
    if devices.writer() and out.exists() and any(out.iterdir()):
        shutil.rmtree(out)
    if devices.writer():
        out.mkdir(parents=True, exist_ok=True)
    record = {provenance.KEY: provenance.collect()}
    checkpoint.write_json(str(cfg_path), to_dict(cfg) | record)
    devices.barrier(f"prepared {out.resolve()}")


def load_run(run: Path) -> RunConfig:
    """The RunConfig of an existing run directory (UsageError if there is none)."""
    path = run / "config.json"
    if not path.is_file():
        raise UsageError(f"{run} is not a run directory (no config.json)")
    try:
        return from_dict(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError, ConfigError, TypeError) as exc:
        raise UsageError(f"cannot read {path}: {exc}") from None


def update_summary(run: Path, stage: str, summary: dict) -> None:
    """Merge one stage's record into run/summary.json (atomic write)."""
    path = run / "summary.json"
    data = json.loads(path.read_text()) if path.is_file() else {"stages": {}}
    data["stages"][stage] = summary
    checkpoint.write_json(str(path), data)


def stage_done(run: Path, stage: str) -> bool:
    """Whether run/summary.json records the stage as finished."""
    path = Path(run) / "summary.json"
    return path.is_file() and stage in json.loads(path.read_text()).get("stages", {})


def select_stages(
    spec: str, known: tuple[str, ...], what: str = "stage"
) -> tuple[str, ...]:
    """A comma-separated --stages value (or 'all') as stages in pipeline order."""
    stages = (
        known
        if spec == "all"
        else tuple(s.strip() for s in spec.split(",") if s.strip())
    )
    unknown = [s for s in stages if s not in known]
    if unknown or not stages:
        raise UsageError(
            f"unknown {what} {(unknown or [spec])[0]!r} (stages: {', '.join(known)})"
        )
    return tuple(s for s in known if s in stages)


def check_needs(run: Path, stages: tuple[str, ...], needs: dict) -> None:
    """Every requested stage's prerequisites are requested too or already done in
    run."""
    for stage in stages:
        for need in needs.get(stage, ()):
            if need not in stages and not stage_done(run, need):
                raise UsageError(
                    f"stage {stage} needs stage {need} in {run}: add it to "
                    "--stages (or train it first)"
                )


def run_stages(runs, run_stage, resume: bool, log, header=None) -> None:
    """Run every (run dir, config, stages) in order with one progress count across
    them, skipping (under --resume) what summary.json records as done.
    ``run_stage(stage, cfg, out, resume, log)`` returns the stage's summary; its
    ``wall_s`` is the training loop, the ``stage_wall_s`` added here the whole stage
    (building, compiling the init, restoring and the stage's summary rollouts too).
    ``header(out, cfg, stages)``, if given, is logged before each run's stages.
    StageError passes through."""
    total = sum(len(s) for _, _, s in runs)
    k, t0 = 0, time.perf_counter()
    for out, cfg, stages in runs:
        if header is not None:
            log(header(out, cfg, stages))
        for stage in stages:
            k += 1
            where = f" ({Path(out).name})" if len(runs) > 1 else ""
            log(
                f"== stage {k}/{total}: {stage}{where}; "
                f"{time.perf_counter() - t0:.0f}s so far"
            )
            if resume and stage_done(out, stage):
                log(f"[{stage}] already done; skipped")
                continue
            ts = time.perf_counter()
            summary = run_stage(stage, cfg, out, resume, log)
            summary["stage_wall_s"] = round(time.perf_counter() - ts, 3)
            update_summary(out, stage, summary)
            devices.barrier(f"{Path(out).resolve()} {stage}")  # its files are there
            log(
                f"[{stage}] done in {summary['stage_wall_s']:.1f}s (training loop "
                f"{summary['wall_s']:.1f}s); summary in {out}/summary.json"
            )


def plan_branch(
    src: Path, src_cfg: RunConfig, cfg: RunConfig, stages, game: StageSet = KITCHEN
) -> dict:
    """What `train.py --from src` does for a new run with config `cfg`: {"train": stages
    to train, "copy": finished stages of src taken as they are, "left_out": {stage: why}
    for finished stages neither copied nor trained, "changed": {field: [src's, new]}}.

    A finished stage of src is copied unless it reads a changed field (the stage
    records of `game`: Stage.reads, Stage.ignores) or needs a stage that trains again.
    `stages` None: train the finished stages that cannot be copied; otherwise exactly
    `stages`. UsageError when a stage to train needs one that is neither copied nor
    trained, or there is nothing to train."""
    changed = changed_fields(as_json(src_cfg), as_json(cfg))
    done = [s for s in game.names if stage_done(src, s)]
    reads = {
        s: [k for k, _, _ in changed if game.reads(s, k, UNREAD_FIELDS)]
        for s in game.names
    }
    needs = game.needs

    def why(stage, train):
        return reads[stage] + [
            f"stage {n} trains again" for n in needs.get(stage, ()) if n in train
        ]

    if stages is None:
        train = []
        for s in done:
            if why(s, train):
                train.append(s)
        if not train:
            what = f" ({', '.join(k for k, _, _ in changed)})" if changed else ""
            raise UsageError(
                f"--from {src}: the new config changes nothing its trained "
                f"stages read{what}; name the stages to train with --stages"
            )
    else:
        train = list(stages)
    copy = [s for s in done if s not in train and not why(s, train)]
    left = {s: why(s, train) for s in done if s not in train and s not in copy}
    for s in train:
        for n in needs.get(s, ()):
            if n not in train and n not in copy:
                state = (
                    f"trained with other inputs there ({', '.join(left[n])})"
                    if n in left
                    else "not finished there"
                )
                raise UsageError(
                    f"stage {s} needs stage {n}, {state}: add it to --stages"
                )
    return {
        "from": str(src),
        "train": train,
        "copy": copy,
        "left_out": left,
        "changed": {k: [x, y] for k, x, y in changed},
    }


def copy_stages(src: Path, out: Path, branch: dict, game: StageSet = KITCHEN) -> None:
    """Copy the finished stages branch["copy"] of run src into the new run out: models,
    checkpoints (FCP's and MEP's populations with them), summary and metrics rows; write
    the branch record to out/branch.json (process 0 of a run over several processes
    copies, the others wait)."""
    if devices.writer():
        _copy_stages(src, out, branch, game)
    devices.barrier(f"copied {out.resolve()}")


def _copy_stages(src: Path, out: Path, branch: dict, game: StageSet) -> None:
    names, records = set(), json.loads((src / "summary.json").read_text())["stages"]
    for stage in branch["copy"]:
        parts = [stage, *game[stage].parts]
        names.update(parts)
        for part in parts:
            for sub in ("models", "checkpoints"):
                if (src / sub / part).is_dir():
                    shutil.copytree(src / sub / part, out / sub / part)
        update_summary(out, stage, dict(records[stage], copied_from=str(src)))
    metrics = src / "metrics.jsonl"
    if metrics.is_file():
        rows = [
            r
            for r in metrics.read_text().splitlines()
            if r.strip() and json.loads(r).get("stage") in names
        ]
        (out / "metrics.jsonl").write_text("".join(r + "\n" for r in rows))
    checkpoint.write_json(str(out / "branch.json"), branch)
