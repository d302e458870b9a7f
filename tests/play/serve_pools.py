"""The play server over the play tests' tiny run, as a process of its own, for
test_kill.py to kill with SIGKILL mid-round:

    python serve_pools.py RUN DB PORT_FILE

builds the pools as conftest.py does (trustpomdp and the still teammate, 2 slots),
makes the app with SETTINGS over the study database DB (made by the test), listens on
a free loopback port, writes that port to PORT_FILE (written whole, then renamed)
and serves with uvicorn until it is killed.
"""

from __future__ import annotations

import os
import socket
import sys
from pathlib import Path

import uvicorn

from jaxtrust.kitchen import layout
from jaxtrust.pipeline.cli import load_run
from jaxtrust.play.engine import STILL, Pool
from jaxtrust.play.server import Settings, create_app

# the play tests' short introduction and practice, two scored rounds per task (the
# second round of task 0 is the one cut), the server's 200 steps per round
SHORT = 3
SETTINGS = Settings(
    rounds_per_task=2,
    practice_steps=SHORT,
    intro_steps=SHORT,
    max_players=2,
    min_key_ms=0.0,
    layouts=("divided_room",),
    run_digest="kill",
)


def main(run: str, db: str, port_file: str) -> None:
    cfg = load_run(Path(run))
    pools = {
        ("divided_room", m): Pool(cfg, Path(run), m, slots=SETTINGS.max_players)
        for m in ("trustpomdp", STILL)
    }
    app = create_app(SETTINGS, pools, {"divided_room": layout.load("divided_room")}, db)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(16)  # connections wait in the backlog until uvicorn accepts them
    tmp = Path(port_file).with_suffix(".tmp")
    tmp.write_text(str(sock.getsockname()[1]))
    os.replace(tmp, port_file)
    uvicorn.Server(uvicorn.Config(app, ws_max_size=4096, log_level="warning")).run(
        sockets=[sock]
    )


if __name__ == "__main__":
    main(*sys.argv[1:])
