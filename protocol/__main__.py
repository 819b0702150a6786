"""`python -m cellbot.protocol decode|info`: the protocol's tools where only the protocol is installed."""

from __future__ import annotations

import argparse
import sys

from .cli import add_commands
from .codec import ProtocolError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m cellbot.protocol", description="decode frames, show the protocol definitions"
    )
    add_commands(parser)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ProtocolError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
