"""``python -m valex.envserver …``: ``valex serve-env`` alone, in an interpreter that lacks the
rest of the CLI's dependencies (a Stable-Baselines3 environment, say)."""

import argparse
import sys

from . import serve


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m valex.envserver")
    serve.add_parser(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(["serve-env", *sys.argv[1:]])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
