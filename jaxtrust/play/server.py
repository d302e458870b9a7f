"""The play server: a Starlette app with one websocket per participant.

``GET /`` serves the page (package data, ``jaxtrust/play/static``), or the "try later"
page with status 503 while every slot of the pool is taken; ``/static`` serves only
the package's files. ``/ws`` runs one visit (``flow.phases``): the page sends the
validated messages of ``flow``, the server steps the games (``engine.Pool``) and sends
what to draw. A message that is too long, not one of flow's, or not the one its phase
accepts closes the connection (1009, 1008); so does a foreign Origin (before accepting)
and a player idle for ``idle_timeout`` seconds (4000); the round (or introduction)
under way is then recorded as cut. A page that goes away after consent (a reload)
leaves its visit detached, holding its slot: ``/ws?code=CODE`` resumes it within
``idle_timeout`` seconds, after which the next request releases it (``sweep``). A
server that starts marks the rounds and introductions an earlier one left open
(killed mid-round) as cut (``recover``). The visits themselves are visit.py's; their
records go through ``StudyDB`` (docs/STUDY.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import re
import sys
import time
import traceback
from importlib import resources

from pydantic import ValidationError
from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.responses import FileResponse, HTMLResponse
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from jaxtrust.play import flow
from jaxtrust.play.engine import KEYS
from jaxtrust.play.visit import Settings, Visit, layout_message
from jaxtrust.study import schema

STATIC = resources.files("jaxtrust.play") / "static"
TRY_LATER = (
    "<!doctype html><title>Busy</title><p>All places are taken at the moment. "
    "Please try again later.</p>"
)
IDLE, BAD, TOO_LONG, INTERNAL = 4000, 1008, 1009, 1011  # websocket close codes
# a recruiting platform's participant id, from the page's URL (?rid=...)
RECRUITMENT_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")


async def ticks(app):
    """--step-mode tick: every tick_ms one step of every game in play, one call per
    pool over all its playing slots; each slot takes its participant's last key of
    the tick, or waits (STAY). A pool whose step fails (its call or a step's record)
    closes its visits' connections with 1011: each visit is then away as after a page
    that leaves (a reload resumes it, or idle_timeout releases it and cuts its round).
    The ticks go on for every game, and each failure is counted
    (app.state.tick_failures) and logged, the first with its traceback."""
    period = app.state.settings.tick_ms / 1000.0
    app.state.tick_failures = 0
    while True:
        await asyncio.sleep(period)
        now = time.perf_counter()
        playing: dict[int, list[Visit]] = {}
        for v in list(app.state.visits.values()):
            playing_now = v.ws is not None and v.assignment is not None
            if playing_now and v.phase.kind in ("intro", "round"):
                playing.setdefault(id(v.pool()), []).append(v)
        replies, failed = [], []
        for group in playing.values():
            try:
                keys = {v.slot: KEYS[(v.pending or ("stay", now))[0]] for v in group}
                outs = group[0].pool().step(keys)
                for v in group:
                    received = (v.pending or ("stay", now))[1]
                    v.pending = None
                    replies.append((v, v.stepped(outs[v.slot], received)))
            except Exception:  # one pool's failure stops its games only
                app.state.tick_failures += 1
                first = app.state.tick_failures == 1
                print(
                    f"[play] a tick failed for {len(group)} game(s); their "
                    "connections are closed",
                    file=sys.stderr,
                )
                if first:
                    traceback.print_exc(file=sys.stderr)
                failed += [v for v in group if v not in (r[0] for r in replies)]
        for v, reply in replies:
            with contextlib.suppress(WebSocketDisconnect, RuntimeError):
                await v.ws.send_json(reply)  # a player who left is cleaned up by play
        for v in failed:
            with contextlib.suppress(WebSocketDisconnect, RuntimeError):
                await v.ws.close(code=INTERNAL)


def _origin_ok(ws: WebSocket) -> bool:
    """A browser's Origin must be this server (the Host the page was loaded from);
    clients without an Origin are no cross-site page."""
    origin = ws.headers.get("origin")
    host = ws.headers.get("host", "")
    return origin is None or origin in (f"http://{host}", f"https://{host}")


def sweep(app):
    """Releases the visits whose page has been away (detached) for idle_timeout
    seconds: their round (or introduction) under way is cut and their slot freed."""
    limit = time.monotonic() - app.state.settings.idle_timeout
    for slot, v in list(app.state.visits.items()):
        if v.ws is None and v.detached_at < limit:
            v.cut()
            del app.state.visits[slot]


async def index(request):
    sweep(request.app)
    if len(request.app.state.visits) >= request.app.state.settings.max_players:
        return HTMLResponse(TRY_LATER, status_code=503)
    return FileResponse(str(STATIC / "index.html"))


def _visit_of(ws: WebSocket) -> Visit | None | int:
    """The visit a websocket plays: a new one, or with ?code= the detached visit it
    resumes (a reloaded page); a close code where it is refused."""
    app = ws.app
    rid, code = ws.query_params.get("rid"), ws.query_params.get("code")
    if not _origin_ok(ws) or (rid is not None and not RECRUITMENT_ID.fullmatch(rid)):
        return BAD
    if code is not None:
        held = [v for v in app.state.visits.values() if v.code == code and not v.ws]
        return held[0] if held else BAD
    free = sorted(set(range(app.state.settings.max_players)) - set(app.state.visits))
    if not free:
        return 1013  # try again later
    visit = Visit(app, free[0], rid)
    app.state.visits[visit.slot] = visit
    return visit


async def play(ws: WebSocket):
    app = ws.app
    sweep(app)
    visit = _visit_of(ws)
    if isinstance(visit, int):
        await ws.close(code=visit)
        return
    visit.ws, release = ws, True
    try:
        await ws.accept()
        await ws.send_json(visit.page())
        while visit.phase.kind != "done":
            try:
                raw = await asyncio.wait_for(
                    ws.receive_text(), app.state.settings.idle_timeout
                )
            except TimeoutError:
                await ws.close(code=IDLE, reason="idle")
                return
            received = time.perf_counter()
            if len(raw) > flow.MAX_MESSAGE_CHARS:
                await ws.close(code=TOO_LONG)
                return
            try:
                msg = flow.MESSAGE.validate_json(raw)
            except ValidationError:
                await ws.close(code=BAD, reason="invalid message")
                return
            if msg.type != flow.EXPECTS[visit.phase.kind]:
                await ws.close(code=BAD, reason="out of order")
                return
            reply = visit.handle(msg, received)
            if reply is not None:
                await ws.send_json(reply)
        await ws.close()
    except WebSocketDisconnect:
        # the page went away (a reload, a lost network): a consented visit waits
        # idle_timeout seconds for the page to come back with its code
        release = visit.code is None
    finally:
        if release:
            visit.cut()
            del app.state.visits[visit.slot]
        else:
            visit.ws, visit.detached_at = None, time.monotonic()


def recover(db_path) -> int:
    """Marks cut (complete = 0) the rounds and introductions an earlier server left
    open: one that was killed mid-round (kill -9, a crash, a power cut) never closed
    them, and no visit of a new server plays them. Returns their count (also said on
    stderr)."""
    with schema.StudyDB.open(db_path) as db:
        rounds, intros = db.cut_open_rounds(), db.cut_open_introductions()
    if rounds:
        print(f"[play] {rounds} round(s) left open earlier marked cut", file=sys.stderr)
    if intros:
        print(
            f"[play] {intros} introduction(s) left open earlier marked cut",
            file=sys.stderr,
        )
    return rounds + intros


def create_app(settings: Settings, pools: dict, layouts: dict, db_path) -> Starlette:
    """The app over compiled pools {(layout, method): engine.Pool} (STILL included;
    those the visits reach), layouts {name: kitchen Layout} and the study database at
    db_path (made by StudyDB.create). A new app holds no visit yet: the rounds left
    open in the database are an earlier server's, and are marked cut (``recover``)."""
    recover(db_path)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        # opened in the server's thread: an SQLite connection stays in its thread
        with schema.StudyDB.open(db_path) as db:
            app.state.db = db
            if settings.step_mode != "tick":
                yield
                return
            task = asyncio.create_task(ticks(app))
            try:
                yield
            finally:
                task.cancel()

    hosts = list(settings.allowed_hosts)
    app = Starlette(
        routes=[
            Route("/", index),
            WebSocketRoute("/ws", play),
            Mount("/static", StaticFiles(directory=str(STATIC)), name="static"),
        ],
        # a foreign Host header (DNS rebinding) is refused before any route
        middleware=[Middleware(TrustedHostMiddleware, allowed_hosts=hosts)],
        lifespan=lifespan,
    )
    app.state.settings, app.state.pools = settings, pools
    app.state.layouts = {k: layout_message(v) for k, v in layouts.items()}
    app.state.visits = {}
    return app
