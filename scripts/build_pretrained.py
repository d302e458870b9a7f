"""Rebuild an entry of jaxtrust/pretrained/ from a run directory:

    python scripts/build_pretrained.py RUN --name divided_room \\
        --record docs/results/dr4_grouped [--trained-commit SHA --trained-on CPU]

RUN is a finished run (train.py's models/); --record the kept evaluation of it whose
results.json the entry ships (default RUN's own). --trained-commit and --trained-on
state the code version and machine of a run made before config.json recorded them.
Prints the entry's manifest: its models and their sizes.
"""

import argparse
import json
import sys
from pathlib import Path

from jaxtrust.pipeline.cli import fail
from jaxtrust.pretrained import export


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("run")
    p.add_argument("--name", required=True, help="the entry, e.g. divided_room")
    p.add_argument("--record", default=None, help="kept evaluation of the run")
    p.add_argument("--trained-commit", default=None)
    p.add_argument("--trained-on", default=None, help="the CPU or accelerator")
    args = p.parse_args(argv)
    run = Path(args.run)
    if not (run / "config.json").is_file() or not (run / "models").is_dir():
        return fail(f"{run} is not a finished run (no config.json or models/)")
    record = Path(args.record) if args.record else run
    if not (record / "results.json").is_file():
        return fail(f"{record} holds no results.json (evaluate the run first)")
    stated = {}
    if args.trained_commit:
        stated.update(git_commit=args.trained_commit, git_dirty=False)
    if args.trained_on:
        stated["device"] = args.trained_on
    man = export(run, args.name, record, stated or None)
    print(json.dumps(man, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
