"""One participant's visit through flow.phases: what each phase shows, what each
accepted message does to the games and the records (StudyDB), and the server's
options (``Settings``). The server (server.py) owns the websockets; a Visit only
answers messages with the message to send.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from scipy import stats

from jaxtrust.kitchen import render
from jaxtrust.kitchen.constants import Event
from jaxtrust.play import flow
from jaxtrust.play.engine import KEYS, STILL
from jaxtrust.study import schema
from jaxtrust.study.design import assign

# the teammate's colour per task (not per method, so it does not tell the method)
COLOURS = ("#2a6fdb", "#2e9d4f", "#8e44ad", "#e67e22")


@dataclasses.dataclass(frozen=True)
class Settings:
    """The server's options (python -m jaxtrust.play)."""

    mode: str = "study"  # study | demo (demo: the TrustPOMDP belief is sent)
    max_players: int = 8
    idle_timeout: float = 300.0
    # key: a step per key press; tick: a step every tick_ms, the last key or a wait
    step_mode: str = "key"
    tick_ms: int = 250
    # key mode: a key sooner than this after the last step taken is dropped (a held
    # arrow key repeats about every 30 ms)
    min_key_ms: float = 50.0
    rounds_per_task: int = 2
    steps_per_round: int = 200
    practice_steps: int = 200
    # the introduction ends at the participant's first delivery, or after this many
    # steps (0: only at a delivery)
    intro_steps: int = 0
    run_digest: str = ""
    layouts: tuple[str, ...] = ()
    allowed_hosts: tuple[str, ...] = ("127.0.0.1", "localhost")


def _hex(colours: dict) -> dict:
    """{enum value: "#rrggbb"} of render's {enum: (r, g, b)} colour tables."""
    return {int(k): "#" + bytes(rgb).hex() for k, rgb in colours.items()}


def layout_message(lay) -> dict:
    """What the page needs once per layout: the grid's tiles with their colours and
    the station cells (the order of a frame's st_item)."""
    return {
        "name": lay.name,
        "height": lay.height,
        "width": lay.width,
        "tiles": np.asarray(lay.tiles).tolist(),
        "stations": np.asarray(lay.station_cells).tolist(),
        "tile_colours": _hex(render.TILE_COLOURS),
        "item_colours": _hex(render.ITEM_COLOURS),
    }


def demo_belief(step: dict) -> dict:
    """The demo panel's belief after a step (engine.Pool.step's record): per A, B, I
    the Beta mean, its central 90% interval and the confidence signal."""
    alpha, beta = step["beta"]
    lo, hi = stats.beta.interval(0.9, alpha, beta)
    return {
        "mean": list(step["belief"]),
        "interval": [[float(a), float(b)] for a, b in zip(lo, hi, strict=True)],
        "confidence": step["confidence"],
    }


class Visit:
    """One participant's progress through flow.phases and its records."""

    def __init__(self, app, slot: int, recruitment_id: str | None = None):
        self.app, self.slot, self.s = app, slot, app.state.settings
        self.recruitment_id, self.last_key = recruitment_id, float("-inf")
        self.db: schema.StudyDB = app.state.db
        self.phases = flow.phases(self.s.rounds_per_task)
        self.i, self.code, self.round_id, self.assignment = 0, None, None, None
        self.intro_id = None  # the introduction's record while it is played
        self.t, self.score, self.personas = 0, 0.0, {}
        self.ws, self.pending = None, None  # tick mode: (key, received) or None
        self.detached_at = 0.0  # when the page went away (ws None), time.monotonic

    @property
    def phase(self) -> flow.Phase:
        return self.phases[self.i]

    def pool(self):
        p = self.phase
        method = STILL if p.kind == "intro" else self.assignment.methods[p.task]
        return self.app.state.pools[self.assignment.layout, method]

    def page(self) -> dict:
        """The message that shows the current phase."""
        p = self.phase
        out = {"type": "page", "page": p.kind, "task": p.task, "round": p.round}
        out["code"] = self.code  # a reloaded page resumes the visit with it
        if p.task is not None:
            out["colour"] = COLOURS[p.task]
        if p.kind == "replay":
            out["persona"] = self.personas.get(p.round, "")
        if p.kind == "questionnaire":
            out["items"] = list(schema.STATEMENTS)
            out["attention"] = schema.ATTENTION_STATEMENT
            out["scale"] = list(schema.SCALE)
        if p.kind in ("intro", "round"):
            out["layout"] = self.app.state.layouts[self.assignment.layout]
            out["practice"] = p.practice
            out.update(self.frame())
        return out

    def steps(self) -> int:
        """The current game's length in steps (0: until a delivery)."""
        p = self.phase
        if p.kind == "intro":
            return self.s.intro_steps
        return self.s.practice_steps if p.practice else self.s.steps_per_round

    def frame(self, step: dict | None = None) -> dict:
        """The frame message's fields; after a step of a belief method in demo mode
        also the belief (demo_belief)."""
        left = self.steps() - self.t if self.steps() else None
        out = {"frame": self.pool().frame(self.slot), "score": self.score}
        out["steps_left"] = left
        if step is not None and step["belief"] is not None and self.s.mode == "demo":
            out["belief"] = demo_belief(step)
        return out

    def advance(self) -> dict:
        """Move to the next phase (starting its game if it is a round); its page."""
        self.i += 1
        p = self.phase
        if p.kind in ("intro", "round"):
            self.t, self.score = 0, 0.0
            self.pool().reset(self.slot)
            if p.kind == "intro":
                self.intro_id = self.db.start_introduction(self.code)
            if p.kind == "round" and p.practice:
                self.round_id = self.db.start_round(self.code, p.task, 0, True)
        if p.kind == "done":
            self.db.finish_participant(self.code)
        return self.page()

    def handle(self, msg, received: float) -> dict | None:
        """The reply to one accepted message (None: a key waiting for its tick)."""
        p = self.phase
        if p.kind == "consent":
            n = self.db.count("participants")
            self.assignment = assign(n, self.s.layouts)
            self.code = self.db.add_participant(
                self.assignment, self.s.run_digest, self.recruitment_id
            )
        elif p.kind in ("persona", "replay"):
            text = msg.text if p.kind == "persona" else self.personas.get(p.round, "")
            self.personas.setdefault(p.round, text)
            # the round the persona belongs to starts with it (the next phase)
            self.round_id = self.db.start_round(self.code, p.task, p.round)
            self.db.add_persona(self.round_id, text, replayed=p.kind == "replay")
        elif p.kind == "questionnaire":
            self.db.add_answers(self.code, p.task, msg.ratings, msg.attention)
        elif p.kind in ("intro", "round"):
            return self.key(msg.key, received)
        return self.advance()

    def key(self, key: str, received: float) -> dict | None:
        """A key press in a round: with --step-mode key one step of the participant's
        game and its reply; with tick the key waits for the next tick (no reply)."""
        if self.s.step_mode == "tick":
            self.pending = (key, received)  # the latest key of the tick counts
            return None
        if (received - self.last_key) * 1000.0 < self.s.min_key_ms:
            return None  # rate-limited: dropped, no step and no reply
        self.last_key = received
        return self.stepped(
            self.pool().step({self.slot: KEYS[key]})[self.slot], received
        )

    def stepped(self, out: dict, received: float) -> dict:
        """Records one step of the participant's game (engine.Pool.step's `out`); the
        frame to draw, or the next phase's page at the round's end."""
        self.t += 1
        self.score += out["reward"]
        p = self.phase
        latency = (time.perf_counter() - received) * 1000.0
        step = schema.Step(
            self.t - 1,
            out["action_agent"],
            out["action_human"],
            *out["events"],
            out["reward"],
            latency,
            out["belief"],
        )
        if p.kind == "round":
            self.db.add_step(self.round_id, step)
        else:
            self.db.add_intro_step(self.intro_id, step)
        delivered = out["events"][1] & (1 << int(Event.DELIVER_OK))
        ended = self.t >= self.steps() if self.steps() else False
        if p.kind == "intro" and (delivered or ended):
            self.db.finish_introduction(self.intro_id)
            self.intro_id = None
            return self.advance()
        if p.kind == "round" and ended:
            self.db.finish_round(self.round_id, self.score)
            self.round_id = None
            return self.advance()
        return {"type": "frame", **self.frame(out)}

    def cut(self):
        """Closes the round or introduction under way as cut short (the player left
        or idled)."""
        if self.round_id is not None:
            self.db.cut_round(self.round_id)
            self.round_id = None
        if self.intro_id is not None:
            self.db.cut_introduction(self.intro_id)
            self.intro_id = None
