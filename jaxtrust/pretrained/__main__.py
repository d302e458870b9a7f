"""``python -m jaxtrust.pretrained list``: the shipped pretrained runs and their
provenance."""

import sys

from jaxtrust.pretrained import describe


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args != ["list"]:
        print("usage: python -m jaxtrust.pretrained list", file=sys.stderr)
        return 2
    print(describe())
    return 0


if __name__ == "__main__":
    sys.exit(main())
