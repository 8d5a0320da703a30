"""``valex``: the actor-side command line (probe, and later record-expert, eval, report)."""

from __future__ import annotations

import argparse
import sys

from .transport import DEFAULT_CONNECT


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="valex", description="valex actor-side tools")
    sub = ap.add_subparsers(dest="command", required=True)
    pr = sub.add_parser("probe", help="transport self-check against `valex-learner probe`")
    pr.add_argument("--connect", action="append", help=f"learner or router endpoint (default {DEFAULT_CONNECT})")
    pr.add_argument("--run", default="probe", help="run name (key namespace valex/<run>/...)")
    pr.add_argument("--actor", default="probe-actor", help="actor id")
    pr.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the learner")
    args = ap.parse_args(argv)
    try:
        if args.command == "probe":
            from . import probe
            probe.run(args.connect or [DEFAULT_CONNECT], args.run, args.actor, args.timeout)
    except (TimeoutError, ConnectionError, AssertionError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
