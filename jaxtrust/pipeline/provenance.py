"""Where a run or an evaluation came from: the package version, the git commit of the
code and whether its tree was dirty, the JAX and jaxlib versions, the CPU model or the
accelerator, the date and the command line. config.json and results.json carry it under
``"provenance"``; ``eval.py --pool`` compares the code versions of its sources."""

from __future__ import annotations

import datetime
import json
import platform
import subprocess
import sys
from pathlib import Path

import jax
import jaxlib

import jaxtrust

KEY = "provenance"
UNKNOWN = "unknown"
FIELDS = (
    "package_version",
    "git_commit",
    "git_dirty",
    "jax",
    "jaxlib",
    "device",
    "date",
    "command",
)


def cpu_model() -> str:
    """The CPU's model name (lscpu's), or the platform's processor string."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git(root: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(root), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def code_version(root: Path | None = None) -> tuple[str, bool | None]:
    """(commit, dirty) of the checkout holding the package (`root`: its folder), or
    ("unknown", None) outside a git checkout (an installed wheel)."""
    root = Path(jaxtrust.__file__).resolve().parent if root is None else Path(root)
    top = _git(root, "rev-parse", "--show-toplevel")
    if not top or not (root.resolve()).is_relative_to(Path(top).resolve()):
        return UNKNOWN, None
    commit = _git(root, "rev-parse", "HEAD")
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return (commit or UNKNOWN), (None if status is None else bool(status))


def device() -> str:
    """The accelerator's kind, or the CPU model when JAX runs on the CPU. Starts the
    JAX backend: call it after the command line has set XLA's flags."""
    dev = jax.devices()[0]
    return (
        cpu_model() if dev.platform == "cpu" else f"{dev.platform}: {dev.device_kind}"
    )


def collect(argv=None, root: Path | None = None) -> dict:
    """The provenance record of the running process (FIELDS)."""
    commit, dirty = code_version(root)
    return {
        "package_version": jaxtrust.__version__,
        "git_commit": commit,
        "git_dirty": dirty,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "device": device(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": " ".join(sys.argv if argv is None else argv),
    }


def of_run(run: Path) -> dict | None:
    """The provenance record in a run's (or a kept evaluation's) config.json; None when
    it has none (made before provenance was recorded) or cannot be read."""
    try:
        data = json.loads((Path(run) / "config.json").read_text())
    except (OSError, ValueError):
        return None
    return data.get(KEY) if isinstance(data, dict) else None


def versions_of_evaluation(path: Path) -> dict[str, str]:
    """{where: code version} of the training behind a finished evaluation: its run's
    config.json record, else (a pooled evaluation) the records its results.json names;
    {path: "unknown"} for an evaluation made before provenance was recorded."""
    path = Path(path)
    if (path / "config.json").is_file():
        return {str(path): version_of(of_run(path))}
    try:
        rec = json.loads((path / "results.json").read_text()).get(KEY) or {}
    except (OSError, ValueError, AttributeError):
        rec = {}
    named = rec.get("sources") or rec.get("runs") or {}
    return {str(k): version_of(v) for k, v in named.items()} or {str(path): UNKNOWN}


def version_of(record: dict | None) -> str:
    """The code version a provenance record names: its commit, marked when the tree was
    dirty; "unknown" for a record without one (a run made before provenance)."""
    if not record:
        return UNKNOWN
    commit = record.get("git_commit") or UNKNOWN
    return commit + ("+dirty" if record.get("git_dirty") else "")
