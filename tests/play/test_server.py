"""The play server in process (Starlette's TestClient): a scripted participant's
visit and its records, the full pool, the Origin check and each bad message."""

import json
import time

import pytest
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from jaxtrust.kitchen import layout
from jaxtrust.kitchen.constants import Action, Event
from jaxtrust.play.engine import KEYS
from jaxtrust.play.server import BAD, IDLE, TOO_LONG, Settings, create_app
from jaxtrust.study.schema import ITEMS, StudyDB

SHORT = 3  # steps of the introduction and of a practice round here


def make_app(tmp_path, pools, **kw):
    settings = Settings(
        **{
            "rounds_per_task": 1,
            "practice_steps": SHORT,
            "intro_steps": SHORT,
            "max_players": 2,
            "layouts": ("divided_room",),
            "allowed_hosts": ("testserver",),
            "run_digest": "test",
            "min_key_ms": 0.0,
            **kw,
        }
    )
    path = tmp_path / "study.sqlite"
    StudyDB.create(path, rounds_per_task=1).close()
    lay = {"divided_room": layout.load("divided_room")}
    return create_app(settings, pools, lay, path), path


def keys(ws, n, key="stay"):
    for _ in range(n):
        ws.send_json({"type": "key", "key": key})
        msg = ws.receive_json()
    return msg


def to_persona(ws):
    """From the consent page to the first persona page."""
    assert ws.receive_json()["page"] == "consent"
    ws.send_json({"type": "next"})
    assert ws.receive_json()["page"] == "intro"
    assert keys(ws, SHORT)["page"] == "instructions"
    ws.send_json({"type": "next"})
    task = ws.receive_json()
    assert (task["page"], task["task"]) == ("task", 0)
    ws.send_json({"type": "next"})
    practice = ws.receive_json()
    assert (practice["page"], practice["practice"]) == ("round", True)
    assert keys(ws, SHORT)["page"] == "persona"


# a walk through divided_room's right half: moves, a lettuce taken, waits
SCRIPT = ["right", "right", "right", "down", "left", "stay", "up", "left"]


def test_a_scripted_participant_plays_a_round(tmp_path, pools):
    app, path = make_app(tmp_path, pools)
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        to_persona(ws)
        ws.send_json({"type": "persona", "text": "a careful chef"})
        start = ws.receive_json()
        assert (start["page"], start["practice"], start["steps_left"]) == (
            "round",
            False,
            200,
        )
        assert "belief" not in start  # study mode shows no belief
        for t in range(199):
            msg = keys(ws, 1, SCRIPT[t % len(SCRIPT)])
            assert msg["type"] == "frame" and msg["steps_left"] == 199 - t
            assert "belief" not in msg
        score = msg["score"]
        end = keys(ws, 1)
        assert end["page"] == "questionnaire"
        assert end["items"][0].startswith("I can easily understand")
        ws.send_json({"type": "answers", "ratings": [5] * len(ITEMS), "attention": 4})
        assert ws.receive_json()["page"] == "task"
    with StudyDB.open(path, readonly=True) as db:
        ((pid, code, *_),) = db.rows("participants")[1]
        rounds = list(db.rows("rounds")[1])
        # the practice round (3 steps) and the scored one, both complete: the
        # introduction is no round
        assert [(r[2], r[5], r[6], r[8]) for r in rounds] == [
            (0, 0, 1, 1),
            (0, 0, 0, 1),
        ]
        # the introduction, ended by its step limit (SHORT) without a delivery
        ((intro, i_pid, *outcome),) = db.rows("introductions")[1]
        assert (i_pid, *outcome[:3]) == (pid, SHORT, 0, 1)
        assert outcome[3] <= outcome[4] <= rounds[0][9]  # started, finished
        intro_steps = list(db.rows("intro_steps")[1])
        assert [(s[0], s[1]) for s in intro_steps] == [(intro, t) for t in range(3)]
        assert {s[3] for s in intro_steps} == {int(Action.STAY)}  # the human waited
        scored = rounds[1][0]
        steps = [s for s in db.rows("steps")[1] if s[0] == scored]
        assert [s[1] for s in steps] == list(range(200))
        total = sum(s[6] for s in steps)
        assert rounds[1][7] == pytest.approx(total)
        # the last reply showed the score before the 200th step
        assert total == pytest.approx(score + steps[-1][6])
        assert all(s[8] is not None and 0 <= s[8] <= 1 for s in steps)  # belief A
        assert {s[3] for s in steps} >= {11, 12, 13, 14, 0}  # the human's moves
        assert all(s[7] >= 0 for s in steps)  # latency
        assert [p[2] for p in db.rows("personas")[1]] == ["a careful chef"]
        (answers,) = list(db.rows("answers")[1])
        assert answers[4:11] == (5,) * 7 and answers[-2] == 1  # attention passed
    # the page left mid-visit: the visit waits for it (detached), holding its slot
    assert [v.ws for v in app.state.visits.values()] == [None]


def test_demo_mode_sends_the_belief(tmp_path, pools):
    app, _ = make_app(tmp_path, pools, mode="demo")
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        to_persona(ws)
        ws.send_json({"type": "persona", "text": "x"})
        ws.receive_json()
        belief = keys(ws, 1)["belief"]
        assert len(belief["mean"]) == 3 and all(0 <= b <= 1 for b in belief["mean"])
        # each mean inside its 90% interval, within [0, 1]; confidences in [0, 1]
        for m, (lo, hi) in zip(belief["mean"], belief["interval"], strict=True):
            assert 0 <= lo < m < hi <= 1
        assert all(0 <= c <= 1 for c in belief["confidence"])


def test_a_full_pool_says_try_later(tmp_path, pools):
    app, _ = make_app(tmp_path, pools, max_players=1)
    with TestClient(app) as client:
        page = client.get("/")
        assert page.status_code == 200 and "play.js" in page.text
        assert client.get("/static/play.js").status_code == 200
        with client.websocket_connect("/ws") as ws:
            ws.receive_json()
            busy = client.get("/")
            assert busy.status_code == 503 and "try again later" in busy.text
            with pytest.raises(WebSocketDisconnect) as e:
                with client.websocket_connect("/ws") as ws2:
                    ws2.receive_json()
            assert e.value.code == 1013
        assert client.get("/").status_code == 200  # released at the disconnect


def test_a_foreign_origin_is_refused(tmp_path, pools):
    app, _ = make_app(tmp_path, pools)
    with TestClient(app) as client:
        with pytest.raises(WebSocketDisconnect) as e:
            with client.websocket_connect(
                "/ws", headers={"origin": "http://evil.example"}
            ) as ws:
                ws.receive_json()
        assert e.value.code == BAD
        with client.websocket_connect(
            "/ws", headers={"origin": "http://testserver"}
        ) as ws:
            assert ws.receive_json()["page"] == "consent"
        # and a foreign Host header is refused before any route (TrustedHost)
        assert client.get("/", headers={"host": "evil.example"}).status_code == 400


def test_no_file_outside_the_package_is_served(tmp_path, pools):
    app, _ = make_app(tmp_path, pools)
    with TestClient(app) as client:
        assert client.get("/static/../server.py").status_code == 404
        assert client.get("/static/%2e%2e/server.py").status_code == 404


BAD_AT_CONSENT = [
    ("not json", BAD),
    (json.dumps({"type": "jump"}), BAD),
    (json.dumps({"type": "next", "extra": 1}), BAD),
    (json.dumps({"type": "key", "key": "stay"}), BAD),  # out of order
    (json.dumps({"type": "persona", "text": "x" * 3000}), TOO_LONG),
]


@pytest.mark.parametrize(("raw", "code"), BAD_AT_CONSENT)
def test_bad_messages_close_the_connection(tmp_path, pools, raw, code):
    app, path = make_app(tmp_path, pools)
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        ws.receive_json()
        ws.send_text(raw)
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == code
    assert app.state.visits == {}


BAD_IN_A_VISIT = [
    {"type": "key", "key": "jump"},
    {"type": "key", "key": 11},
    {"type": "persona", "text": "x" * 501},
    {"type": "persona", "text": ""},
    {"type": "next"},  # out of order: the persona page needs a persona
]


@pytest.mark.parametrize("msg", BAD_IN_A_VISIT)
def test_bad_messages_at_the_persona_page(tmp_path, pools, msg):
    app, path = make_app(tmp_path, pools)
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        to_persona(ws)
        ws.send_json(msg)
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == BAD
    with StudyDB.open(path, readonly=True) as db:
        assert db.count("personas") == 0


def test_leaving_mid_round_cuts_it_after_the_timeout(tmp_path, pools):
    """A page that leaves mid-round and does not come back within idle_timeout: its
    round is marked cut (complete = 0), with no total and the steps it had, and the
    slot is freed."""
    app, path = make_app(tmp_path, pools, idle_timeout=0.3)
    with TestClient(app) as client:
        with client.websocket_connect("/ws") as ws:
            to_persona(ws)
            ws.send_json({"type": "persona", "text": "p"})
            ws.receive_json()
            keys(ws, 5)
        client.get("/")
        assert len(app.state.visits) == 1  # held for the page to come back
        time.sleep(0.4)
        client.get("/")  # a request releases the visits away too long
        assert app.state.visits == {}
    with StudyDB.open(path, readonly=True) as db:
        scored = [r for r in db.rows("rounds")[1] if r[6] == 0]
        assert [(r[7], r[8]) for r in scored] == [(None, 0)]
        assert sum(1 for s in db.rows("steps")[1] if s[0] == scored[0][0]) == 5


def test_a_reloaded_page_resumes_the_visit(tmp_path, pools):
    """The page comes back with its code: the same round goes on where it was, and
    the round holds its 200 steps, complete."""
    app, path = make_app(tmp_path, pools)
    with TestClient(app) as client:
        with client.websocket_connect("/ws") as ws:
            to_persona(ws)
            ws.send_json({"type": "persona", "text": "p"})
            code = ws.receive_json()["code"]
            before = keys(ws, 5, "down")
        with pytest.raises(WebSocketDisconnect) as e:  # an unknown code is refused
            with client.websocket_connect("/ws?code=0123456789abcdef") as ws:
                ws.receive_json()
        assert e.value.code == BAD
        with client.websocket_connect(f"/ws?code={code}") as ws:
            page = ws.receive_json()
            assert (page["page"], page["steps_left"]) == ("round", 195)
            assert page["frame"] == before["frame"]
            assert keys(ws, 195)["page"] == "questionnaire"
            # while its page is there, a second page with the code is refused
            with pytest.raises(WebSocketDisconnect) as e:
                with client.websocket_connect(f"/ws?code={code}") as ws2:
                    ws2.receive_json()
            assert e.value.code == BAD
    with StudyDB.open(path, readonly=True) as db:
        scored = [r for r in db.rows("rounds")[1] if r[6] == 0]
        assert [(r[8], r[0]) for r in scored] == [(1, scored[0][0])]
        assert sum(1 for s in db.rows("steps")[1] if s[0] == scored[0][0]) == 200


def test_a_reload_mid_introduction_resumes_it(tmp_path, pools):
    """A page reloaded in the introduction goes on with the same introduction at the
    same step: one record, its steps 0..n-1 whichever page sent them."""
    app, path = make_app(tmp_path, pools, intro_steps=5)
    with TestClient(app) as client:
        with client.websocket_connect("/ws") as ws:
            ws.receive_json()
            ws.send_json({"type": "next"})
            code = ws.receive_json()["code"]
            before = keys(ws, 2, "down")
        with client.websocket_connect(f"/ws?code={code}") as ws:
            page = ws.receive_json()
            assert (page["page"], page["steps_left"]) == ("intro", 3)
            assert page["frame"] == before["frame"]
            assert keys(ws, 3, "left")["page"] == "instructions"
    with StudyDB.open(path, readonly=True) as db:
        ((intro, _, taken, delivered, complete, *_),) = db.rows("introductions")[1]
        assert (taken, delivered, complete) == (5, 0, 1)
        steps = list(db.rows("intro_steps")[1])
        assert [(s[0], s[1]) for s in steps] == [(intro, t) for t in range(5)]
        assert [s[3] for s in steps] == [int(Action.DOWN)] * 2 + [int(Action.LEFT)] * 3


def test_an_introduction_left_open_is_cut(tmp_path, pools, capsys):
    """An introduction whose page goes away is cut after idle_timeout; one a server
    left open (here: a visit held by the first app, as by a server killed) is cut by
    the next server on the database, with the steps it had."""
    app, path = make_app(tmp_path, pools, intro_steps=10, idle_timeout=0.3)
    with TestClient(app) as client:
        for n in (2, 4):  # two visits leave mid-introduction
            with client.websocket_connect("/ws") as ws:
                ws.receive_json()
                ws.send_json({"type": "next"})
                ws.receive_json()
                keys(ws, n)
        time.sleep(0.4)
        # the first visit's page is away too long, the second's page comes back
        (second,) = [v for v in app.state.visits.values() if v.t == 4]
        second.detached_at = time.monotonic()
        client.get("/")  # releases the first visit only
        assert list(app.state.visits.values()) == [second]
    capsys.readouterr()
    settings = app.state.settings
    lay = {"divided_room": layout.load("divided_room")}
    create_app(settings, pools, lay, path)  # a server after the first one's death
    assert "[play] 1 introduction(s) left open earlier marked cut" in (
        capsys.readouterr().err
    )
    with StudyDB.open(path, readonly=True) as db:
        rows = [r[2:5] + (r[6] is not None,) for r in db.rows("introductions")[1]]
        assert rows == [(2, 0, 0, True), (4, 0, 0, True)]
        assert db.count("intro_steps") == 6 and db.count("rounds") == 0


def test_a_rating_of_8_is_refused(tmp_path, pools):
    app, path = make_app(tmp_path, pools)
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        to_persona(ws)
        ws.send_json({"type": "persona", "text": "p"})
        ws.receive_json()
        assert keys(ws, 200)["page"] == "questionnaire"
        ws.send_json({"type": "answers", "ratings": [8] + [4] * 6, "attention": 4})
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == BAD
    with StudyDB.open(path, readonly=True) as db:
        assert db.count("answers") == 0


@pytest.mark.parametrize(
    "ratings, attention",
    [([8] + [4] * 6, 4), ([4] * 6, 4), ([4] * 8, 4), ([4] * 7, 0), ([4.0] * 7, 4)],
)
def test_the_validator_refuses_bad_answers(ratings, attention):
    from pydantic import ValidationError

    from jaxtrust.play.flow import MESSAGE

    msg = {"type": "answers", "ratings": ratings, "attention": attention}
    with pytest.raises(ValidationError):
        MESSAGE.validate_json(json.dumps(msg))
    ok = {"type": "answers", "ratings": [1, 2, 3, 4, 5, 6, 7], "attention": 4}
    assert MESSAGE.validate_json(json.dumps(ok)).ratings == [1, 2, 3, 4, 5, 6, 7]


def test_an_idle_player_is_released(tmp_path, pools):
    app, _ = make_app(tmp_path, pools, idle_timeout=0.3)
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        ws.receive_json()
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == IDLE
    assert app.state.visits == {}


def test_tick_mode_steps_without_keys(tmp_path, pools):
    """--step-mode tick: the games step on the timer, a step without a key waits, and
    a key sent in a tick is that tick's action."""
    app, path = make_app(tmp_path, pools, step_mode="tick", tick_ms=100)
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        assert ws.receive_json()["page"] == "consent"
        ws.send_json({"type": "next"})
        assert ws.receive_json()["page"] == "intro"
        # no key: the introduction's SHORT steps pass by the timer alone
        msgs = [ws.receive_json() for _ in range(SHORT)]
        assert [m["type"] for m in msgs] == ["frame"] * (SHORT - 1) + ["page"]
        assert msgs[-1]["page"] == "instructions"
        ws.send_json({"type": "next"})
        ws.receive_json()
        ws.send_json({"type": "next"})
        assert ws.receive_json()["practice"] is True
        ws.send_json({"type": "key", "key": "down"})
        msgs = [ws.receive_json() for _ in range(SHORT)]
        assert msgs[-1]["page"] == "persona"
        # the human stays at its start (cell 22) until the tick that moves it a row
        # down (35)
        seen = [m["frame"]["pos"][1] for m in msgs[:-1]]
        assert seen == sorted(seen) and set(seen) <= {22, 35}
    with StudyDB.open(path, readonly=True) as db:
        humans = [s[3] for s in db.rows("steps")[1]]
        assert sorted(humans) == [0] * (SHORT - 1) + [12]  # one DOWN, waits


def test_a_failed_tick_closes_its_games_and_the_ticks_go_on(
    tmp_path, pools, monkeypatch, capsys
):
    """A pool whose step raises in tick mode closes its visits' connections with
    1011 (logged with the traceback, counted); the next participant's game then
    steps on the timer as before."""
    from jaxtrust.play.engine import STILL

    still = pools[("divided_room", STILL)]
    step, calls = still.step, []

    def failing_once(keys):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("a broken step")
        return step(keys)

    monkeypatch.setattr(still, "step", failing_once)
    app, _ = make_app(tmp_path, pools, step_mode="tick", tick_ms=50)
    with TestClient(app) as client:
        with client.websocket_connect("/ws") as ws:
            ws.receive_json()
            ws.send_json({"type": "next"})
            assert ws.receive_json()["page"] == "intro"
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_json()
            assert closed.value.code == 1011
        assert app.state.tick_failures == 1
        with client.websocket_connect("/ws") as ws:
            ws.receive_json()
            ws.send_json({"type": "next"})
            assert ws.receive_json()["page"] == "intro"
            msgs = [ws.receive_json() for _ in range(SHORT)]
            assert [m["type"] for m in msgs] == ["frame"] * (SHORT - 1) + ["page"]
    err = capsys.readouterr().err
    assert "a tick failed for 1 game(s)" in err and "RuntimeError: a broken step" in err
    assert app.state.tick_failures == 1


def test_two_participants_share_a_pool_apart(tmp_path, pools):
    """Two visits in the introduction at once sit in two slots of the still pool: each
    key moves its own chef only."""
    app, _ = make_app(tmp_path, pools, intro_steps=10)
    with TestClient(app) as client:
        with client.websocket_connect("/ws") as a, client.websocket_connect("/ws") as b:
            for ws in (a, b):
                ws.receive_json()
                ws.send_json({"type": "next"})
                assert ws.receive_json()["frame"]["pos"][1] == 22
            assert sorted(app.state.visits) == [0, 1]
            assert keys(a, 1, "down")["frame"]["pos"][1] == 35
            assert keys(b, 1, "right")["frame"]["pos"][1] == 23
            assert keys(a, 1, "stay")["frame"]["pos"][1] == 35
            assert keys(b, 1, "left")["frame"]["pos"][1] == 22


def test_a_recruitment_id_from_the_url(tmp_path, pools):
    app, path = make_app(tmp_path, pools)
    with TestClient(app) as client:
        with client.websocket_connect("/ws?rid=abc_123-X") as ws:
            ws.receive_json()
            ws.send_json({"type": "next"})
            ws.receive_json()
        for bad in ("../../etc", "x" * 65, "a b", ""):
            with pytest.raises(WebSocketDisconnect) as e:
                with client.websocket_connect("/ws", params={"rid": bad}) as ws:
                    ws.receive_json()
            assert e.value.code == BAD
    with StudyDB.open(path, readonly=True) as db:
        assert [p[2] for p in db.rows("participants")[1]] == ["abc_123-X"]


def test_keys_are_rate_limited(tmp_path, pools):
    """A key sooner than min_key_ms after the last step is dropped: no step, no
    reply; the next message is read as usual."""
    app, _ = make_app(tmp_path, pools, min_key_ms=60_000.0, intro_steps=10)
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        ws.receive_json()
        ws.send_json({"type": "next"})
        ws.receive_json()
        visit = app.state.visits[0]
        assert keys(ws, 1, "down")["frame"]["pos"][1] == 35
        ws.send_json({"type": "key", "key": "up"})  # dropped
        ws.send_json({"type": "next"})  # out of order: closes, after the key was read
        with pytest.raises(WebSocketDisconnect):
            ws.receive_json()
    assert visit.t == 1 and visit.pool().frame(visit.slot)["pos"][1] == 35


def test_the_introduction_ends_at_a_delivery(tmp_path, pools, salad):
    """With no step limit (the server's default) the introduction lasts until the
    participant delivers a salad; it is recorded with each of its steps."""
    app, path = make_app(tmp_path, pools, intro_steps=0)
    with TestClient(app) as client, client.websocket_connect("/ws") as ws:
        ws.receive_json()
        ws.send_json({"type": "next"})
        assert ws.receive_json()["steps_left"] is None
        replies = [keys(ws, 1, k) for k in salad]
        assert [m["type"] for m in replies] == ["frame"] * (len(salad) - 1) + ["page"]
        assert replies[-1]["page"] == "instructions"
        assert replies[-2]["score"] == 211.0 - 199.0  # all but the delivery's step
    with StudyDB.open(path, readonly=True) as db:
        cols, rows = db.rows("introductions")
        (intro,) = [dict(zip(cols, r, strict=True)) for r in rows]
        assert (intro["steps_taken"], intro["delivered"], intro["complete"]) == (
            len(salad),
            1,
            1,
        )
        assert intro["started_at"] <= intro["finished_at"]
        steps = list(db.rows("intro_steps")[1])
        assert [s[1] for s in steps] == list(range(len(salad)))
        assert {s[0] for s in steps} == {intro["id"]}
        # the keys as the kitchen ran them (an arrow at a station interacts), the
        # still teammate's waits, the delivery on the last step only
        assert all(
            s[3] in (KEYS[k], Action.INTERACT)
            for s, k in zip(steps, salad, strict=True)
        )
        assert {s[2] for s in steps} == {int(Action.STAY)}
        delivered = [bool(s[5] & (1 << int(Event.DELIVER_OK))) for s in steps]
        assert delivered == [False] * (len(salad) - 1) + [True]
        assert sum(s[6] for s in steps) == pytest.approx(211.0)  # the page's score
        assert all(s[7] >= 0 for s in steps)  # latency
        assert db.count("rounds") == 0 and db.count("steps") == 0  # no round


def test_the_demo_belief_interval():
    from jaxtrust.play.visit import demo_belief

    # Beta(1, 1) is uniform: its central 90% is [0.05, 0.95]
    step = {"belief": (0.5, 0.5, 0.5), "beta": ([1, 1, 1], [1, 1, 1])}
    out = demo_belief({**step, "confidence": [0.0, 0.1, 0.2]})
    assert out["interval"] == [pytest.approx([0.05, 0.95])] * 3
    assert out["confidence"] == [0.0, 0.1, 0.2]
