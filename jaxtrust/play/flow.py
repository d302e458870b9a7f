"""One participant's visit (C.8) as a sequence of phases, and the messages a page may
send in each.

The server owns the visit: a phase names the one message type it accepts (``EXPECTS``),
and any other is out of order. Messages are validated by pydantic models (strict types,
no extra fields): the kitchen's arrow keys and wait, ratings 1..7 of every item, a
persona of at most ``PERSONA_MAX_CHARS`` characters.
"""

from __future__ import annotations

from typing import Annotated, Literal, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from jaxtrust.play.engine import KEYS
from jaxtrust.study.design import METHODS
from jaxtrust.study.schema import ITEMS, PERSONA_MAX_CHARS

MAX_MESSAGE_CHARS = 2048  # the longest message: a persona of 500 characters in JSON
Rating = Annotated[int, Field(ge=1, le=7)]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class Next(_Message):
    """Go on from a page (consent, instructions, a task's page, a shown persona)."""

    type: Literal["next"]


class Key(_Message):
    """One key press in a round."""

    type: Literal["key"]
    key: Literal[tuple(KEYS)]


class Persona(_Message):
    """The persona the participant writes before a round of the first task."""

    type: Literal["persona"]
    text: str = Field(min_length=1, max_length=PERSONA_MAX_CHARS)


class Answers(_Message):
    """The questionnaire after a task: the seven items and the attention item."""

    type: Literal["answers"]
    ratings: list[Rating] = Field(min_length=len(ITEMS), max_length=len(ITEMS))
    attention: Rating


MESSAGE = TypeAdapter(
    Annotated[Next | Key | Persona | Answers, Field(discriminator="type")]
)


class Phase(NamedTuple):
    """A step of the visit: kind, the task (0..3, None outside a task), the round
    index within the task and whether the round is a practice one."""

    kind: str
    task: int | None = None
    round: int = 0
    practice: bool = False


# phase kind -> the message type it accepts
EXPECTS = {
    "consent": "next",
    "intro": "key",  # the practice with the still teammate, until one delivery
    "instructions": "next",
    "task": "next",  # a task's page: its teammate's colour
    "persona": "persona",  # task 0: written
    "replay": "next",  # tasks 1-3: task 0's persona shown
    "round": "key",
    "questionnaire": "answers",
    "done": None,
}


def phases(rounds_per_task: int) -> list[Phase]:
    """The visit of C.8: consent, the introduction's practice, the instructions, then
    per task its page, a practice round, and per scored round a persona (written in
    task 0, replayed after) and the round, then the questionnaire."""
    out = [Phase("consent"), Phase("intro"), Phase("instructions")]
    for task in range(len(METHODS)):
        out += [Phase("task", task), Phase("round", task, 0, practice=True)]
        for r in range(rounds_per_task):
            out += [Phase("persona" if task == 0 else "replay", task, r)]
            out += [Phase("round", task, r)]
        out.append(Phase("questionnaire", task))
    return out + [Phase("done")]
