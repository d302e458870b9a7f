"""Trained agents shipped with the package: one directory per record run of a layout,
each every method's learners (every seed), the trustee population and the inference
model as float32 arrays, with the run's config.json (and provenance), summary.json,
metrics.jsonl and the record's results.json, but no optimiser state or checkpoints.

``eval.py --run pretrained:NAME`` (or ``pretrained:all``) evaluates them:
``materialise`` writes a run directory outside the package from them, which eval.py
reads as any run.
``python -m jaxtrust.pretrained list`` prints what is shipped. ``export`` (through
``scripts/build_pretrained.py``) makes an entry from a run directory.

Each model is one .npz of its parameter tree, its arrays named by their paths
("params/actor/pi_0/kernel"); parameter trees are nested dicts of arrays.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np

from jaxtrust.eval.results import METHODS
from jaxtrust.pipeline import provenance
from jaxtrust.pipeline.cli import UsageError
from jaxtrust.rl import checkpoint

DIR = Path(__file__).resolve().parent
PREFIX = "pretrained:"
MODELS = ("trustees", "inference", *METHODS)  # what eval.py and a play server read
FILES = ("config.json", "summary.json", "metrics.jsonl", "results.json")
MANIFEST = "manifest.json"
MARK = "pretrained.json"  # in a materialised run directory: which entry it holds


def names(root: Path = DIR) -> list[str]:
    """The shipped entries (of `root`, default the package's), sorted."""
    return sorted(p.parent.name for p in Path(root).glob(f"*/{MANIFEST}"))


def manifest(name: str, root: Path = DIR) -> dict:
    """An entry's manifest (UsageError naming the shipped ones for an unknown name)."""
    path = Path(root) / name / MANIFEST
    if not path.is_file():
        shipped = ", ".join(names(root)) or "none"
        raise UsageError(f"no pretrained run {name!r} (shipped: {shipped})")
    return json.loads(path.read_text())


def flatten(tree, prefix: str = "") -> dict[str, np.ndarray]:
    """{path: array} of a nested dict of arrays."""
    if not isinstance(tree, dict):
        return {prefix: np.asarray(tree)}
    out = {}
    for k, v in tree.items():
        if "/" in str(k):
            raise ValueError(f"a parameter name with '/': {prefix}/{k}")
        out.update(flatten(v, f"{prefix}/{k}" if prefix else str(k)))
    return out


def unflatten(flat: dict) -> dict:
    """The nested dict of flatten's {path: array}."""
    out: dict = {}
    for path, value in flat.items():
        *heads, leaf = path.split("/")
        node = out
        for h in heads:
            node = node.setdefault(h, {})
        node[leaf] = np.asarray(value)
    return out


def export(
    run: Path, name: str, record: Path | None = None, stated=None, root: Path = DIR
) -> dict:
    """Write entry `name` of the package from run directory `run` (its models, config,
    summary and metrics; `record`: the kept evaluation whose results.json it ships,
    default the run's own). `stated` fills in provenance fields a run made before
    provenance was recorded lacks (e.g. {"git_commit": ..., "device": ...}); they are
    marked as stated. `root`: where the entry goes (default the package's
    directory). Returns the manifest."""
    if not re.fullmatch(r"[a-z0-9][a-z0-9_]*", name):
        raise UsageError(
            f"an entry's name is lower-case letters, digits and _: {name!r}"
        )
    run = Path(run)
    out = Path(root) / name
    if out.exists():
        shutil.rmtree(out)
    (out / "models").mkdir(parents=True)
    models = {}
    for m in MODELS:
        src = run / "models" / m
        if checkpoint.latest_step(str(src)) is None:
            continue
        flat = flatten(checkpoint.restore_raw(str(src), 0))
        path = out / "models" / f"{m}.npz"
        np.savez_compressed(path, **flat)
        models[m] = {
            "file": f"models/{m}.npz",
            "bytes": path.stat().st_size,
            "parameters": int(sum(a.size for a in flat.values())),
        }
    cfg = json.loads((run / "config.json").read_text())
    record_dir = Path(record) if record is not None else run
    for f, src in [
        ("config.json", run),
        ("summary.json", run),
        ("metrics.jsonl", run),
        ("results.json", record_dir),
    ]:
        if (src / f).is_file():
            shutil.copyfile(src / f, out / f)
    trained = dict(cfg.get(provenance.KEY) or {})
    if stated:
        trained.update(stated)
        trained["stated"] = sorted(stated)  # given when the entry was built
    shipped = out / "results.json"
    results = json.loads(shipped.read_text()) if shipped.is_file() else {"layouts": {}}
    means = {
        lay: {m: c["mean"] for m, c in t["methods"].items()}
        for lay, t in results["layouts"].items()
    }
    man = {
        "name": name,
        "layout": Path(cfg["layout"]).stem,
        "preset": cfg["preset"],
        "seeds": cfg["seeds"],
        "methods": [m for m in METHODS if m in models],
        "models": models,
        "bytes": sum(f.stat().st_size for f in out.rglob("*") if f.is_file()),
        "trained": trained,
        "record": str(record_dir),
        "record_means": means,
        "built": provenance.collect(),
    }
    (out / MANIFEST).write_text(json.dumps(man, indent=1) + "\n")
    return man


def materialise(name: str, out: Path, root: Path = DIR) -> Path:
    """A run directory `out` holding entry `name` (its config and models as train.py
    writes them), for eval.py; an `out` that holds anything but an earlier copy of a
    pretrained entry is refused (UsageError), so no run is overwritten."""
    man = manifest(name, root)
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not (out / MARK).is_file():
        raise UsageError(
            f"{out} holds something else than a pretrained copy; give another --out"
        )
    src = Path(root) / name
    out.mkdir(parents=True, exist_ok=True)
    for f in ("summary.json", "metrics.jsonl"):
        if (src / f).is_file():
            shutil.copyfile(src / f, out / f)
    cfg = json.loads((src / "config.json").read_text())
    cfg.setdefault(provenance.KEY, man["trained"])  # the record eval.py passes on
    (out / "config.json").write_text(json.dumps(cfg, indent=1) + "\n")
    for m, entry in man["models"].items():
        with np.load(src / entry["file"]) as z:
            tree = unflatten({k: z[k] for k in z.files})
        checkpoint.save_model(str(out / "models" / m), tree)
    (out / MARK).write_text(json.dumps({"name": name, "trained": man["trained"]}))
    return out


def resolve(spec: str, out: str | None) -> Path:
    """The run directory eval.py reads for ``pretrained:NAME`` or ``pretrained:all``
    (materialised into `out`, default runs/pretrained/NAME; all: one subdirectory per
    entry)."""
    name = spec[len(PREFIX) :]
    base = Path(out or f"runs/pretrained/{name}")
    if name == "all":
        if not names():
            raise UsageError("no pretrained runs are shipped")
        for n in names():
            materialise(n, base / n)
        return base
    materialise(name, base)
    return base


def describe() -> str:
    """The shipped entries, one paragraph each with its provenance."""
    lines = []
    for n in names():
        m = manifest(n)
        t = m["trained"]
        mb = m["bytes"] / 2**20
        lines.append(
            f"{n}: layout {m['layout']}, preset {m['preset']}, {m['seeds']} seeds, "
            f"{', '.join(m['methods'])}; {mb:.1f} MiB\n"
            f"  trained by {provenance.version_of(t)} on {t.get('device', 'unknown')}"
            f" ({t.get('date', 'date unknown')}); record {m['record']}"
        )
    return "\n".join(lines) or "no pretrained runs are shipped"
