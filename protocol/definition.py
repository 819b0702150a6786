"""The message definitions of messages.toml as Python data.

Everything else of the protocol (the codec, the C header, the vectors, SPEC.md's
tables) is derived from what this module loads, so there is one source of truth.
"""

from __future__ import annotations

import math
import struct
import tomllib
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar

DEFINITION_FILE = Path(__file__).with_name("messages.toml")

# struct format characters of the field types (all little-endian).
TYPE_FORMATS = {"u8": "B", "u16": "H", "u32": "I", "i8": "b", "i16": "h", "i32": "i", "f32": "f"}


@dataclass(frozen=True)
class FieldDef:
    name: str
    type: str
    count: int = 1
    min: float | None = None
    max: float | None = None
    units: str = ""

    @property
    def is_float(self) -> bool:
        return self.type == "f32"

    @property
    def format(self) -> str:
        return f"{self.count}{TYPE_FORMATS[self.type]}" if self.count > 1 else TYPE_FORMATS[self.type]

    def canonical(self) -> str:
        limits = "" if self.min is None else f"[{self.min!r},{self.max!r}]"
        return f"{self.name}:{self.type}*{self.count}{limits}"


@dataclass(frozen=True)
class MessageDef:
    name: str
    id: int
    direction: str
    doc: str
    fields: tuple[FieldDef, ...]

    @cached_property
    def struct(self) -> struct.Struct:
        return struct.Struct("<" + "".join(f.format for f in self.fields))

    @cached_property
    def wire_fields(self) -> tuple[FieldDef, ...]:
        """The field of each wire value, in wire order (an array's field once per element)."""
        return tuple(f for f in self.fields for _ in range(f.count))

    @property
    def payload_size(self) -> int:
        return self.struct.size

    def canonical(self) -> str:
        return f"{self.name}={self.id}({','.join(f.canonical() for f in self.fields)})"


class Message:
    """Base of the message classes (generated into messages.py); `DEF` is the message's definition."""

    DEF: ClassVar[MessageDef]

    def values(self) -> list[Any]:
        """The field values in wire order, arrays flattened (what DEF.struct packs)."""
        out: list[Any] = []
        for f in self.DEF.fields:
            v = getattr(self, f.name)
            out.extend(v if f.count > 1 else [v])
        return out


@dataclass(frozen=True)
class Definitions:
    version: int
    max_payload_bytes: int
    header_bytes: int
    messages: tuple[MessageDef, ...]
    enums: dict[str, dict[str, int]]
    default_config: dict[str, Any] = field(default_factory=dict)  # SET_CONFIG values after reset (SPEC 7.4)
    enum_docs: dict[str, str] = field(default_factory=dict)

    @cached_property
    def by_id(self) -> dict[int, MessageDef]:
        return {m.id: m for m in self.messages}

    @cached_property
    def by_name(self) -> dict[str, MessageDef]:
        return {m.name: m for m in self.messages}

    @cached_property
    def canonical_text(self) -> str:
        """SPEC 9's canonical text of the definitions: any id, name, type, count or limit shows in it."""
        return f"v{self.version};" + ";".join(
            m.canonical() for m in sorted(self.messages, key=lambda m: m.id)
        )

    @cached_property
    def hash(self) -> int:
        """CRC-32 of the canonical text."""
        return zlib.crc32(self.canonical_text.encode("ascii")) & 0xFFFFFFFF

    @property
    def crc_bytes(self) -> int:
        return 2

    @property
    def max_raw_frame_bytes(self) -> int:
        return self.header_bytes + self.max_payload_bytes + self.crc_bytes

    @property
    def max_encoded_frame_bytes(self) -> int:
        """Longest COBS-encoded frame, delimiter excluded."""
        return self.max_raw_frame_bytes + math.ceil(self.max_raw_frame_bytes / 254)


def load(path: Path = DEFINITION_FILE) -> Definitions:
    raw = tomllib.loads(path.read_text())
    proto = raw["protocol"]
    enums = {
        name: {k: v for k, v in values.items() if k != "doc"} for name, values in raw.get("enums", {}).items()
    }
    enum_docs = {name: values.get("doc", "") for name, values in raw.get("enums", {}).items()}
    messages = []
    for m in raw["message"]:
        fields = tuple(
            FieldDef(
                name=f["name"],
                type=f["type"],
                count=f.get("count", 1),
                min=f.get("min"),
                max=f.get("max"),
                units=f.get("units", ""),
            )
            for f in m["fields"]
        )
        messages.append(MessageDef(m["name"], m["id"], m["direction"], m.get("doc", ""), fields))
    defaults = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.get("default_config", {}).items()}
    defs = Definitions(
        proto["version"],
        proto["max_payload_bytes"],
        proto["header_bytes"],
        tuple(messages),
        enums,
        defaults,
        enum_docs,
    )
    _check(defs)
    return defs


def _check(defs: Definitions) -> None:
    ids = [m.id for m in defs.messages]
    if len(set(ids)) != len(ids):
        raise ValueError(f"{DEFINITION_FILE}: duplicate message id")
    for m in defs.messages:
        if m.payload_size > defs.max_payload_bytes:
            raise ValueError(f"{DEFINITION_FILE}: {m.name} payload {m.payload_size} B > max_payload_bytes")
        for f in m.fields:
            if f.type not in TYPE_FORMATS:
                raise ValueError(f"{DEFINITION_FILE}: {m.name}.{f.name}: unknown type {f.type!r}")


DEFINITIONS = load()
