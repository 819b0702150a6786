"""What every generator from messages.toml shares: write the file, or `--check` that it is current."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path


def generator_main(
    argv: list[str] | None, description: str, render: Callable[[], str], default: Path, what: str, module: str
) -> int:
    """The command line of a generator: writes `render()` to --output, or with --check exits 1 when the
    file there differs (stale), saying which command regenerates it."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument(
        "--output", type=Path, default=default, help=f"{what} to write (default: {default.name})"
    )
    parser.add_argument("--check", action="store_true", help=f"only check that the {what} is up to date")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = args.output.read_text() if args.output.exists() else ""
        if current != text:
            print(f"{args.output} is stale: run `python -m {module}`", file=sys.stderr)
            return 1
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    return 0
