"""The study's records: a versioned SQLite schema (standard library sqlite3) and its
one writer, ``StudyDB``; every table and column is described in docs/STUDY.md.

A study database is an SQLite file in WAL mode (a reader, such as the analysis, can
read while the server writes) whose ``PRAGMA application_id`` is ``APPLICATION_ID``
and whose ``PRAGMA user_version`` is ``SCHEMA_VERSION``. A file of an earlier version
is migrated in place by a read-write open (``MIGRATIONS``, one transaction a version)
and refused by a read-only one; any other file is refused with one ``StudyError``.
Each write is one transaction with synchronous=FULL, so a crash of the server loses
at most the write under way. Participants are known by an opaque random code, never
by a name.
"""

from __future__ import annotations

import datetime
import secrets
import sqlite3
from pathlib import Path
from typing import NamedTuple

from jaxtrust.kitchen.constants import NUM_ACTIONS, NUM_EVENTS, Event
from jaxtrust.study.design import METHODS, Assignment

APPLICATION_ID = 0x4A545354  # "JTST": marks the file as a jaxtrust study database
SCHEMA_VERSION = 2
PERSONA_MAX_CHARS = 500
ATTENTION_ANSWER = 4  # the attention item asks for "Neutral", the middle of 1..7
# the questionnaire's seven items (Figure 18, in its order; Table 6's names): q1..q7
ITEMS = (
    ("understand_agent", "I Understand Agent"),
    ("agent_understands", "Agent Understands Me"),
    ("adaptability", "Agent's Adaptability"),
    ("willingness", "Cooperation Willingness"),
    ("satisfaction", "Satisfaction"),
    ("agent_trusts", "Agent Trusts Me"),
    ("trust_agent", "I Trust Agent"),
)
# the statements of q1..q7 and the attention item as Figure 18 prints them
STATEMENTS = (
    "I can easily understand the behavior of the AI teammate.",
    "The AI teammate can understand me.",
    "The AI teammate adapts well to my behavioral strategy.",
    "I am willing to collaborate with this AI teammate in the future.",
    "I am satisfied with my collaboration experience with the AI teammate.",
    "The AI teammate can determine whether to trust me and how to do so by observing "
    "my actions.",
    "I trust the AI teammate.",
)
ATTENTION_STATEMENT = (
    "To make sure you are paying attention, please select Neutral as your answer for "
    "this question."
)
SCALE = (
    "Strongly disagree",
    "Disagree",
    "Somewhat disagree",
    "Neutral",
    "Somewhat agree",
    "Agree",
    "Strongly agree",
)
TABLES = (
    "study",
    "participants",
    "introductions",
    "intro_steps",
    "rounds",
    "personas",
    "steps",
    "answers",
)
# the order each table's rows are read in (rows, the CSV export)
_KEYS = {"steps": "round_id, t", "intro_steps": "introduction_id, t"}

_METHODS_SQL = ", ".join(f"'{m}'" for m in METHODS)
_Q_COLUMNS = [f"q{j}" for j in range(1, len(ITEMS) + 1)]
_Q_SQL = ",\n".join(
    f"  {q} INTEGER NOT NULL CHECK ({q} BETWEEN 1 AND 7)" for q in _Q_COLUMNS
)
# the columns of a step, a round's (steps) and an introduction's (intro_steps)
_STEP_SQL = """  t INTEGER NOT NULL CHECK (t >= 0),
  action_agent INTEGER NOT NULL,
  action_human INTEGER NOT NULL,
  events_agent INTEGER NOT NULL,
  events_human INTEGER NOT NULL,
  reward REAL NOT NULL,
  latency_ms REAL NOT NULL CHECK (latency_ms >= 0),"""
# version 2: the introduction (the practice with the still teammate before the
# instructions) and its steps, apart from the rounds (which the analysis reads)
_INTRO_SQL = f"""
CREATE TABLE introductions (
  id INTEGER PRIMARY KEY,
  participant_id INTEGER NOT NULL UNIQUE REFERENCES participants(id),
  steps_taken INTEGER CHECK (steps_taken >= 0),
  delivered INTEGER CHECK (delivered IN (0, 1)),
  complete INTEGER CHECK (complete IN (0, 1)),
  started_at TEXT NOT NULL,
  finished_at TEXT
);
CREATE TABLE intro_steps (
  introduction_id INTEGER NOT NULL REFERENCES introductions(id),
{_STEP_SQL}
  PRIMARY KEY (introduction_id, t)
) WITHOUT ROWID;
"""
# version -> the statements that bring a database of that version to the next; each
# runs in one transaction with the new user_version
MIGRATIONS = {1: _INTRO_SQL}
# an introduction's outcome, from its steps when it closes: how many, and whether the
# human delivered (DELIVER_OK in a step's events_human)
_INTRO_OUTCOME = (
    "steps_taken = (SELECT COUNT(*) FROM intro_steps s WHERE "
    "s.introduction_id = introductions.id), delivered = EXISTS (SELECT 1 FROM "
    "intro_steps s WHERE s.introduction_id = introductions.id AND "
    f"s.events_human & {1 << int(Event.DELIVER_OK)})"
)
SCHEMA = (
    f"""
CREATE TABLE study (
  id INTEGER PRIMARY KEY CHECK (id = 1),
  created_at TEXT NOT NULL,
  rounds_per_task INTEGER NOT NULL CHECK (rounds_per_task >= 1),
  steps_per_round INTEGER NOT NULL CHECK (steps_per_round >= 1)
);
CREATE TABLE participants (
  id INTEGER PRIMARY KEY,
  code TEXT NOT NULL UNIQUE,
  recruitment_id TEXT,
  slot INTEGER NOT NULL CHECK (slot >= 0),
  square_row INTEGER NOT NULL,
  method_order TEXT NOT NULL,
  layout TEXT NOT NULL,
  run_digest TEXT NOT NULL,
  created_at TEXT NOT NULL,
  finished_at TEXT
);
CREATE TABLE rounds (
  id INTEGER PRIMARY KEY,
  participant_id INTEGER NOT NULL REFERENCES participants(id),
  task_index INTEGER NOT NULL CHECK (task_index BETWEEN 0 AND {len(METHODS) - 1}),
  method TEXT NOT NULL CHECK (method IN ({_METHODS_SQL})),
  layout TEXT NOT NULL,
  round_index INTEGER NOT NULL CHECK (round_index >= 0),
  practice INTEGER NOT NULL CHECK (practice IN (0, 1)),
  team_reward REAL,
  complete INTEGER CHECK (complete IN (0, 1)),
  started_at TEXT NOT NULL,
  finished_at TEXT,
  UNIQUE (participant_id, task_index, practice, round_index)
);
CREATE TABLE personas (
  id INTEGER PRIMARY KEY,
  round_id INTEGER NOT NULL UNIQUE REFERENCES rounds(id),
  text TEXT NOT NULL CHECK (length(text) <= {PERSONA_MAX_CHARS}),
  replayed INTEGER NOT NULL CHECK (replayed IN (0, 1)),
  created_at TEXT NOT NULL
);
CREATE TABLE steps (
  round_id INTEGER NOT NULL REFERENCES rounds(id),
{_STEP_SQL}
  belief_a REAL CHECK (belief_a BETWEEN 0 AND 1),
  belief_b REAL CHECK (belief_b BETWEEN 0 AND 1),
  belief_i REAL CHECK (belief_i BETWEEN 0 AND 1),
  PRIMARY KEY (round_id, t)
) WITHOUT ROWID;
CREATE TABLE answers (
  id INTEGER PRIMARY KEY,
  participant_id INTEGER NOT NULL REFERENCES participants(id),
  task_index INTEGER NOT NULL CHECK (task_index BETWEEN 0 AND {len(METHODS) - 1}),
  method TEXT NOT NULL CHECK (method IN ({_METHODS_SQL})),
{_Q_SQL},
  attention INTEGER NOT NULL CHECK (attention BETWEEN 1 AND 7),
  attention_passed INTEGER NOT NULL
    CHECK (attention_passed = (attention = {ATTENTION_ANSWER})),
  answered_at TEXT NOT NULL,
  UNIQUE (participant_id, task_index)
);
"""
    + _INTRO_SQL
)


class StudyError(ValueError):
    """A study database or record that is refused (the command line exits 2)."""


class Step(NamedTuple):
    """One environment step of a round: agent 0 is the AI, agent 1 the human.

    Actions are ``kitchen.constants.Action`` indices, events the kitchen's per-agent
    bitmask (bit e set when Event(e) happened), reward the team reward of the step,
    latency_ms the server's time from the keypress to the reply, belief the
    TrustPOMDP agent's (A, B, I) after the step (None for the other methods)."""

    t: int
    action_agent: int
    action_human: int
    events_agent: int
    events_human: int
    reward: float
    latency_ms: float
    belief: tuple[float, float, float] | None = None


def now() -> str:
    """The time as ISO 8601 UTC with milliseconds, the format of every timestamp."""
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def _connect(path: Path, readonly: bool) -> sqlite3.Connection:
    uri = path.resolve().as_uri() + ("?mode=ro" if readonly else "?mode=rw")
    conn = sqlite3.connect(uri, uri=True)
    conn.execute("PRAGMA foreign_keys = ON")
    conn.execute("PRAGMA synchronous = FULL")
    conn.execute("PRAGMA busy_timeout = 5000")
    return conn


def _check_kitchen(s: Step):
    """A step's actions and event bitmasks must be the kitchen's."""
    if not all(0 <= a < NUM_ACTIONS for a in (s.action_agent, s.action_human)):
        raise StudyError(f"step {s.t}: an action outside the kitchen's")
    if not all(0 <= e < 2**NUM_EVENTS for e in (s.events_agent, s.events_human)):
        raise StudyError(f"step {s.t}: an events bitmask outside the kitchen's")


def _migrate(conn: sqlite3.Connection) -> int | None:
    """Brings an older database to SCHEMA_VERSION in place, each version's step
    (MIGRATIONS) one transaction with its new user_version, so a failure leaves the
    file at the version it had. The write lock is taken before the version is read:
    two servers opening the file at once migrate it once. Returns the version the
    file had (None: another opener had migrated it)."""
    conn.isolation_level = None  # the transactions below are explicit
    had = None
    try:
        while True:
            conn.execute("BEGIN IMMEDIATE")
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            if version == SCHEMA_VERSION:
                conn.execute("COMMIT")
                return had
            had = version if had is None else had
            try:
                for statement in MIGRATIONS[version].split(";"):
                    if statement.strip():
                        conn.execute(statement)
                conn.execute(f"PRAGMA user_version = {version + 1}")
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                raise
    finally:
        conn.isolation_level = ""  # sqlite3's default: a transaction per write


class StudyDB:
    """The study's one writer (and the analysis' reader) of one database file."""

    def __init__(self, path: Path, conn: sqlite3.Connection):
        self.path, self.conn = path, conn
        self._method = {}  # round id -> its method, for the belief check of a step
        self.migrated_from = None  # the schema version open() migrated from, if any

    @classmethod
    def create(cls, path, rounds_per_task: int = 2, steps_per_round: int = 200):
        """A new study database at path (refused if the file exists)."""
        path = Path(path)
        if path.exists():
            raise StudyError(f"{path} already exists: a new study needs a new file")
        conn = sqlite3.connect(path)
        conn.execute("PRAGMA journal_mode = WAL")
        conn.executescript(
            SCHEMA
            + f"PRAGMA application_id = {APPLICATION_ID};"
            + f"PRAGMA user_version = {SCHEMA_VERSION};"
        )
        with conn:
            conn.execute(
                "INSERT INTO study VALUES (1, ?, ?, ?)",
                (now(), rounds_per_task, steps_per_round),
            )
        conn.close()
        return cls.open(path)

    @classmethod
    def open(cls, path, readonly: bool = False):
        """An existing study database; any other file is one StudyError."""
        path = Path(path)
        if not path.is_file():
            raise StudyError(f"no study database at {path}")
        try:
            conn = _connect(path, readonly)
            app = conn.execute("PRAGMA application_id").fetchone()[0]
            version = conn.execute("PRAGMA user_version").fetchone()[0]
        except sqlite3.Error as e:
            raise StudyError(f"{path} is not a study database ({e})") from None
        if app != APPLICATION_ID:
            conn.close()
            raise StudyError(f"{path} is not a study database (another SQLite file)")
        migrated_from = None
        if version != SCHEMA_VERSION:
            if version not in MIGRATIONS or readonly:
                conn.close()
                hint = (
                    f": python -m jaxtrust.study migrate --db {path} migrates it in "
                    "place"
                    if version in MIGRATIONS
                    else ""
                )
                raise StudyError(
                    f"{path} has study schema version {version}; this code reads "
                    f"version {SCHEMA_VERSION}{hint}"
                )
            try:
                migrated_from = _migrate(conn)
            except sqlite3.Error as e:
                conn.close()
                raise StudyError(
                    f"{path}: migrating schema version {version} to "
                    f"{SCHEMA_VERSION} failed ({e}); the file is as it was"
                ) from None
        db = cls(path, conn)
        db.migrated_from = migrated_from
        return db

    def close(self):
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _write(self, sql: str, args=(), many: bool = False) -> sqlite3.Cursor:
        """One statement (over many rows of args) as one transaction; a broken
        constraint is a StudyError."""
        try:
            with self.conn:
                run = self.conn.executemany if many else self.conn.execute
                return run(sql, args)
        except sqlite3.IntegrityError as e:
            raise StudyError(f"record refused: {e}") from None

    def _one(self, sql: str, args, what: str):
        row = self.conn.execute(sql, args).fetchone()
        if row is None:
            raise StudyError(f"no such {what}: {args[0]!r}")
        return row

    def settings(self) -> dict:
        """The study row: created_at, rounds_per_task, steps_per_round."""
        cur = self.conn.execute("SELECT * FROM study")
        return dict(zip([d[0] for d in cur.description], cur.fetchone(), strict=True))

    def count(self, table: str) -> int:
        if table not in TABLES:
            raise ValueError(f"no table {table!r}")
        return self.conn.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0]

    def add_participant(
        self, a: Assignment, run_digest: str, recruitment_id: str | None = None
    ) -> str:
        """A participant with its assignment; returns its new random code."""
        code = secrets.token_hex(8)
        self._write(
            "INSERT INTO participants (code, recruitment_id, slot, square_row, "
            "method_order, layout, run_digest, created_at) VALUES (?,?,?,?,?,?,?,?)",
            (code, recruitment_id, a.slot, a.row, ",".join(a.methods), a.layout)
            + (run_digest, now()),
        )
        return code

    def finish_participant(self, code: str):
        """Marks the participant's session finished (after the last questionnaire)."""
        self._one("SELECT id FROM participants WHERE code = ?", (code,), "participant")
        self._write(
            "UPDATE participants SET finished_at = ? WHERE code = ?", (now(), code)
        )

    def _task(self, code: str, task_index: int) -> tuple[int, str, str]:
        """(participant id, method, layout) of a participant's task."""
        pid, order, layout = self._one(
            "SELECT id, method_order, layout FROM participants WHERE code = ?",
            (code,),
            "participant",
        )
        methods = order.split(",")
        if not 0 <= task_index < len(methods):
            raise StudyError(f"task index {task_index} outside 0..{len(methods) - 1}")
        return pid, methods[task_index], layout

    def start_round(
        self, code: str, task_index: int, round_index: int, practice: bool = False
    ) -> int:
        """A new round (open: complete is NULL); returns its id."""
        pid, method, layout = self._task(code, task_index)
        cur = self._write(
            "INSERT INTO rounds (participant_id, task_index, method, layout, "
            "round_index, practice, started_at) VALUES (?,?,?,?,?,?,?)",
            (pid, task_index, method, layout, round_index, int(practice), now()),
        )
        self._method[cur.lastrowid] = method
        return cur.lastrowid

    def _open_round(self, round_id: int) -> str:
        """The method of an open round; a finished or cut round is refused."""
        method, complete = self._one(
            "SELECT method, complete FROM rounds WHERE id = ?", (round_id,), "round"
        )
        if complete is not None:
            raise StudyError(f"round {round_id} is closed (complete = {complete})")
        return method

    def add_persona(self, round_id: int, text: str, replayed: bool = False):
        """The persona the participant enacts in the round (replayed: from task 1)."""
        self._open_round(round_id)
        if len(text) > PERSONA_MAX_CHARS:
            raise StudyError(f"a persona has at most {PERSONA_MAX_CHARS} characters")
        self._write(
            "INSERT INTO personas (round_id, text, replayed, created_at) "
            "VALUES (?,?,?,?)",
            (round_id, text, int(replayed), now()),
        )

    def add_steps(self, round_id: int, steps):
        """Steps of an open round, in one transaction (the server sends one a call)."""
        method = self._method.get(round_id) or self._open_round(round_id)
        rows = []
        for s in steps:
            _check_kitchen(s)
            if (s.belief is None) != (method != "trustpomdp"):
                raise StudyError(
                    f"step {s.t}: the belief is logged for trustpomdp rounds only, "
                    "and for each of their steps"
                )
            rows.append((round_id, *s[:-1], *(s.belief or (None, None, None))))
        self._write("INSERT INTO steps VALUES (?,?,?,?,?,?,?,?,?,?,?)", rows, many=True)

    def add_step(self, round_id: int, step: Step):
        self.add_steps(round_id, [step])

    def finish_round(self, round_id: int, team_reward: float):
        """Closes a played-out round with its total team reward (complete = 1)."""
        self._open_round(round_id)
        self._write(
            "UPDATE rounds SET team_reward = ?, complete = 1, finished_at = ? "
            "WHERE id = ?",
            (float(team_reward), now(), round_id),
        )
        self._method.pop(round_id, None)

    def cut_round(self, round_id: int):
        """Closes a round that was cut short (left, timed out): complete = 0."""
        self._open_round(round_id)
        self._write(
            "UPDATE rounds SET complete = 0, finished_at = ? WHERE id = ?",
            (now(), round_id),
        )
        self._method.pop(round_id, None)

    def cut_open_rounds(self) -> int:
        """Marks every open round cut (for a server starting after a crash)."""
        cur = self._write(
            "UPDATE rounds SET complete = 0, finished_at = ? WHERE complete IS NULL",
            (now(),),
        )
        self._method.clear()
        return cur.rowcount

    def start_introduction(self, code: str) -> int:
        """The participant's introduction (open: complete is NULL); returns its id."""
        pid = self._one(
            "SELECT id FROM participants WHERE code = ?", (code,), "participant"
        )[0]
        cur = self._write(
            "INSERT INTO introductions (participant_id, started_at) VALUES (?, ?)",
            (pid, now()),
        )
        return cur.lastrowid

    def _open_introduction(self, intro_id: int):
        (complete,) = self._one(
            "SELECT complete FROM introductions WHERE id = ?",
            (intro_id,),
            "introduction",
        )
        if complete is not None:
            raise StudyError(
                f"introduction {intro_id} is closed (complete = {complete})"
            )

    def add_intro_step(self, intro_id: int, s: Step):
        """One step of an open introduction (a Step without a belief: the still
        teammate has none)."""
        self._open_introduction(intro_id)
        _check_kitchen(s)
        if s.belief is not None:
            raise StudyError(f"step {s.t}: the introduction logs no belief")
        self._write(
            "INSERT INTO intro_steps VALUES (?,?,?,?,?,?,?,?)", (intro_id,) + s[:-1]
        )

    def finish_introduction(self, intro_id: int):
        """Closes an introduction that ended (at a delivery or its step limit):
        complete = 1, its steps counted and delivered read from them."""
        self._open_introduction(intro_id)
        self._write(
            f"UPDATE introductions SET {_INTRO_OUTCOME}, complete = 1, finished_at = ? "
            "WHERE id = ?",
            (now(), intro_id),
        )

    def cut_introduction(self, intro_id: int):
        """Closes an introduction cut short (left, timed out): complete = 0."""
        self._open_introduction(intro_id)
        self._write(
            f"UPDATE introductions SET {_INTRO_OUTCOME}, complete = 0, finished_at = ? "
            "WHERE id = ?",
            (now(), intro_id),
        )

    def cut_open_introductions(self) -> int:
        """Marks every open introduction cut (for a server starting after a crash)."""
        cur = self._write(
            f"UPDATE introductions SET {_INTRO_OUTCOME}, complete = 0, finished_at = ? "
            "WHERE complete IS NULL",
            (now(),),
        )
        return cur.rowcount

    def add_answers(self, code: str, task_index: int, ratings, attention: int) -> bool:
        """The questionnaire after a task: seven 1..7 ratings and the attention item;
        returns whether the attention check passed."""
        pid, method, _ = self._task(code, task_index)
        ratings = tuple(int(v) for v in ratings)
        if len(ratings) != len(ITEMS):
            raise StudyError(f"the questionnaire has {len(ITEMS)} items")
        passed = int(attention) == ATTENTION_ANSWER
        self._write(
            f"INSERT INTO answers (participant_id, task_index, method, "
            f"{', '.join(_Q_COLUMNS)}, attention, attention_passed, answered_at) "
            f"VALUES ({', '.join('?' * (len(ITEMS) + 6))})",
            (pid, task_index, method, *ratings, int(attention), int(passed), now()),
        )
        return passed

    def rows(self, table: str) -> tuple[list[str], sqlite3.Cursor]:
        """(column names, cursor over its rows in key order) of one table."""
        if table not in TABLES:
            raise ValueError(f"no table {table!r}")
        key = _KEYS.get(table, "id")
        cur = self.conn.execute(f"SELECT * FROM {table} ORDER BY {key}")
        return [d[0] for d in cur.description], cur
