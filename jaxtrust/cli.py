"""Shared command-line plumbing: run directories, configs on disk, clean exits."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from . import checkpoint
from .config import ConfigError, RunConfig, from_dict, to_dict


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def fail(msg: str, code: int = 2) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return code


def _diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k), b.get(k)
        if isinstance(x, dict) and isinstance(y, dict):
            out += _diff(x, y, f"{prefix}{k}.")
        elif x != y:
            out.append(f"{prefix}{k}: {x!r} there, {y!r} now")
    return out


def prepare_run_dir(out: Path, cfg: RunConfig, resume: bool, force: bool) -> None:
    """Check the run directory against the request; write config.json for a new run."""
    cfg_path = out / "config.json"
    if resume:
        if not cfg_path.is_file():
            raise UsageError(f"--resume: {out} holds no run (no config.json)")
        try:
            old = json.loads(cfg_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise UsageError(f"--resume: cannot read {cfg_path}: {exc}") from None
        try:  # fields added since the run was made count at their defaults
            old = json.loads(json.dumps(to_dict(from_dict(old, type(cfg)))))
        except (ConfigError, TypeError, ValueError):
            pass  # compared as written: the diff names what differs
        diff = _diff(old, json.loads(json.dumps(to_dict(cfg))))
        if diff:
            raise UsageError(f"--resume: {out} was made with another config ("
                             + "; ".join(diff[:4]) + (" ..." if len(diff) > 4 else "") + ")")
        return
    if out.exists() and any(out.iterdir()):
        if not force:
            raise UsageError(f"{out} already holds results; pass --resume to continue "
                             "that run or --force to replace it")
        import shutil

        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint.write_json(str(cfg_path), to_dict(cfg))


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
