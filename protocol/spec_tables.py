"""Writes the message and enum tables of SPEC.md from messages.toml.

The tables sit between `<!-- BEGIN GENERATED TABLES -->` and
`<!-- END GENERATED TABLES -->`; `--check` fails when they are stale, so the
prose spec can never disagree with the definitions.
"""

from __future__ import annotations

import argparse
import re
import struct
import sys
from pathlib import Path

from .definition import DEFINITIONS

SPEC_FILE = Path(__file__).with_name("SPEC.md")
BEGIN, END = "<!-- BEGIN GENERATED TABLES -->", "<!-- END GENERATED TABLES -->"


def _limits(f) -> str:
    return "" if f.min is None else f"{f.min:g} .. {f.max:g}"


def render_tables() -> str:
    out = [BEGIN, "", f"Definitions hash (INFO.definitions_hash): `0x{DEFINITIONS.hash:08X}`", ""]
    for m in DEFINITIONS.messages:
        arrow = "host -> driver" if m.direction == "host_to_driver" else "driver -> host"
        out += [f"#### {m.name} (id 0x{m.id:02X}, {arrow}, payload {m.payload_size} bytes)", "", m.doc, ""]
        if not m.fields:
            out += ["No payload.", ""]
            continue
        out += ["| offset | field | type | limits | units / meaning |", "|---|---|---|---|---|"]
        offset = 0
        for f in m.fields:
            kind = f"{f.type}[{f.count}]" if f.count > 1 else f.type
            out.append(f"| {offset} | `{f.name}` | {kind} | {_limits(f)} | {f.units} |")
            offset += struct.calcsize("<" + f.format)
        out.append("")
    for name, values in DEFINITIONS.enums.items():
        out += [f"#### enum `{name}`", "", "| name | value |", "|---|---|"]
        out += [f"| {k} | {v} |" for k, v in values.items()]
        out.append("")
    out.append(END)
    return "\n".join(out)


def render_spec(text: str) -> str:
    pattern = re.compile(re.escape(BEGIN) + ".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        raise ValueError(f"{SPEC_FILE} has no {BEGIN} ... {END} block")
    return pattern.sub(lambda _: render_tables(), text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if SPEC.md's tables are stale")
    args = parser.parse_args(argv)
    text = SPEC_FILE.read_text()
    new = render_spec(text)
    if args.check:
        if new != text:
            print(
                f"{SPEC_FILE}: tables are stale: run python -m cellbot.protocol.spec_tables", file=sys.stderr
            )
            return 1
        return 0
    SPEC_FILE.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
