"""The play server under scripted players: ``python -m jaxtrust.bench play --players 8
[--steps 200] [--run RUN] [--key-ms 100] [--json]``.

The server is the command line's (``python -m jaxtrust.play``: ``plan`` and ``build``
over the run, a fresh study database) on uvicorn in a thread of this process, on a
free 127.0.0.1 port, with ``--max-players PLAYERS`` (each pool has a slot per player),
no key dropped as too soon (``min_key_ms`` 0) and an introduction of one step (the
server's ends at a delivery, which scripted keys need not make). ``PLAYERS`` players
(bench/play_clients.py, one process beside it: their Python would otherwise share the
server's interpreter lock) play the visit through the websocket protocol, each until
``STEPS`` of its keys in rounds have their replies, a key every ``KEY_MS`` ms at most.

Measured: each round key's round trip at the player (key sent to reply received:
the step, its record written to the database, the reply), its p50 and p99; the
latency the server records per step (``steps.latency_ms``: key received to the step's
result); the startup (the pools built and compiled, the server listening) and the XLA
compilation time within it; and the XLA compilations after startup, which should be
none. Compilations are counted with a ``jax.monitoring`` listener on JAX's
backend-compile event (``/jax/core/compile/backend_compile_duration``), which JAX
records around every XLA compilation of a jitted function, an AOT ``.compile()`` or
an eager operation's first call alike, persistent-cache hits included (the
``/jax/compilation_cache/...`` events exist only with that cache on). The pools built
are those the players reach (design.assign's methods and layouts of slots 0..PLAYERS-1,
the tasks their STEPS reach, and the still teammate): with 8 players on one layout,
every pool the command line builds.

Without ``--run`` the shipped ``pretrained:divided_room`` agents are served (every
method trained, as the command line needs; nothing to train), materialised into a
temporary folder, which also holds the database.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import jax
import numpy as np
import uvicorn

from jaxtrust import pretrained
from jaxtrust.pipeline.provenance import cpu_model
from jaxtrust.play.__main__ import build, parse, plan
from jaxtrust.study.design import METHODS, assign
from jaxtrust.study.schema import StudyDB

BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
DEFAULT_RUN = "pretrained:divided_room"
TARGETS = {"p99_ms": 20.0, "compiles_after_startup": 0}
START_S = 120.0  # the longest wait for uvicorn to listen once the pools are built


class CompileCounter:
    """The XLA compilations of this process while entered: [(function, seconds)],
    from JAX's backend-compile event (module docstring)."""

    def __init__(self):
        self.compiles: list[tuple[str, float]] = []

    def __call__(self, event: str, duration: float, **kw):
        if event == BACKEND_COMPILE:
            self.compiles.append((str(kw.get("fun_name", "")), float(duration)))

    def __enter__(self):
        jax.monitoring.register_event_duration_secs_listener(self)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_duration_listener(self)


def reached(players: int, steps: int, settings) -> tuple[set[str], set[str]]:
    """(layouts, methods) the first `players` participants reach in `steps` round
    steps each: their assignments' layouts and the methods of the tasks reached."""
    per_task = settings.practice_steps + settings.rounds_per_task * (
        settings.steps_per_round
    )
    tasks = min(len(METHODS), -(-steps // per_task))
    layouts, methods = set(), set()
    for k in range(players):
        a = assign(k, settings.layouts)
        layouts.add(a.layout)
        methods.update(a.methods[:tasks])
    return layouts, methods


@dataclasses.dataclass
class Served:
    """uvicorn serving `app` in a thread on a free loopback port."""

    app: object

    def __enter__(self):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        # log_config None: uvicorn's own (logging.config.dictConfig) would close
        # the handlers this process has, a test runner's among them
        config = uvicorn.Config(
            self.app,
            ws_max_size=4096,
            log_level="warning",
            log_config=None,
            timeout_graceful_shutdown=5,
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True
        )
        self.thread.start()
        deadline = time.monotonic() + START_S
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the play server did not start")
            time.sleep(0.02)
        self.url = f"ws://127.0.0.1:{self.sock.getsockname()[1]}/ws"
        return self

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(30)
        self.sock.close()


def clients(url: str, players: int, steps: int, key_ms: float) -> list[list[float]]:
    """The players' round trips (ms), from bench/play_clients.py in its process."""
    timeout = 120 + players * steps * max(key_ms, 50.0) / 1000.0
    out = subprocess.run(
        [sys.executable, "-m", "jaxtrust.bench.play_clients", url]
        + [str(players), str(steps), str(key_ms)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if out.returncode != 0:
        raise RuntimeError(f"the players failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.splitlines()[-1])["latencies_ms"]


def bench_play(
    players: int = 8,
    steps: int = 200,
    run: str | None = None,
    key_ms: float = 100.0,
    command: str | None = None,
    **_,
) -> dict:
    """Per-step latency of the play server under `players` scripted players, its
    startup compilation and its compilations after startup (module docstring)."""
    run = run or DEFAULT_RUN
    date = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    with tempfile.TemporaryDirectory() as tmp, CompileCounter() as counter:
        t0 = time.perf_counter()
        run_dir = run
        if run.startswith(pretrained.PREFIX):
            run_dir = str(pretrained.resolve(run, str(Path(tmp) / "run")))
        db = Path(tmp) / "study.sqlite"
        args = parse(
            ["--run", run_dir, "--db", str(db), "--max-players", str(players)]
            + ["--min-key-ms", "0"]
        )
        settings, runs, layouts = plan(args)
        settings = dataclasses.replace(settings, intro_steps=1)
        names, methods = reached(players, steps, settings)
        runs = {k: v for k, v in runs.items() if k in names}
        app = build(
            settings,
            runs,
            {k: v for k, v in layouts.items() if k in names},
            db,
            methods=[m for m in METHODS if m in methods],
        )
        with Served(app) as served:
            startup_s = time.perf_counter() - t0
            at_start = len(counter.compiles)
            lat = clients(served.url, players, steps, key_ms)
        after = counter.compiles[at_start:]
        startup = counter.compiles[:at_start]
        with StudyDB.open(db, readonly=True) as study:
            recorded = [s[7] for s in study.rows("steps")[1]]
    flat = np.array([x for p in lat for x in p], float)
    server = np.array(recorded, float)
    pct = lambda a, q: float(np.percentile(a, q)) if a.size else float("nan")  # noqa: E731
    out = {
        "bench": "play",
        "command": command
        or f"python -m jaxtrust.bench play --players {players} --steps {steps}",
        "machine": cpu_model(),
        "date": date,
        "jax": jax.__version__,
        "device": str(jax.devices()[0].device_kind),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "run": run,
        "layouts": sorted(runs),
        "pools": len(app.state.pools),
        "players": players,
        "steps": steps,
        "key_ms": key_ms,
        "step_count": int(flat.size),
        "steps_per_player": [len(p) for p in lat],
        "recorded_steps": int(server.size),
        "p50_ms": pct(flat, 50),
        "p99_ms": pct(flat, 99),
        "max_ms": float(flat.max()) if flat.size else float("nan"),
        "server_p50_ms": pct(server, 50),
        "server_p99_ms": pct(server, 99),
        "startup_s": startup_s,
        "startup_compile_s": float(sum(d for _, d in startup)),
        "startup_compiles": len(startup),
        "compiles_after_startup": len(after),
        "compiled_after_startup": sorted({name for name, _ in after}),
        "targets": dict(TARGETS),
    }
    out["meets_targets"] = bool(
        out["p99_ms"] < TARGETS["p99_ms"]
        and out["compiles_after_startup"] <= TARGETS["compiles_after_startup"]
    )
    return out
