"""The `cellbot` command. Each feature module registers its own subcommands.

A subcommand module exposes `register(subparsers)`, adding parsers whose
`func(args) -> int` runs the command. Errors users can fix (cellbot.errors, and
the protocol's `ProtocolError`) are printed as one line and exit with code 2 (3
when a guard stopped the field); a bad option is one line too. Anything else is
a bug: one line asking for a report, exit code 1. `CELLBOT_DEBUG=1` adds the
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from .errors import CellbotError
from .protocol.codec import ProtocolError

# Modules with subcommands, in the order `cellbot --help` lists them.
COMMAND_MODULES = [
    "cellbot.protocol.cli",
    "cellbot.nodes.cli",
    "cellbot.run_cli",
    "cellbot.sim.cli",
    "cellbot.learning.cli",
    "cellbot.workflow.cli",
    "cellbot.workflow.campaign_cli",
    "cellbot.rigcheck",
    "cellbot.bench_cli",
]


class OneLineParser(argparse.ArgumentParser):
    """argparse, with a bad option reported in one line (and exit code 2) instead of the usage text."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}; see `{self.prog} --help`\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="cellbot", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = os.environ.get("CELLBOT_DEBUG", "") not in ("", "0")
    try:
        return int(args.func(args) or 0)
    except (CellbotError, ProtocolError) as exc:
        _say(args, f"{getattr(exc, 'label', 'error')}: {exc}", debug)
        return getattr(exc, "exit_code", 2)
    except KeyboardInterrupt as exc:  # a JobInterrupted says what became of the live job
        _say(args, "interrupted" + (f": {exc}" if str(exc) else ""), debug)
        return 130
    except Exception as exc:
        _say(
            args,
            f"internal error: {type(exc).__name__}: {exc}; this is a bug: please report it with the "
            "traceback that CELLBOT_DEBUG=1 shows",
            debug,
        )
        return 1


def _say(args, line: str, debug: bool) -> None:
    if debug:
        traceback.print_exc()
    print(f"cellbot {args.command}: {line}", file=sys.stderr)


if __name__ == "__main__":  # `python -m cellbot.cli`, as the supervisor starts nodes
    sys.exit(main())
