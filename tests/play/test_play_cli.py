"""python -m jaxtrust.play: bad input is one message on stderr and exit code 2,
before anything is compiled."""

import json
import shutil
import sqlite3

import pytest

from jaxtrust.play.__main__ import main


def run(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err
    return code, err


def test_a_missing_run(tmp_path, capsys):
    db = tmp_path / "d"
    code, err = run(capsys, "--run", str(tmp_path / "nope"), "--db", str(db))
    assert code == 2 and err.startswith("error: ") and "holds no run" in err
    assert not db.exists()  # no database made for a bad run


def test_a_missing_method(play_run, tmp_path, capsys):
    # the play tests' run trained trustpomdp only
    db = tmp_path / "study.sqlite"
    code, err = run(capsys, "--run", str(play_run), "--db", str(db))
    assert code == 2 and "no trained pomdp, fcp, mep" in err
    assert err.count("\n") == 1 and not db.exists()


def test_an_unknown_pretrained_run(tmp_path, capsys):
    code, err = run(capsys, "--run", "pretrained:nope", "--db", str(tmp_path / "d"))
    assert code == 2 and "no pretrained run 'nope'" in err


def test_an_unknown_layout(play_run, tmp_path, capsys):
    fake = tmp_path / "run"
    shutil.copytree(play_run / "models", fake / "models")
    for m in ("pomdp", "fcp", "mep"):  # every method present, so the layout is next
        shutil.copytree(play_run / "models" / "trustpomdp", fake / "models" / m)
    cfg = json.loads((play_run / "config.json").read_text())
    cfg["layout"] = str(tmp_path / "no_such_kitchen.txt")
    (fake / "config.json").write_text(json.dumps(cfg))
    code, err = run(capsys, "--run", str(fake), "--db", str(tmp_path / "d"))
    assert code == 2 and "no_such_kitchen" in err and err.count("\n") == 1


@pytest.mark.parametrize("kind", ["text", "sqlite"])
def test_a_database_that_is_not_a_study(play_run, tmp_path, capsys, kind):
    db = tmp_path / "other.sqlite"
    if kind == "text":
        db.write_text("not a database at all" * 100)
    else:
        with sqlite3.connect(db) as conn:
            conn.execute("CREATE TABLE t (x)")
    before = db.read_bytes()
    code, err = run(capsys, "--run", str(play_run), "--db", str(db))
    assert code == 2 and "not a study database" in err
    assert db.read_bytes() == before


def test_a_study_of_other_rounds(tmp_path, capsys):
    from jaxtrust.study.schema import StudyDB

    db = tmp_path / "study.sqlite"
    StudyDB.create(db, rounds_per_task=4).close()
    code, err = run(capsys, "--run", str(tmp_path), "--db", str(db))
    assert code == 2 and "4 rounds per task, not 2" in err


def test_another_host_needs_allow_remote(tmp_path, capsys):
    code, err = run(capsys, "--run", str(tmp_path), "--host", "0.0.0.0")
    assert code == 2 and "--allow-remote" in err


def test_without_the_play_extra_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "uvicorn" else real(name, *a),
    )
    db = tmp_path / "study.sqlite"
    assert main(["--run", str(tmp_path / "nothing"), "--db", str(db)]) == 2
    err = capsys.readouterr().err
    assert "needs uvicorn" in err and ".[play]" in err and not db.exists()
