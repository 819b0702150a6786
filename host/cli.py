"""The `cellbot` command. Each feature module registers its own subcommands.

A subcommand module exposes `register(subparsers)`, adding parsers whose
`func(args) -> int` runs the command. Errors users can fix are raised as
`UserError` and printed as one line, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules with subcommands, in the order `cellbot --help` lists them.
COMMAND_MODULES = [
    "cellbot.protocol.cli",
    "cellbot.nodes.cli",
    "cellbot.run_cli",
    "cellbot.sim.cli",
    "cellbot.learning.cli",
    "cellbot.workflow.cli",
    "cellbot.rigcheck",
    "cellbot.bench_cli",
]


class UserError(Exception):
    """An error the user can fix (bad file, missing device): printed as one line."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cellbot", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"cellbot {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # a JobInterrupted says what became of the live job
        print(f"cellbot {args.command}: interrupted" + (f": {exc}" if str(exc) else ""), file=sys.stderr)
        return 130


if __name__ == "__main__":  # `python -m cellbot.cli` (how the supervisor starts nodes): run the imported
    from cellbot.cli import main as package_main  # module, whose UserError the subcommands raise

    sys.exit(package_main())
