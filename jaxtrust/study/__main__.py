"""python -m jaxtrust.study export|analyze --db DB --out DIR | migrate --db DB.

export: one CSV per table; analyze: study.json, study.md and the figures; migrate: a
database of an earlier schema version brought to this code's in place (export and
analyze only read, and refuse one). A database that is missing, not a study database,
of another schema version or empty, or an output folder that cannot be written, is
one message on stderr and exit code 2; the files already in DIR stay as they were.
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
from pathlib import Path

from jaxtrust.study import report
from jaxtrust.study.analyze import analyze
from jaxtrust.study.schema import SCHEMA_VERSION, StudyDB, StudyError

COMMANDS = {
    "export": "one CSV per table of the database",
    "analyze": "Tables 4-6 (study.json, study.md) and the figures",
    "migrate": "an earlier schema version's database brought to this one, in place",
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m jaxtrust.study", description=__doc__.splitlines()[0]
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, text in COMMANDS.items():
        p = sub.add_parser(name, help=text, description=text)
        p.add_argument("--db", type=Path, required=True, help="the study database")
        if name != "migrate":
            p.add_argument("--out", type=Path, required=True, help="the output folder")
    args = parser.parse_args(argv)
    try:
        if args.command == "migrate":
            with StudyDB.open(args.db) as db:
                had = db.migrated_from
            done = "already" if had is None else f"migrated from {had} to"
            print(f"{args.db}: {done} schema version {SCHEMA_VERSION}")
            return 0
        with StudyDB.open(args.db, readonly=True) as db:
            if args.command == "export":
                written = report.export(db, args.out)
            else:
                written = report.write_analysis(analyze(db), args.out)
    except StudyError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except sqlite3.Error as e:
        print(f"error: reading {args.db} failed: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: cannot write to {args.out}: {e}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
