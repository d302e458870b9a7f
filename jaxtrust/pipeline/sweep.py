"""Sweeps: a grid of configurations trained with one compiled program per stage
(``train.py --grid FIELD=V1,V2 ...``).

A sweep directory holds ``sweep.json`` (the grid, its points and where each stage
stands), ``sweep.csv`` (one row per point and seed) and one run directory per grid
point, ``points/gK/``: its config.json is exactly the config of a standalone run with
that point's values, and its models, summary and metrics are what such a run would
write, so ``eval.py --run SWEEP/points/gK`` evaluates it as any run. A stage that no
grid field reaches trains once, in ``points/g0``, and is copied into the other points
(as ``train.py --from`` copies); a stage a field reaches trains its distinct settings
(grid points that differ only in fields it does not read share one) side by side as
rows of one vmapped program, G settings x seeds rows, the PPO values of each row as the
program's array inputs (``ppo.Hyper``), so one compilation serves the whole grid.
``--max-batch K`` runs the settings K at a time through that same program.
"""

from __future__ import annotations

import csv
import itertools
import json
import shutil
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.methods import trustor, zsc
from jaxtrust.pipeline.cli import (
    UsageError,
    as_json,
    changed_fields,
    prepare_run_dir,
    stage_done,
    update_summary,
)
from jaxtrust.pipeline.config import ConfigError, apply_overrides, from_dict, to_dict
from jaxtrust.pipeline.stages import KITCHEN, UNREAD_FIELDS
from jaxtrust.rl import checkpoint, devices
from jaxtrust.rl.ppo import Hyper
from jaxtrust.rl.runner import Built, StageSet, digest, run_stage, train_stage
from jaxtrust.trust import trustees

SWEEP_FILE = "sweep.json"
# the PPO sections whose Hyper fields a stage takes as arrays, and the stages they
# train
HYPER_SECTIONS = {
    "trustor.ppo": ("trustpomdp", "trustpomdp_continuous", "pomdp"),
    "zsc.learner_ppo": ("fcp", "mep"),
}
HYPER_STAGES = tuple(s for ss in HYPER_SECTIONS.values() for s in ss)
# the trustee fields that enter the trustee program as arrays (its rows' reward
# weights and shaping, trustees.build)
TRUSTEE_INPUTS = tuple(
    f"trustee.{f}"
    for f in (
        "alpha_high_b",
        "beta_high_b",
        "alpha_low_b",
        "beta_low_b",
        "delta_high_i",
        "delta_low_i",
        "shaping_scale",
        "solo_bonus",
        "helper_chain_bonus",
    )
) + tuple(f"trustee.ppo.{h}" for h in Hyper._fields)
# fields that enter a stage's program as arrays: one compilation trains every setting
# (the replicate population: --populations P is --grid population=0,...,P-1)
INPUT_FIELDS = (
    ("population",)
    + TRUSTEE_INPUTS
    + tuple(f"{sec}.{h}" for sec in HYPER_SECTIONS for h in Hyper._fields)
    + tuple(trustor.ROW_INPUTS)
    + tuple(trustor.ROW_INIT)
)
# fields that set no shape: Eq. 1's beta, read after the trustees' training (their
# saved traits and the stages after them); the rest are not inputs of the programs
# that read them, each setting trained with a program of its own (a compilation each)
PER_SETTING_FIELDS = (
    ("trustee.low_ability_beta", "zsc.mep_alpha")
    + ("trustor.ppo.gate_shared", "trustor.ppo.gate_prior")
    + ("kitchen.hidden_quality",)
)
SWEEPABLE = INPUT_FIELDS + PER_SETTING_FIELDS


class Ablation(NamedTuple):
    """A named grid (train.py --ablation NAME): its --grid values and the stages it
    trains by default (docs/SWEEPS.md lists every point)."""

    grid: tuple[str, ...]
    stages: tuple[str, ...]


ABLATIONS = {
    # the gate options of the belief learners (binary and continuous): gate noise x
    # the heads' initialisation; POMDP, reading no gate field, trains once beside them
    "gates": Ablation(
        ("trustor.gate_noise=0,0.2,0.4", "trustor.ppo.gate_init=independent,tied"),
        ("trustees", "inference", "trustpomdp", "trustpomdp_continuous", "pomdp"),
    ),
    # Eq. 2's partner-credit weight of the helpers, Eq. 3's bad-lettuce weight of the
    # low-integrity trustees and Eq. 1's Boltzmann beta of the low-ability ones, around
    # the paper's values (0, 20, 0.3); read the traits with eval.py --trustees per point
    "abi": Ablation(
        (
            "trustee.alpha_high_b=0,0.5,1",
            "trustee.delta_low_i=0,20,40",
            "trustee.low_ability_beta=0.1,0.3,1",
        ),
        ("trustees",),
    ),
    # FCP's and MEP's learner: learning rate x entropy bonus at the preset's budget (the
    # question whether the baselines were under-tuned); choose by sweep.csv's training
    # return on the self-play population, never by the evaluation partners
    "baselines": Ablation(
        (
            "zsc.learner_ppo.lr=1e-4,3e-4,1e-3",
            "zsc.learner_ppo.ent_coef=0.01,0.02,0.05",
        ),
        ("fcp", "mep"),
    ),
}


class Grid(NamedTuple):
    """The swept fields and each one's values (as given on the command line)."""

    fields: tuple[str, ...]
    values: tuple[tuple[str, ...], ...]


class Point(NamedTuple):
    name: str
    values: dict  # field -> value as the config holds it
    cfg: object


def parse_grid(specs, base) -> Grid:
    """The --grid FIELD=V1,V2 values (UsageError naming the field for an empty list, a
    field given twice, or one that is not sweepable; ConfigError from apply_overrides
    for an unknown field or a bad value)."""
    fields, values = [], []
    for spec in specs:
        field, eq, rest = spec.partition("=")
        field = field.strip()
        vals = tuple(v.strip() for v in rest.split(",") if v.strip())
        if not eq or not field:
            raise UsageError(f"--grid {spec!r}: give FIELD=V1,V2,...")
        if not vals:
            raise UsageError(f"--grid {field}: no values")
        if field in fields:
            raise UsageError(f"--grid {field}: given twice")
        if len(set(vals)) != len(vals):
            raise UsageError(f"--grid {field}: a value given twice")
        for v in vals:  # an unknown field or a bad value: ConfigError
            apply_overrides(base, [f"{field}={v}"])
        if field not in SWEEPABLE:
            raise UsageError(
                f"--grid {field}: not sweepable (network sizes, env counts, rollout "
                "lengths, minibatches and budgets set shapes; sweepable: "
                f"{', '.join(SWEEPABLE)})"
            )
        fields.append(field)
        values.append(vals)
    if not fields:
        raise UsageError("--grid needs at least one FIELD=V1,V2")
    return Grid(tuple(fields), tuple(values))


def _get(cfg, field: str):
    for part in field.split("."):
        cfg = getattr(cfg, part)
    return cfg


def points(base, grid: Grid) -> list[Point]:
    """The grid's points, the last field varying fastest: g0, g1, ..."""
    out = []
    for k, combo in enumerate(itertools.product(*grid.values)):
        cfg = apply_overrides(
            base, [f"{f}={v}" for f, v in zip(grid.fields, combo, strict=True)]
        )
        out.append(Point(f"g{k}", {f: _get(cfg, f) for f in grid.fields}, cfg))
    return out


def settings(
    stage: str, pts: list[Point], fields, program: bool = False
) -> list[list[int]]:
    """Points grouped by the values of the swept fields `stage` reads (with
    `program`: that its program reads, less those only its save reads): one list of
    point indices per distinct setting, in order of first appearance."""
    read = [f for f in fields if KITCHEN.reads(stage, f, UNREAD_FIELDS, program)]
    groups: dict = {}
    for i, p in enumerate(pts):
        groups.setdefault(tuple(p.values[f] for f in read), []).append(i)
    return list(groups.values())


def hyper_section(stage: str) -> str:
    return next(sec for sec, ss in HYPER_SECTIONS.items() if stage in ss)


def stage_hypers(stage: str, cfgs) -> Hyper:
    """Hyper [G] of the stage's PPO section in each config."""
    sec = hyper_section(stage)
    return Hyper(
        *(
            np.array([_get(c, f"{sec}.{h}") for c in cfgs], np.float32)
            for h in Hyper._fields
        )
    )


class Builder(NamedTuple):
    """A learner stage's program built for a sweep: the Built, its rows(carry, a, b),
    its shared env params, and params_of(cfg, run_dir), the env params of another
    point's trained stages (another replicate population; None where they are
    shared)."""

    built: Built
    rows: object
    params: object
    params_of: object


def _builder(stage: str):
    """build(cfg, run_dir, resume, log, hypers, settings) -> Builder of a learner
    stage (`settings`: the configs of the batch's settings, trustor.build's)."""

    def build(cfg, run_dir, resume, log, hypers, settings):
        if stage in trustor.METHODS:
            program, env, params = trustor.build(
                cfg, stage, run_dir, hypers=hypers, settings=settings
            )
            horizon = int(params.env.max_steps)

            def params_of(cfg, run_dir):
                return trustor.trustee_env(cfg, run_dir, trustor.METHODS[stage][1])[1]

            describe = lambda m: trustor.describe(m, horizon)  # noqa: E731
            built = Built(program, describe, (env, params))
            return Builder(built, trustor.rows, params, params_of)
        mep = stage == "mep"
        done = (run_dir / "models" / zsc.POPULATIONS[mep].name).is_dir()  # copied
        snaps, pop = zsc.train_population(cfg, run_dir, resume or done, mep, log)
        program, _, params = zsc.build_learner(
            cfg, stage, snaps, hypers=hypers, settings=settings
        )
        horizon = int(params.env.max_steps)
        built = Built(program, lambda m: trustor.describe(m, horizon), pop)
        return Builder(built, zsc.rows, params, None)

    return build


def row_inputs(stage: str) -> set[str]:
    """The swept fields that enter a learner stage's program as arrays: its PPO
    section's Hyper fields and the trustor.ROW_INPUTS it reads."""
    rows = trustor.ROW_INPUTS | trustor.ROW_INIT
    return {f"{hyper_section(stage)}.{h}" for h in Hyper._fields} | {
        f for f, ss in rows.items() if stage in ss
    }


def _slice_row(row: dict, start: int, stop: int, n: int) -> dict:
    """A metrics row of n program rows cut to rows start:stop (lists of length n)."""
    return {
        k: (v[start:stop] if isinstance(v, list) and len(v) == n else v)
        for k, v in row.items()
    }


def batch_done(work: Path, tag: str, part) -> bool:
    """Whether a stage's batch `tag` is finished, with the settings (groups of point
    indices) `part`; UsageError where it was trained with others (another
    --max-batch, or code that batches otherwise): a resume never takes one batch's
    learners for another's."""
    if not stage_done(work, tag):
        return False
    done = json.loads((work / "summary.json").read_text())["stages"][tag]
    want = [list(g) for g in part]
    if done.get("settings", want) != want:
        raise UsageError(
            f"--resume: {work / 'summary.json'} records batch {tag} as the points "
            f"{done['settings']} and this run batches {want} there (another "
            "--max-batch, or code that batches otherwise): resume with the "
            "--max-batch and the code that started the sweep, or train into a new "
            "--out"
        )
    return True


def train_each(stage: str, sweep: Path, pts, groups, resume: bool, log) -> None:
    """A reached stage whose settings cannot be rows of one program (the inference
    model of replicate populations: their data differ in size): each
    setting trained as its standalone run, in its first point, copied into the
    others."""
    for group in groups:
        first = sweep / "points" / pts[group[0]].name
        if not (resume and stage_done(first, stage)):
            log(f"== {stage}: the setting of {pts[group[0]].name}")
            summary = train_stage(KITCHEN[stage], pts[group[0]].cfg, first, resume, log)
            update_summary(first, stage, summary)
        for i in group[1:]:
            dst = sweep / "points" / pts[i].name
            if not (resume and stage_done(dst, stage)):
                copy_shared(stage, first, dst)


def train_trustees(sweep: Path, pts, fields, resume: bool, log, max_batch) -> None:
    """The trustee stage of a grid: its training settings (points grouped by the swept
    fields its program reads; Eq. 1's low-ability beta is read only after training)
    K = max_batch at a time (default: all) as rows of one program (trustees.build:
    settings x profiles), built and compiled once and its inputs (keys, reward
    weights, shaping, PPO values) rebound for every batch, the last one padded with a
    repeated setting. Each setting's rows are saved into each of its points with
    that point's config, as its standalone run would save them."""
    spec = KITCHEN[trustees.STAGE]
    groups = settings(trustees.STAGE, pts, fields, program=True)
    batch = max_batch or len(groups)
    work = sweep / "stages" / trustees.STAGE
    work.mkdir(parents=True, exist_ok=True)
    built = None
    for b, b0 in enumerate(range(0, len(groups), batch)):
        part = groups[b0 : b0 + batch]
        tag = f"{trustees.STAGE}_b{b}"
        if resume and batch_done(work, tag, part):
            log(f"[{trustees.STAGE}] batch {tag} already done; skipped")
            continue
        cfgs = [pts[g[0]].cfg for g in part + [part[-1]] * (batch - len(part))]
        if built is None:
            built = spec.build(cfgs[0], work, resume, log, cfgs)
            program = built.program
        else:  # the same compiled program, this batch's inputs
            keys, params, hyper = trustees.inputs(cfgs)
            program = built.program._replace(
                init=built.program.init.rebind(keys, params),
                chunk=built.program.chunk.rebind(hyper),
            )
        carry, summary = run_stage(work, tag, program, resume, built.describe, log)
        rows = _trustee_metrics(work, tag, batch)
        for k, group in enumerate(part):
            mine = trustees.setting_rows(carry, k, cfgs[0])
            for i in group:
                run = sweep / "points" / pts[i].name
                own = dict(
                    summary,
                    env_steps=summary["env_steps"] // batch,
                    last_metrics=rows[-1][k] if rows else {},
                    sweep={
                        "stage_rows": len(cfgs)
                        * len(trustees.population.of(cfgs[0].trustee).profiles),
                        "setting": k,
                    },
                )
                own.update(spec.save(pts[i].cfg, run, mine, built.context, own))
                update_summary(run, trustees.STAGE, own)
                if devices.writer():
                    with open(run / "metrics.jsonl", "a") as out:
                        out.write("".join(json.dumps(r[k]) + "\n" for r in rows))
        update_summary(work, tag, {"settings": [list(g) for g in part]})


def _trustee_metrics(work: Path, tag: str, batch: int) -> list[list[dict]]:
    """The metrics rows of a trustee batch, per chunk one row per setting, as a
    standalone run of that setting writes them (its own steps)."""
    out = {}
    path = work / "metrics.jsonl"
    for line in path.read_text().splitlines() if path.is_file() else ():
        try:
            r = json.loads(line)
        except ValueError:
            continue
        if r.get("stage") != tag:
            continue
        common = dict(
            stage=trustees.STAGE,
            chunk=r["chunk"],
            env_steps=r["env_steps"] // batch,
            wall_s=r["wall_s"],
        )
        own = r.get("settings") or [{k: v for k, v in r.items() if k not in common}]
        out[r["chunk"]] = [dict(x, **common) for x in own]
    return [out[c] for c in sorted(out)]


def batching(stage: str, pts, groups, fields, max_batch):
    """How train_swept batches a learner stage's settings: (the swept fields it reads
    that are not inputs of its program, {their values: settings}, settings per
    batch)."""
    inputs = row_inputs(stage)
    other = [
        f for f in fields if f not in inputs and KITCHEN.reads(stage, f, UNREAD_FIELDS)
    ]
    by_key: dict = {}  # settings that may share a batch: the same other fields
    for g in groups:
        by_key.setdefault(tuple(pts[g[0]].values[f] for f in other), []).append(g)
    return other, by_key, max_batch or max(len(v) for v in by_key.values())


def learner_ppo(cfg, stage: str):
    """The PPOConfig a learner stage trains with."""
    return _get(cfg, hyper_section(stage))


def learner_rows(stages, pts, grid: Grid, max_batch) -> dict[str, int]:
    """The rows of each learner stage's program in the sweep (a batch's settings x
    seeds; the seeds where no swept field reaches it)."""
    out = {}
    for stage in stages:
        if stage not in HYPER_STAGES:
            continue
        seeds = pts[0].cfg.seeds
        groups = settings(stage, pts, grid.fields)
        if len(groups) == 1:
            out[stage] = seeds
        else:
            out[stage] = batching(stage, pts, groups, grid.fields, max_batch)[2] * seeds
    return out


def train_swept(
    stage: str, sweep: Path, pts, groups, fields, resume: bool, log, max_batch
):
    """Train a learner stage that the grid reaches: its settings (groups of points)
    in batches of at most max_batch settings, each batch one run of the stage's
    program, settings x seeds rows; then each setting's learners, summary and metrics
    go to its points. The settings of a batch differ only in the stage's Hyper fields
    (its program's inputs). The program is built once and its inputs rebound for
    every batch; a batch of another replicate population rebinds that population's
    pool and belief model too, and one that differs in another swept field the stage
    reads (not an input of its program) builds and compiles its own."""
    spec, build = KITCHEN[stage], _builder(stage)
    seeds = pts[groups[0][0]].cfg.seeds
    other, by_key, batch = batching(stage, pts, groups, fields, max_batch)
    work = sweep / "stages" / stage
    work.mkdir(parents=True, exist_ok=True)
    # every program of the stage has the gate noise and the shaping where one point
    # has them (trustor.env_config), so that any batch rebinds into it
    every = [p.cfg for p in pts]
    built = rows = params_of = built_key = shared = None
    b = 0
    for key, kgroups in by_key.items():
        home = sweep / "points" / pts[kgroups[0][0]].name
        params = None
        for b0 in range(0, len(kgroups), batch):
            part = kgroups[b0 : b0 + batch]
            padded = part + [part[-1]] * (batch - len(part))  # the last one padded
            tag, b = f"{stage}_b{b}", b + 1
            if resume and batch_done(work, tag, part):
                log(f"[{stage}] batch {tag} already done; skipped")
                continue
            cfgs = [pts[g[0]].cfg for g in padded]
            hypers = stage_hypers(stage, cfgs)
            cfg0 = trustor.env_config(pts[part[0][0]].cfg, every)
            rebind = built is not None and params_of is not None
            rebind = rebind and all(
                x == y
                for f, x, y in zip(other, key, built_key, strict=True)
                if f != "population"
            )
            if not rebind and key != built_key:  # a program of its own
                log(f"[{stage}] building the program of {home.name}'s settings")
                built, rows, shared, params_of = build(
                    cfg0, home, resume, log, hypers, cfgs
                )
                built_key = key
            context = built.context
            # jax arrays: a program over several processes takes no numpy inputs
            row_hypers = jax.tree.map(
                lambda h: jnp.asarray(np.repeat(h, seeds)), hypers
            )
            program = built.program._replace(
                chunk=built.program.chunk.rebind(row_hypers)
            )
            base = shared
            if key != built_key:  # another population: its pool and belief model
                if params is None:
                    params = params_of(cfg0, home)
                base = params
                context = (built.context[0], params)
            # this batch's rows: their keys and their own env inputs
            keys = built.program.init.inputs[0]
            row_cfgs = [c for c in cfgs for _ in range(seeds)]
            gamma = learner_ppo(cfg0, stage).gamma
            mine = trustor.init_inputs(stage, keys, base, row_cfgs, gamma)
            program = program._replace(init=program.init.rebind(*mine))
            carry, summary = run_stage(work, tag, program, resume, built.describe, log)
            _deliver(stage, spec, sweep, pts, part, carry, summary, context, rows)
            for k, group in enumerate(part):
                for i in group:
                    run = sweep / "points" / pts[i].name
                    a, z = k * seeds, (k + 1) * seeds
                    if devices.writer():
                        _copy_metrics(work, tag, run, stage, a, z, batch * seeds)
            update_summary(work, tag, {"settings": [list(g) for g in part]})
        for part in spec.parts:  # what the build trained first (FCP's population)
            for g in kgroups:
                for i in g:
                    for sub in ("models", "checkpoints"):
                        dst = sweep / "points" / pts[i].name / sub / part
                        if devices.writer() and (home / sub / part).is_dir():
                            if not dst.exists():
                                shutil.copytree(home / sub / part, dst)


def _deliver(stage, spec, sweep, pts, part, carry, summary, context, rows) -> None:
    """Each setting's rows of a batch saved, as its standalone run would, into its
    points."""
    seeds = pts[part[0][0]].cfg.seeds
    n = len(jax.tree.leaves(carry.agents)[0])  # the batch's rows (padding included)
    for k, group in enumerate(part):
        a, b = k * seeds, (k + 1) * seeds
        mine = rows(carry, a, b)
        for i in group:
            run = sweep / "points" / pts[i].name
            own = dict(
                summary,
                last_metrics=_slice_row(summary["last_metrics"], a, b, n),
                sweep={"stage_rows": n, "rows": [a, b]},
            )
            own.update(spec.save(pts[i].cfg, run, mine, context, own))
            update_summary(run, stage, own)


def _copy_metrics(work: Path, tag: str, run: Path, stage: str, a: int, b: int, n: int):
    path = work / "metrics.jsonl"
    if not path.is_file():
        return
    with open(run / "metrics.jsonl", "a") as out:
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except ValueError:
                continue
            if r.get("stage") == tag:
                out.write(json.dumps(_slice_row(dict(r, stage=stage), a, b, n)) + "\n")


def copy_shared(stage: str, src: Path, dst: Path) -> None:
    """A stage trained once (in src) into another point's run directory (process 0
    alone of a run over several processes; the others meet it at the stage's end)."""
    if not devices.writer():
        return
    spec = KITCHEN[stage]
    records = json.loads((src / "summary.json").read_text())["stages"]
    for part in (stage, *spec.parts):
        for sub in ("models", "checkpoints"):
            if (src / sub / part).is_dir():
                if (dst / sub / part).exists():
                    shutil.rmtree(dst / sub / part)
                shutil.copytree(src / sub / part, dst / sub / part)
    update_summary(dst, stage, dict(records[stage], copied_from=str(src)))
    metrics = src / "metrics.jsonl"
    if metrics.is_file():
        names = {stage, *spec.parts}
        rows = [
            r
            for r in metrics.read_text().splitlines()
            if r.strip() and json.loads(r).get("stage") in names
        ]
        with open(dst / "metrics.jsonl", "a") as out:
            out.write("".join(r + "\n" for r in rows))


def prepare(sweep: Path, base, grid: Grid, pts, stages, resume: bool, force: bool):
    """Write (or, with resume, check) the sweep record and every point's run
    directory."""
    record = {
        "fields": list(grid.fields),  # in --grid order (the last varies fastest)
        "grid": {f: list(v) for f, v in zip(grid.fields, grid.values, strict=True)},
        "points": [{"name": p.name, "values": p.values} for p in pts],
        "stages": list(stages),
        "base": to_dict(base),
    }
    record = json.loads(json.dumps(record))  # as sweep.json holds it
    path = sweep / SWEEP_FILE
    devices.barrier(f"check {sweep.resolve()}")  # no process has written yet
    held = sweep.exists() and any(sweep.iterdir())
    if not resume and held and not force:
        raise UsageError(
            f"{sweep} already holds results; pass --resume to continue that "
            "sweep or --force to replace it"
        )
    if resume:
        if not path.is_file():
            raise UsageError(f"--resume: {sweep} holds no sweep ({SWEEP_FILE})")
        old = json.loads(path.read_text())
        written = old.get("base")
        try:  # fields added since the sweep was made count at their defaults
            old["base"] = as_json(from_dict(written, type(base)))
        except (ConfigError, TypeError, ValueError, AttributeError):
            pass  # compared as written
        if any(old.get(k) != record[k] for k in ("fields", "grid", "base")):
            raise UsageError(
                f"--resume: {sweep} is a sweep over another grid or config; give "
                "the same --grid and --set, or another --out"
            )
        if written != record["base"] and devices.writer():  # pin the added fields
            checkpoint.write_json(str(path), dict(old, base=record["base"]))
    devices.barrier(f"checked {sweep.resolve()}")  # every process has looked
    if not resume and held and devices.writer():
        shutil.rmtree(sweep)
    for p in pts:
        prepare_run_dir(sweep / "points" / p.name, p.cfg, resume, False)
    if not resume:
        checkpoint.write_json(str(path), record)


def reusable(stage: str, src: Path | None, src_cfg, base) -> bool:
    """Whether run `src` (--from) holds `stage` finished with what it reads unchanged
    in `base` (a population Stage counts as the record of its own)."""
    if src is None or src_cfg is None:
        return False
    changed = [k for k, _, _ in changed_fields(as_json(src_cfg), as_json(base))]
    if stage in zsc.POPULATIONS_BY_NAME:
        spec = zsc.POPULATIONS_BY_NAME[stage]
        if not (src / "models" / stage).is_dir():
            return False
        return not any(StageSet(spec).reads(stage, k, UNREAD_FIELDS) for k in changed)
    return stage_done(src, stage) and not any(
        KITCHEN.reads(stage, k, UNREAD_FIELDS) for k in changed
    )


def needed(stages, src: Path | None, src_cfg, base) -> list[str]:
    """The stages that `stages` need and do not train, each to be copied from run
    `src` (UsageError when src lacks one or trained it with other inputs)."""
    out = [
        n
        for n in KITCHEN.names
        if n not in stages and any(n in KITCHEN[s].needs for s in stages)
    ]
    for stage in out:
        if not reusable(stage, src, src_cfg, base):
            raise UsageError(
                f"stage {stage} is needed and not in --stages: add it, or give "
                "--from a run that finished it with the same inputs"
            )
    return out


def run(
    sweep: Path,
    base,
    grid: Grid,
    stages,
    resume: bool,
    log,
    max_batch=None,
    src: Path | None = None,
    src_cfg=None,
):
    """Train the sweep's stages in pipeline order (a stage they need, finished in run
    `src` with the same inputs, is copied from it into every point); write
    sweep.csv."""
    pts = points(base, grid)
    for stage in needed(stages, src, src_cfg, base):
        for p in pts:
            dst = sweep / "points" / p.name
            if not (resume and stage_done(dst, stage)):
                copy_shared(stage, src, dst)
    for stage in stages:
        # every process here at once: what process 0 wrote for the stage before is
        # there (a decision to train reads only records written after that training)
        devices.barrier(f"sweep {sweep.resolve()} {stage}")
        for part in KITCHEN[stage].parts:  # e.g. FCP's population, if src has it
            if reusable(part, src, src_cfg, base):
                for p in pts:
                    dst = sweep / "points" / p.name / "models" / part
                    if devices.writer() and not dst.exists():
                        shutil.copytree(src / "models" / part, dst)
        groups = settings(stage, pts, grid.fields)
        if len(groups) == 1:  # no grid field reaches it: once, then copied
            first = sweep / "points" / pts[0].name
            if reusable(stage, src, src_cfg, base):
                origin = src
            else:
                origin = first
                if not (resume and stage_done(first, stage)):
                    log(f"== {stage}: shared by the {len(pts)} points")
                    summary = train_stage(
                        KITCHEN[stage], pts[0].cfg, first, resume, log
                    )
                    update_summary(first, stage, summary)
            for p in pts:
                dst = sweep / "points" / p.name
                if dst != origin and not (resume and stage_done(dst, stage)):
                    copy_shared(stage, origin, dst)
            continue
        if resume and all(stage_done(sweep / "points" / p.name, stage) for p in pts):
            # every point has it: however its batches were made, nothing is left
            log(f"== {stage}: done in every point; skipped")
            continue
        if stage == trustees.STAGE:
            train_trustees(sweep, pts, grid.fields, resume, log, max_batch)
            continue
        if stage not in HYPER_STAGES:
            train_each(stage, sweep, pts, groups, resume, log)
            continue
        log(f"== {stage}: {len(groups)} settings x {base.seeds} seeds")
        train_swept(stage, sweep, pts, groups, grid.fields, resume, log, max_batch)
    devices.barrier(f"sweep {sweep.resolve()} trained")
    if devices.writer():
        write_table(sweep, pts, grid, stages)
    return pts


def write_table(sweep: Path, pts, grid: Grid, stages) -> Path:
    """sweep.csv: per point and seed, the field values, each learner stage's parameter
    digest of that seed and its final training return."""
    rows = []
    for p in pts:
        run = sweep / "points" / p.name
        summ = json.loads((run / "summary.json").read_text())["stages"]
        for s in range(p.cfg.seeds):
            row = {"point": p.name, **p.values, "seed": s}
            for stage in stages:
                if not KITCHEN[stage].method or stage not in summ:
                    continue
                row[f"{stage}_digest"] = seed_digest(run, stage, s)
                ret = summ[stage].get("final_mean_return")
                if isinstance(ret, list) and len(ret) > s:
                    row[f"{stage}_return"] = ret[s]
                else:
                    last = summ[stage].get("last_metrics", {})
                    team = last.get("team_reward_per_episode")
                    row[f"{stage}_return"] = team[s] if team else ""
            rows.append(row)
    path = sweep / "sweep.csv"
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    return path


def seed_digest(run: Path, stage: str, seed: int) -> str:
    """The parameter digest of one seed's learner of a trained stage."""
    tree = checkpoint.restore_raw(str(run / "models" / stage), 0)
    return digest(jax.tree.map(lambda x: np.asarray(x)[seed], tree))
