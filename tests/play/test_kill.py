"""kill -9 mid-round: the server (serve_pools.py, a process of its own over the play
tests' tiny run) is killed with SIGKILL in the middle of a participant's second scored
round, while a second participant is in the introduction. The finished rounds and
introduction are intact (every step, the total), the cut round and introduction hold
the steps whose replies came back and stay open in the file; a server started on the
database (create_app, as the command line's) marks them cut and serves again."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from starlette.testclient import TestClient
from websockets.sync.client import connect

from jaxtrust.kitchen import layout
from jaxtrust.play.server import create_app
from jaxtrust.study.schema import StudyDB

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from serve_pools import SETTINGS, SHORT  # noqa: E402

START_S = 600.0  # the server's startup (two pools compiled) on a busy machine
CUT_AT = 7  # steps of the second round played before the kill
INTRO_AT = 2  # steps of the second participant's introduction before the kill


def serve(run, db, tmp_path):
    """The server process and its port, once it listens."""
    port_file = tmp_path / "port"
    proc = subprocess.Popen(
        [sys.executable, str(HERE / "serve_pools.py"), str(run), str(db), port_file],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.monotonic() + START_S
    while not port_file.exists():
        if proc.poll() is not None:
            pytest.fail(f"the server exited {proc.returncode}: {proc.stdout.read()}")
        assert time.monotonic() < deadline, "the server did not start"
        time.sleep(0.2)
    return proc, int(port_file.read_text())


class Player:
    """A participant over a websocket: each send waits for the server's reply."""

    def __init__(self, ws):
        self.ws = ws
        self.msg = json.loads(ws.recv(timeout=60))

    def send(self, **msg) -> dict:
        self.ws.send(json.dumps(msg))
        self.msg = json.loads(self.ws.recv(timeout=60))
        return self.msg

    def keys(self, n: int, key: str = "stay") -> dict:
        for _ in range(n):
            self.send(type="key", key=key)
        return self.msg


def rounds_and_steps(path):
    with StudyDB.open(path) as db:  # read-write: SQLite recovers the WAL if needed
        rounds = list(db.rows("rounds")[1])
        steps = {r[0]: [s for s in db.rows("steps")[1] if s[0] == r[0]] for r in rounds}
    return rounds, steps


def intros_and_steps(path):
    with StudyDB.open(path) as db:
        intros = list(db.rows("introductions")[1])
        steps = [s[:2] for s in db.rows("intro_steps")[1]]
    return intros, steps


@pytest.mark.slow
def test_a_server_killed_mid_round(play_run, pools, tmp_path, capsys):
    db = tmp_path / "study.sqlite"
    StudyDB.create(db, rounds_per_task=SETTINGS.rounds_per_task).close()
    proc, port = serve(play_run, db, tmp_path)
    try:
        with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=60) as ws:
            p = Player(ws)
            assert p.msg["page"] == "consent"
            assert p.send(type="next")["page"] == "intro"
            assert p.keys(SHORT)["page"] == "instructions"
            assert p.send(type="next")["page"] == "task"
            assert p.send(type="next")["practice"] is True
            assert p.keys(SHORT, "down")["page"] == "persona"  # practice played out
            assert p.send(type="persona", text="a chef")["page"] == "round"
            score = p.keys(199, "right")["score"]  # the first scored round
            assert p.keys(1)["page"] == "persona"  # ... played out
            assert p.send(type="persona", text="a chef")["page"] == "round"
            assert p.keys(CUT_AT, "left")["steps_left"] == 200 - CUT_AT
            with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=60) as ws2:
                q = Player(ws2)
                assert q.send(type="next")["page"] == "intro"
                assert q.keys(INTRO_AT)["steps_left"] == SHORT - INTRO_AT
                # mid-round and mid-introduction, both websockets open
                os.kill(proc.pid, signal.SIGKILL)
                assert proc.wait(60) == -signal.SIGKILL
    finally:
        proc.kill()
        proc.wait(60)

    # as the killed server left the file
    rounds, steps = rounds_and_steps(db)
    # (practice, round index, complete, with a finish time)
    assert [(r[6], r[5], r[8], r[10] is not None) for r in rounds] == [
        (1, 0, 1, True),
        (0, 0, 1, True),
        (0, 1, None, False),
    ]
    practice, first, cut = rounds
    assert [len(steps[r[0]]) for r in rounds] == [SHORT, 200, CUT_AT]
    for r in rounds:  # each round's steps 0..n-1, none lost or doubled
        assert [s[1] for s in steps[r[0]]] == list(range(len(steps[r[0]])))
    for r in (practice, first):  # the totals are their steps' rewards
        assert r[7] == pytest.approx(sum(s[6] for s in steps[r[0]]))
    # the page's score before the last step, and the last step's reward
    assert first[7] == pytest.approx(score + steps[first[0]][-1][6])
    assert cut[7] is None
    # the first participant's introduction closed (SHORT steps), the second's open
    # with the INTRO_AT steps whose replies came back
    intros, intro_steps = intros_and_steps(db)
    assert [(r[1], r[2], r[4]) for r in intros] == [(1, SHORT, 1), (2, None, None)]
    a, b = intros[0][0], intros[1][0]
    assert intro_steps == [(a, t) for t in range(SHORT)] + [
        (b, t) for t in range(INTRO_AT)
    ]
    with StudyDB.open(db) as study:
        assert study.count("participants") == 2 and study.count("personas") == 2

    # a server started on the database: the cut round is marked, the rest untouched
    capsys.readouterr()
    settings = dataclasses.replace(SETTINGS, allowed_hosts=("testserver",))
    app = create_app(settings, pools, {"divided_room": layout.load("divided_room")}, db)
    err = capsys.readouterr().err
    assert "[play] 1 round(s) left open earlier marked cut" in err
    assert "[play] 1 introduction(s) left open earlier marked cut" in err
    after, steps_after = rounds_and_steps(db)
    assert after[:2] == rounds[:2] and steps_after == steps
    assert (after[2][7], after[2][8]) == (None, 0)  # no total, complete = 0
    assert after[2][10] is not None and after[2][:7] == cut[:7]
    intros_after, intro_steps_after = intros_and_steps(db)
    assert intros_after[0] == intros[0] and intro_steps_after == intro_steps
    # (steps taken, delivered, complete, with a finish time): cut, from its steps
    cut_intro = intros_after[1]
    assert cut_intro[2:5] + (cut_intro[6] is not None,) == (INTRO_AT, 0, 0, True)
    # and it serves: a new participant's visit
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        assert ws.receive_json()["page"] == "consent"
        ws.send_json({"type": "next"})
        assert ws.receive_json()["page"] == "intro"
    with StudyDB.open(db) as study:
        assert study.count("participants") == 3 and study.count("rounds") == 3
        assert study.count("introductions") == 3
