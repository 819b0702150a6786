"""Generate the static Python message module (protocol/messages.py) from messages.toml.

One class per message, with typed fields, and one enum class per `[enums.*]` table,
so editors, type checkers and readers see what the codec sends and receives. Each
class's `DEF` is its definition, written out as a literal (so the module imports
even when messages.toml has changed since); the codec packs, unpacks and checks
through it. `python -m cellbot.protocol.generate_py --check` fails when the
committed module is stale.
"""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

from .codegen import generator_main
from .definition import DEFINITIONS, Definitions, FieldDef, MessageDef

MODULE_PATH = Path(__file__).with_name("messages.py")

# The Python names of the enums (their C names are CB_<ENUM>_<NAME>) and whether they are bit sets.
ENUM_CLASSES = {
    "state": ("State", "IntEnum"),
    "error": ("ErrorCode", "IntEnum"),
    "fault": ("Fault", "IntEnum"),
    "capability": ("Capability", "IntFlag"),
}
DIRECTIONS = {"host_to_driver": "host -> driver", "driver_to_host": "driver -> host"}


def class_name(message_name: str) -> str:
    """SET_ROLLING -> SetRolling."""
    return "".join(part.capitalize() for part in message_name.split("_"))


def _docstring(indent: str, *paragraphs: str) -> list[str]:
    """A docstring wrapped to 110 columns, paragraphs separated by a blank line."""
    width = 110 - len(indent) - 3
    lines: list[str] = []
    for text in paragraphs:
        lines += ([""] if lines else []) + textwrap.wrap(text, width, break_on_hyphens=False)
    if len(lines) == 1:
        return [f'{indent}"""{lines[0]}"""']
    body = [f"{indent}{line}" if line else "" for line in lines[1:]]
    return [f'{indent}"""{lines[0]}', *body, f'{indent}"""']


def _annotation(f: FieldDef) -> str:
    kind = "float" if f.is_float else "int"
    return f"tuple[{kind}, ...]" if f.count > 1 else kind


def _field_doc(f: FieldDef) -> str:
    parts = [f"{f.type}[{f.count}]" if f.count > 1 else f.type]
    if f.min is not None:
        parts.append(f"limits {f.min!r} .. {f.max!r}")
    if f.units:
        parts.append(f.units)
    return "; ".join(parts) + "."


def _enum_class(name: str) -> tuple[str, str]:
    if name not in ENUM_CLASSES:
        raise ValueError(
            f"messages.toml: enums.{name} has no Python name; add it to ENUM_CLASSES in {__name__}"
        )
    return ENUM_CLASSES[name]


def _enum(name: str, values: dict[str, int], doc: str) -> list[str]:
    cls, base = _enum_class(name)
    lines = [f"class {cls}(enum.{base}):", *_docstring("    ", f"{doc} (enums.{name})."), ""]
    return lines + [f"    {key} = {value}" for key, value in values.items()]


def _string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)


def _call(name: str, args: list[str], indent: str) -> list[str]:
    """A call on one line if it fits in 110 columns, else one argument per line (as ruff formats it)."""
    one_line = f"{indent}{name}({', '.join(args)}),"
    if len(one_line) <= 110:
        return [one_line]
    return [f"{indent}{name}(", *(f"{indent}    {arg}," for arg in args), f"{indent}),"]


def _field_def(f: FieldDef) -> list[str]:
    args = [_string(f.name), _string(f.type)]
    args += [f"count={f.count}"] if f.count != 1 else []
    args += [f"min={f.min!r}", f"max={f.max!r}"] if f.min is not None else []
    args += [f"units={_string(f.units)}"] if f.units else []
    return _call("FieldDef", args, " " * 12)


def _definition(m: MessageDef) -> list[str]:
    """The message's MessageDef as a literal, so this module imports even when messages.toml changed."""
    lines = [
        "    DEF: ClassVar[MessageDef] = MessageDef(",
        f"        {_string(m.name)},",
        f"        0x{m.id:02X},",
        f"        {_string(m.direction)},",
        f"        {_string(m.doc)},",
    ]
    if not m.fields:
        return lines + ["        (),", "    )"]
    lines.append("        (")
    for f in m.fields:
        lines += _field_def(f)
    return lines + ["        ),", "    )"]


def _message(m: MessageDef) -> list[str]:
    where = f"Id 0x{m.id:02X}, {DIRECTIONS[m.direction]}, payload {m.payload_size} bytes."
    lines = ["@dataclass(frozen=True)", f"class {class_name(m.name)}(Message):"]
    lines += _docstring("    ", m.doc, where)
    lines += ["", *_definition(m)]
    for f in m.fields:
        lines += ["", f"    {f.name}: {_annotation(f)}", *_docstring("    ", _field_doc(f))]
    return lines


def _literal(f: FieldDef, value) -> str:
    kind = float if f.is_float else int
    return f"({', '.join(repr(kind(v)) for v in value)})" if f.count > 1 else repr(kind(value))


def _default_config(defs: Definitions) -> list[str]:
    fields = {f.name: f for f in defs.by_name["SET_CONFIG"].fields}
    lines = [
        "# The driver's configuration after reset (messages.toml [default_config]; SPEC 7.4).",
        "DEFAULT_CONFIG = SetConfig(",
    ]
    lines += [f"    {name}={_literal(fields[name], value)}," for name, value in defs.default_config.items()]
    return lines + [")"]


def render(defs: Definitions = DEFINITIONS) -> str:
    classes = [class_name(m.name) for m in defs.messages]
    enums = [_enum_class(name)[0] for name in defs.enums]
    exported = [*enums, *classes, "MESSAGE_CLASSES", "DEFAULT_CONFIG"]
    out = [
        '"""GENERATED by `python -m cellbot.protocol.generate_py` from protocol/messages.toml.',
        "",
        "Do not edit: change messages.toml and regenerate (a test fails when this file is stale).",
        "The protocol's enums and message classes, one frozen dataclass per message; `DEF` is the",
        "message's definition, through which the codec packs, unpacks and checks it.",
        '"""',
        "",
        "from __future__ import annotations",
        "",
        "import enum",
        "from dataclasses import dataclass",
        "from typing import ClassVar",
        "",
        "from .definition import FieldDef, Message, MessageDef",
        "",
        "__all__ = [",
        *(f'    "{name}",' for name in exported),
        "]",
    ]
    for name, values in defs.enums.items():
        out += ["", "", *_enum(name, values, defs.enum_docs.get(name, ""))]
    for direction, title in DIRECTIONS.items():
        out += ["", "", f"# ---- {title} " + "-" * (100 - len(title))]
        for m in defs.messages:
            if m.direction == direction:
                out += ["", "", *_message(m)]
    out += ["", "", "MESSAGE_CLASSES: dict[int, type[Message]] = {"]
    out += [f"    0x{m.id:02X}: {class_name(m.name)}," for m in defs.messages]
    out += ["}", "", *_default_config(defs), ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    return generator_main(
        argv, __doc__.splitlines()[0], render, MODULE_PATH, "module", "cellbot.protocol.generate_py"
    )


if __name__ == "__main__":
    sys.exit(main())
