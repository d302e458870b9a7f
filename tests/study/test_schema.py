"""The study database: identity and version checks, pragmas, constraints, the writer."""

import sqlite3

import pytest

from jaxtrust.kitchen.constants import Event
from jaxtrust.study.design import assign
from jaxtrust.study.schema import (
    APPLICATION_ID,
    SCHEMA_VERSION,
    Step,
    StudyDB,
    StudyError,
)


@pytest.fixture
def db(tmp_path):
    with StudyDB.create(tmp_path / "s.db") as db:
        yield db


def _raw(path):
    return sqlite3.connect(path)


def test_a_new_database_is_marked_versioned_and_in_wal_mode(db):
    raw = _raw(db.path)
    assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert raw.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    # synchronous is per connection: FULL is 2
    assert db.conn.execute("PRAGMA synchronous").fetchone()[0] == 2
    assert db.conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    assert db.settings()["rounds_per_task"] == 2


def test_create_refuses_an_existing_file(db):
    with pytest.raises(StudyError, match="already exists"):
        StudyDB.create(db.path)


def test_a_missing_file_is_refused(tmp_path):
    with pytest.raises(StudyError, match="no study database"):
        StudyDB.open(tmp_path / "none.db")


def test_a_foreign_sqlite_file_is_refused(tmp_path):
    path = tmp_path / "other.db"
    raw = _raw(path)
    raw.execute("CREATE TABLE participants (id INTEGER)")
    raw.commit()
    raw.close()
    with pytest.raises(StudyError, match="is not a study database"):
        StudyDB.open(path, readonly=True)


def test_a_file_that_is_not_sqlite_is_refused(tmp_path):
    path = tmp_path / "notes.db"
    path.write_text("participant,reward\n" * 200)
    with pytest.raises(StudyError, match="is not a study database"):
        StudyDB.open(path)


def test_another_schema_version_is_refused(db):
    raw = _raw(db.path)
    raw.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    raw.commit()
    raw.close()
    with pytest.raises(StudyError, match=f"schema version {SCHEMA_VERSION + 1}"):
        StudyDB.open(db.path)


def test_a_participant_gets_a_random_code_and_its_assignment(db):
    a = assign(5)
    code = db.add_participant(a, "d1", recruitment_id="R5")
    other = db.add_participant(assign(6), "d1")
    assert code != other and len(code) == 16 and "R5" not in code
    cols, rows = db.rows("participants")
    row = dict(zip(cols, next(iter(rows)), strict=True))
    assert row["method_order"].split(",") == list(a.methods)
    assert (row["slot"], row["square_row"], row["layout"]) == (5, a.row, a.layout)
    assert row["finished_at"] is None
    db.finish_participant(code)
    with pytest.raises(StudyError, match="no such participant"):
        db.finish_participant("nobody")


def test_a_round_takes_its_method_from_the_task_and_closes_once(db):
    a = assign(1)  # row 1: pomdp, fcp, trustpomdp, mep
    code = db.add_participant(a, "d")
    rid = db.start_round(code, 2, 0)
    method = db.conn.execute("SELECT method FROM rounds WHERE id = ?", (rid,))
    assert method.fetchone()[0] == "trustpomdp" == a.methods[2]
    db.add_step(rid, Step(0, 1, 11, 0, 1 << 3, -1.0, 8.0, (0.5, 0.7, 0.2)))
    db.finish_round(rid, 199.0)
    with pytest.raises(StudyError, match="closed"):
        db.add_step(rid, Step(1, 0, 0, 0, 0, -1.0, 8.0, (0.5, 0.5, 0.5)))
    with pytest.raises(StudyError, match="closed"):
        db.cut_round(rid)
    with pytest.raises(StudyError, match="record refused"):
        db.start_round(code, 2, 0)  # the same round again
    with pytest.raises(StudyError, match="task index"):
        db.start_round(code, 4, 0)


def test_cut_rounds_are_marked_incomplete(db):
    code = db.add_participant(assign(0), "d")
    cut, open_, done = (db.start_round(code, 0, r) for r in range(3))
    db.finish_round(done, 10.0)
    db.cut_round(cut)
    assert db.cut_open_rounds() == 1  # only `open_` was still open
    state = dict(db.conn.execute("SELECT id, complete FROM rounds"))
    assert state == {cut: 0, open_: 0, done: 1}


def test_the_belief_is_logged_for_trustpomdp_rounds_only(db):
    code = db.add_participant(assign(0), "d")  # row 0: trustpomdp, pomdp, ...
    trust, pomdp = db.start_round(code, 0, 0), db.start_round(code, 1, 0)
    with pytest.raises(StudyError, match="belief"):
        db.add_step(trust, Step(0, 0, 0, 0, 0, -1.0, 5.0))
    with pytest.raises(StudyError, match="belief"):
        db.add_step(pomdp, Step(0, 0, 0, 0, 0, -1.0, 5.0, (0.1, 0.2, 0.3)))
    db.add_step(pomdp, Step(0, 0, 0, 0, 0, -1.0, 5.0))
    with pytest.raises(StudyError, match="record refused"):
        db.add_step(trust, Step(0, 0, 0, 0, 0, -1.0, 5.0, (1.5, 0.2, 0.3)))
    with pytest.raises(StudyError, match="action"):
        db.add_step(pomdp, Step(1, 99, 0, 0, 0, -1.0, 5.0))
    with pytest.raises(StudyError, match="events"):
        db.add_step(pomdp, Step(1, 0, 0, -1, 0, -1.0, 5.0))
    assert db.count("steps") == 1


def test_personas_hold_at_most_500_characters(db):
    code = db.add_participant(assign(0), "d")
    rid = db.start_round(code, 0, 0)
    with pytest.raises(StudyError, match="500"):
        db.add_persona(rid, "x" * 501)
    db.add_persona(rid, "é" * 500)  # characters, not bytes
    with pytest.raises(StudyError, match="record refused"):
        db.add_persona(rid, "a second persona for the same round")


def test_answers_check_the_ratings_and_the_attention_item(db):
    code = db.add_participant(assign(3), "d")
    assert db.add_answers(code, 0, [1, 2, 3, 4, 5, 6, 7], 4) is True
    assert db.add_answers(code, 1, [4] * 7, 5) is False
    with pytest.raises(StudyError, match="record refused"):
        db.add_answers(code, 2, [4, 4, 4, 8, 4, 4, 4], 4)
    with pytest.raises(StudyError, match="7 items"):
        db.add_answers(code, 2, [4] * 6, 4)
    with pytest.raises(StudyError, match="record refused"):
        db.add_answers(code, 0, [4] * 7, 4)  # the task's questionnaire again
    rows = db.conn.execute("SELECT method, attention_passed FROM answers").fetchall()
    assert rows == [(assign(3).methods[0], 1), (assign(3).methods[1], 0)]


def test_a_read_only_open_cannot_write(db):
    db.add_participant(assign(0), "d")
    with StudyDB.open(db.path, readonly=True) as reader:
        assert reader.count("participants") == 1
        with pytest.raises(sqlite3.OperationalError, match="readonly"):
            reader.add_participant(assign(1), "d")


DELIVERED = 1 << int(Event.DELIVER_OK)


def test_an_introduction_counts_its_steps_and_reads_the_delivery(db):
    code = db.add_participant(assign(0), "d")
    other = db.add_participant(assign(1), "d")
    intro = db.start_introduction(code)
    db.add_intro_step(intro, Step(0, 0, 12, 0, 0, -1.0, 4.0))
    db.add_intro_step(intro, Step(1, 0, 5, 0, DELIVERED, 199.0, 4.0))
    with pytest.raises(StudyError, match="no belief"):
        db.add_intro_step(intro, Step(2, 0, 0, 0, 0, -1.0, 4.0, (0.5, 0.5, 0.5)))
    with pytest.raises(StudyError, match="action"):
        db.add_intro_step(intro, Step(2, 99, 0, 0, 0, -1.0, 4.0))
    with pytest.raises(StudyError, match="record refused"):
        db.add_intro_step(intro, Step(1, 0, 0, 0, 0, -1.0, 4.0))  # t again
    db.finish_introduction(intro)
    with pytest.raises(StudyError, match="closed"):
        db.add_intro_step(intro, Step(2, 0, 0, 0, 0, -1.0, 4.0))
    with pytest.raises(StudyError, match="record refused"):
        db.start_introduction(code)  # one introduction per participant
    # an introduction that ends at its step limit: complete, no delivery
    limited = db.start_introduction(other)
    db.add_intro_step(limited, Step(0, 0, 0, 0, 1 << int(Event.CHOP), -1.0, 4.0))
    db.finish_introduction(limited)
    cols, rows = db.rows("introductions")
    got = [dict(zip(cols, r, strict=True)) for r in rows]
    assert [(r["steps_taken"], r["delivered"], r["complete"]) for r in got] == [
        (2, 1, 1),
        (1, 0, 1),
    ]
    assert all(r["finished_at"] >= r["started_at"] for r in got)
    assert db.count("intro_steps") == 3 and db.count("rounds") == 0
    assert db.count("steps") == 0  # a round's steps are apart


def test_open_introductions_are_cut_with_the_steps_they_have(db):
    a, b, c = (db.add_participant(assign(k), "d") for k in range(3))
    left, open_, done = (db.start_introduction(x) for x in (a, b, c))
    for t in range(3):
        db.add_intro_step(open_, Step(t, 0, 0, 0, 0, -1.0, 4.0))
    db.cut_introduction(left)
    db.finish_introduction(done)
    assert db.cut_open_introductions() == 1 and db.cut_open_introductions() == 0
    state = {
        i: (n, d, c, f is not None)
        for i, n, d, c, f in db.conn.execute(
            "SELECT id, steps_taken, delivered, complete, finished_at "
            "FROM introductions"
        )
    }
    assert state == {
        left: (0, 0, 0, True),
        open_: (3, 0, 0, True),
        done: (0, 0, 1, True),
    }
    with pytest.raises(StudyError, match="closed"):
        db.cut_introduction(open_)


def make_v1(path) -> list:
    """A version-1 database (version 2 less its introduction tables) with a
    participant and a closed round; returns its rows, table by table."""
    with StudyDB.create(path) as db:
        code = db.add_participant(assign(0), "d")
        rid = db.start_round(code, 0, 0)
        db.add_step(rid, Step(0, 1, 11, 0, 0, -1.0, 8.0, (0.5, 0.6, 0.4)))
        db.finish_round(rid, -1.0)
    raw = _raw(path)
    raw.executescript(
        "DROP TABLE intro_steps; DROP TABLE introductions; PRAGMA user_version = 1;"
    )
    raw.close()
    return _dump(path)


def _dump(path) -> dict:
    """{table: its rows} of every table, and "schema": the file's CREATE statements."""
    raw = _raw(path)
    schema = raw.execute("SELECT name, type, sql FROM sqlite_master ORDER BY name")
    schema = schema.fetchall()
    tables = [n for n, kind, _ in schema if kind == "table"]
    out = {n: raw.execute(f"SELECT * FROM {n}").fetchall() for n in tables}
    raw.close()
    return {**out, "schema": schema}


def test_a_version_1_database_is_migrated_by_a_read_write_open(tmp_path):
    path = tmp_path / "v1.db"
    before = make_v1(path)
    assert "introductions" not in before
    # a reader does not write: it refuses the file and says how to migrate it
    with pytest.raises(StudyError, match="schema version 1; .* migrate --db"):
        StudyDB.open(path, readonly=True)
    with StudyDB.open(path) as db:
        assert db.migrated_from == 1
        # the new tables, empty; an introduction can be recorded
        assert db.count("introductions") == 0 and db.count("intro_steps") == 0
        code = db.rows("participants")[1].fetchone()[1]
        db.finish_introduction(db.start_introduction(code))
    after = _dump(path)
    # the old tables as they were, the new ones added
    old = set(before) - {"schema"}
    assert {k: after[k] for k in old} == {k: before[k] for k in old}
    assert set(after) - set(before) == {"introductions", "intro_steps"}
    assert set(before["schema"]) < set(after["schema"])
    assert _raw(path).execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    with StudyDB.open(path) as db:
        assert db.migrated_from is None  # nothing left to migrate
    with StudyDB.open(path, readonly=True) as db:
        assert db.count("introductions") == 1


def test_a_failed_migration_leaves_the_file_at_version_1(tmp_path):
    path = tmp_path / "v1.db"
    make_v1(path)
    # a table in the way of the migration's second: the first, made, is rolled back
    raw = _raw(path)
    raw.execute("CREATE TABLE intro_steps (x)")
    raw.commit()
    raw.close()
    before = _dump(path)
    with pytest.raises(StudyError, match="migrating schema version 1 to 2 failed"):
        StudyDB.open(path)
    assert _dump(path) == before
    assert _raw(path).execute("PRAGMA user_version").fetchone()[0] == 1
