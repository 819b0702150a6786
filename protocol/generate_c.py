"""Generate the firmware's C header from messages.toml (through definition.py).

The header carries everything a C receiver needs and nothing hand-written:
the definitions hash, version, frame sizes, enums, the default configuration,
message ids, payload sizes,
directions, packed payload structs, field limits, and one check function per
message (NOT_FINITE before OUT_OF_RANGE, as SPEC.md orders them). It is C99
and C++ alike, so the firmware, its host tests and other labs' drivers can use
it. `python -m cellbot.protocol.generate_c --check` fails when the committed
header is stale.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .codegen import generator_main
from .definition import DEFINITIONS, Definitions, FieldDef, MessageDef

HEADER_PATH = (
    Path(__file__).resolve().parents[1] / "firmware" / "arduino_mega" / "src" / "protocol_messages.h"
)

C_TYPES = {
    "u8": "uint8_t",
    "u16": "uint16_t",
    "u32": "uint32_t",
    "i8": "int8_t",
    "i16": "int16_t",
    "i32": "int32_t",
    "f32": "float",
}


def _c_literal(f: FieldDef, value: float) -> str:
    if f.is_float:
        return f"{float(value)!r}f"
    return str(int(value))


def _struct(m: MessageDef) -> list[str]:
    lines = [f"/* {m.doc} */", "typedef struct CB_PACKED {"]
    for f in m.fields:
        dims = f"[{f.count}]" if f.count > 1 else ""
        units = f"  /* {f.units} */" if f.units else ""
        lines.append(f"    {C_TYPES[f.type]} {f.name}{dims};{units}")
    lines.append(f"}} cb_{m.name.lower()}_t;")
    lines.append(
        f"CB_STATIC_ASSERT(sizeof(cb_{m.name.lower()}_t) == {m.payload_size}, {m.name.lower()}_size);"
    )
    return lines


def _defaults(defs: Definitions) -> list[str]:
    """The driver's configuration after reset ([default_config], SPEC 7.4), one macro per SET_CONFIG field."""
    fields = {f.name: f for f in defs.by_name["SET_CONFIG"].fields}
    lines = [
        "/* Driver configuration after reset or with corrupt storage (messages.toml [default_config]) */"
    ]
    for name, value in defs.default_config.items():
        f = fields[name]
        text = "{" + ", ".join(_c_literal(f, v) for v in value) + "}" if f.count > 1 else _c_literal(f, value)
        lines.append(f"#define CB_DEFAULT_{name.upper()} {text}")
    return lines + [""]


def _limits(m: MessageDef) -> list[str]:
    lines = []
    for f in m.fields:
        if f.min is None or f.max is None:
            continue
        prefix = f"CB_{m.name}_{f.name.upper()}"
        lines.append(f"#define {prefix}_MIN ({_c_literal(f, f.min)})")
        lines.append(f"#define {prefix}_MAX ({_c_literal(f, f.max)})")
    return lines


def _element_loops(m: MessageDef, f: FieldDef, body: str) -> list[str]:
    if f.count > 1:
        return [f"    for (i = 0; i < {f.count}; ++i) {{ {body.format(v=f'm->{f.name}[i]')} }}"]
    return [f"    {body.format(v=f'm->{f.name}')}"]


def _check_function(m: MessageDef) -> list[str]:
    name = m.name.lower()
    floats = [f for f in m.fields if f.is_float]
    limited = [f for f in m.fields if f.min is not None]
    lines = [f"static inline uint8_t cb_check_{name}(const cb_{name}_t *m)", "{"]
    if any(f.count > 1 for f in floats + limited):
        lines.append("    uint8_t i;")
    for f in floats:
        lines += _element_loops(m, f, "if (!cb_f32_is_finite({v})) return CB_ERROR_NOT_FINITE;")
    for f in limited:
        prefix = f"CB_{m.name}_{f.name.upper()}"
        lines += _element_loops(
            m, f, f"if ({{v}} < {prefix}_MIN || {{v}} > {prefix}_MAX) return CB_ERROR_OUT_OF_RANGE;"
        )
    if not floats and not limited:
        lines.append("    (void)m;")
    lines += ["    return CB_ERROR_NONE;", "}"]
    return lines


def _dispatch(defs: Definitions) -> list[str]:
    lines = [
        "/* Payload size of a message id, or -1 if the id is not defined. */",
        "static inline int cb_payload_bytes(uint8_t msg_id)",
        "{",
        "    switch (msg_id) {",
    ]
    lines += [f"    case CB_MSG_{m.name}: return {m.payload_size};" for m in defs.messages]
    lines += ["    default: return -1;", "    }", "}", ""]
    lines += [
        "/* 1 if the driver receives this id (direction host_to_driver). */",
        "static inline int cb_is_host_to_driver(uint8_t msg_id)",
        "{",
        "    switch (msg_id) {",
    ]
    lines += [f"    case CB_MSG_{m.name}:" for m in defs.messages if m.direction == "host_to_driver"]
    lines += ["        return 1;", "    default: return 0;", "    }", "}", ""]
    lines += [
        "/* Field checks of a payload whose length is already right: CB_ERROR_NONE,",
        "   CB_ERROR_NOT_FINITE or CB_ERROR_OUT_OF_RANGE (unknown ids: CB_ERROR_UNKNOWN_MESSAGE). */",
        "static inline uint8_t cb_check_payload(uint8_t msg_id, const uint8_t *payload)",
        "{",
        "    switch (msg_id) {",
    ]
    for m in defs.messages:
        if m.fields:
            name = m.name.lower()
            lines.append(
                f"    case CB_MSG_{m.name}: {{ cb_{name}_t m; memcpy(&m, payload, sizeof m); return cb_check_{name}(&m); }}"
            )
        else:
            lines.append(f"    case CB_MSG_{m.name}: return CB_ERROR_NONE;")
    lines += ["    default: return CB_ERROR_UNKNOWN_MESSAGE;", "    }", "}"]
    return lines


def render(defs: Definitions = DEFINITIONS) -> str:
    out = [
        "/* GENERATED by `python -m cellbot.protocol.generate_c` from protocol/messages.toml.",
        "   Do not edit: change messages.toml and regenerate (a test fails when this file is stale). */",
        "#ifndef CELLBOT_PROTOCOL_MESSAGES_H",
        "#define CELLBOT_PROTOCOL_MESSAGES_H",
        "",
        "#include <stdint.h>",
        "#include <string.h>",
        "",
        "#define CB_PACKED __attribute__((packed))",
        "#define CB_STATIC_ASSERT(cond, name) typedef char cb_static_assert_##name[(cond) ? 1 : -1]",
        "",
        f"#define CB_PROTOCOL_VERSION {defs.version}",
        f"#define CB_DEFINITIONS_HASH 0x{defs.hash:08X}UL",
        f"#define CB_HEADER_BYTES {defs.header_bytes}",
        f"#define CB_CRC_BYTES {defs.crc_bytes}",
        f"#define CB_MAX_PAYLOAD_BYTES {defs.max_payload_bytes}",
        f"#define CB_MIN_RAW_FRAME_BYTES {defs.header_bytes + defs.crc_bytes}",
        f"#define CB_MAX_RAW_FRAME_BYTES {defs.max_raw_frame_bytes}",
        f"#define CB_MAX_ENCODED_FRAME_BYTES {defs.max_encoded_frame_bytes}",
        "",
    ]
    for enum_name, values in defs.enums.items():
        out.append(f"/* enums.{enum_name} */")
        out += [f"#define CB_{enum_name.upper()}_{k} {v}" for k, v in values.items()]
        out.append("")
    out += _defaults(defs)
    out.append("/* Message ids and payload sizes */")
    for m in defs.messages:
        out.append(f"#define CB_MSG_{m.name} 0x{m.id:02X}")
        out.append(f"#define CB_{m.name}_PAYLOAD_BYTES {m.payload_size}")
    out += [
        "",
        "/* A float is finite when its exponent bits are not all ones (no math.h needed). */",
        "static inline int cb_f32_is_finite(float v)",
        "{",
        "    uint32_t bits;",
        "    memcpy(&bits, &v, sizeof bits);",
        "    return (bits & 0x7F800000UL) != 0x7F800000UL;",
        "}",
        "",
    ]
    for m in defs.messages:
        if not m.fields:
            continue
        out += _struct(m)
        out += _limits(m)
        out += _check_function(m)
        out.append("")
    out += _dispatch(defs)
    out += ["", "#endif /* CELLBOT_PROTOCOL_MESSAGES_H */", ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    return generator_main(
        argv, __doc__.splitlines()[0], render, HEADER_PATH, "header", "cellbot.protocol.generate_c"
    )


if __name__ == "__main__":
    sys.exit(main())
