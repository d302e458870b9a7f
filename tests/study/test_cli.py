"""python -m jaxtrust.study: its files, and bad input as one message and exit code 2
that leaves earlier results as they were."""

import csv
import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

import jaxtrust
from jaxtrust.study import report
from jaxtrust.study.__main__ import main
from jaxtrust.study.design import assign
from jaxtrust.study.schema import SCHEMA_VERSION, TABLES, StudyDB

ROOT = Path(jaxtrust.__file__).resolve().parents[1]


def _size(path):
    with Image.open(path) as im:
        return im.size


def _fails(capsys, *argv) -> str:
    assert main(list(argv)) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert "Traceback" not in err
    return err


def test_analyze_writes_json_markdown_and_figures(study, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["analyze", "--db", str(study.path), "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["ratings.png", "study.json", "study.md", "team_reward.png"]
    results = json.loads((out / "study.json").read_text())
    assert results["participants"]["included"] == len(study.included)
    md = (out / "study.md").read_text()
    assert "## Table 4" in md and "| TrustPOMDP | POMDP |" in md
    # a 300 x 400 px panel per layout and one pooled; one per questionnaire item
    layouts = len(results["team_reward"]["layouts"])
    assert _size(out / "team_reward.png") == (300 * (layouts + 1), 400)
    assert _size(out / "ratings.png") == (300 * 7, 400)


def _csv(path) -> list[list[str]]:
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_export_writes_one_csv_per_table(study, tmp_path):
    out = tmp_path / "csv"
    assert main(["export", "--db", str(study.path), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{t}.csv" for t in TABLES)
    with StudyDB.open(study.path, readonly=True) as db:
        for table in TABLES:
            rows = _csv(out / f"{table}.csv")
            assert rows[0] == db.rows(table)[0]
            assert len(rows) - 1 == db.count(table)
        # the introductions and their steps, each value as the database holds it
        for table in ("introductions", "intro_steps"):
            want = [["" if v is None else str(v) for v in r] for r in db.rows(table)[1]]
            assert want and _csv(out / f"{table}.csv")[1:] == want
    intros = _csv(out / "introductions.csv")
    assert intros[0] == ["id", "participant_id", "steps_taken", "delivered"] + [
        "complete",
        "started_at",
        "finished_at",
    ]
    # participant 1's cut after a step, the others' delivered at their second
    assert [r[2:5] for r in intros[1:3]] == [["2", "1", "1"], ["1", "0", "0"]]


def test_a_version_1_database_is_migrated_by_the_migrate_command(tmp_path, capsys):
    path, out = tmp_path / "v1.db", tmp_path / "csv"
    with StudyDB.create(path) as db:
        db.add_participant(assign(0), "d")
    raw = sqlite3.connect(path)
    raw.executescript(
        "DROP TABLE intro_steps; DROP TABLE introductions; PRAGMA user_version = 1;"
    )
    raw.close()
    err = _fails(capsys, "export", "--db", str(path), "--out", str(out))
    assert "schema version 1" in err and f"migrate --db {path}" in err
    assert not out.exists()
    assert main(["migrate", "--db", str(path)]) == 0
    assert capsys.readouterr().out == f"{path}: migrated from 1 to schema version 2\n"
    assert main(["migrate", "--db", str(path)]) == 0
    assert capsys.readouterr().out == f"{path}: already schema version 2\n"
    assert main(["export", "--db", str(path), "--out", str(out)]) == 0
    assert len(_csv(out / "participants.csv")) == 2
    assert _csv(out / "introductions.csv")[1:] == []  # none recorded before v2
    assert "no study database" in _fails(
        capsys, "migrate", "--db", str(tmp_path / "none.db")
    )


def test_missing_foreign_and_wrong_version_files_exit_2(tmp_path, capsys):
    out = tmp_path / "out"
    assert "no study database" in _fails(
        capsys, "analyze", "--db", str(tmp_path / "none.db"), "--out", str(out)
    )
    text = tmp_path / "notes.txt"
    text.write_text("not a database\n" * 100)
    assert "not a study database" in _fails(
        capsys, "export", "--db", str(text), "--out", str(out)
    )
    foreign = tmp_path / "foreign.db"
    raw = sqlite3.connect(foreign)
    raw.execute("CREATE TABLE t (x)")
    raw.commit()
    raw.close()
    assert "not a study database" in _fails(
        capsys, "analyze", "--db", str(foreign), "--out", str(out)
    )
    StudyDB.create(tmp_path / "v.db").close()
    raw = sqlite3.connect(tmp_path / "v.db")
    raw.execute("PRAGMA user_version = 99")
    raw.close()
    err = _fails(capsys, "analyze", "--db", str(tmp_path / "v.db"), "--out", str(out))
    assert "schema version 99" in err and f"reads version {SCHEMA_VERSION}" in err
    assert not out.exists()


@pytest.mark.parametrize("command", ["analyze", "export"])
def test_an_empty_study_exits_2_and_keeps_earlier_results(
    study, tmp_path, capsys, command
):
    out = tmp_path / "out"
    assert main([command, "--db", str(study.path), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    StudyDB.create(tmp_path / "empty.db").close()
    assert "no participants" in _fails(
        capsys, command, "--db", str(tmp_path / "empty.db"), "--out", str(out)
    )
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_study_without_included_participants_exits_2(tmp_path, capsys):
    with StudyDB.create(tmp_path / "s.db", rounds_per_task=1) as db:
        quitter = db.add_participant(assign(0), "d")
        db.cut_round(db.start_round(quitter, 0, 0))
        db.finish_participant(quitter)
        careless = db.add_participant(assign(1), "d")
        for task in range(4):
            db.finish_round(db.start_round(careless, task, 0), 100.0)
            db.add_answers(careless, task, [5] * 7, 7)  # "Neutral" is 4
        db.finish_participant(careless)
    err = _fails(capsys, "analyze", "--db", str(db.path), "--out", str(tmp_path))
    assert "0 of 2 participants" in err and "1 incomplete" in err
    assert "1 failed the attention check" in err


def test_a_failure_while_writing_keeps_earlier_results(
    study, tmp_path, capsys, monkeypatch
):
    out = tmp_path / "out"
    assert main(["analyze", "--db", str(study.path), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken(results, folder):
        (folder / "team_reward.png").write_bytes(b"half a figure")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(report, "_figures", broken)
    assert "No space left" in _fails(
        capsys, "analyze", "--db", str(study.path), "--out", str(out)
    )
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_the_module_exits_2_without_a_traceback(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "jaxtrust.study", "analyze", "--db", "missing.db"]
        + ["--out", str(tmp_path / "out")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    assert run.stderr.startswith("error: no study database")
    assert "Traceback" not in run.stderr and run.stderr.count("\n") == 1
