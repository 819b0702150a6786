"""Turn protocol/vectors/vectors.json into C for the firmware's host tests.

Each vector becomes its wire bytes, the expected outcome (a message id and seq,
a frame that gets no reply, or a NACK code) and, for valid frames, a function
comparing every expected field through the generated payload structs of
protocol_messages.h. Plain python3, no project imports: `make test` runs it.
"""

import json
import sys

NO_REPLY = {"FramingError": "kFramingError", "FrameTooLong": "kFramingError", "CrcError": "kFrameCrcError"}


def c_value(value):
    if isinstance(value, float):
        return f"(float){value!r}"
    return str(int(value))


def field_checks(fields):
    checks = []
    for name, value in fields.items():
        if isinstance(value, list):
            checks += [f"m.{name}[{i}] == {c_value(v)}" for i, v in enumerate(value)]
        else:
            checks.append(f"m.{name} == {c_value(value)}")
    return checks


def assignments(target, fields):
    lines = []
    for name, value in fields.items():
        if isinstance(value, list):
            lines += [f"    {target}.{name}[{i}] = {c_value(v)};" for i, v in enumerate(value)]
        else:
            lines.append(f"    {target}.{name} = {c_value(value)};")
    return lines


def synthesis_vectors(vectors):
    """Config + SET_ROLLING + tick count -> phase and duties (SPEC 7.6), as SynthesisVector rows."""
    out, rows = [], []
    for i, vector in enumerate(vectors):
        command, expect = vector["command"], vector["expect"]
        out.append(f"static void synthesis_{i}(cb_set_config_t &config, cb_set_rolling_t &command)")
        out.append("{")
        out += assignments("config", vector["config"])
        out += assignments("command", {k: v for k, v in command.items() if k != "message"})
        out.append("}")
        duty = ", ".join(c_value(d) for d in expect["duty"])
        rows.append(f'{{"{vector["name"]}", synthesis_{i}, {vector["synthesis_rate_hz"]}UL, {vector["ticks"]}UL, '
                    f'{expect["phase"]}UL, {{{duty}}}, {c_value(expect["duty_tolerance"])}}}')
    out.append("static const SynthesisVector kSynthesisVectors[] = {")
    out += [f"    {row}," for row in rows]
    out.append("};")
    return out


def main(source, target):
    doc = json.load(open(source))
    out = [f"/* GENERATED from {source} by test/vectors_to_c.py */"]
    rows = []
    for i, vector in enumerate(doc["vectors"]):
        frame = bytes.fromhex(vector["frame_hex"])
        expect = vector["expect"]
        out.append(f"static const uint8_t vector_{i}_frame[] = {{{', '.join(str(b) for b in frame)}}};")
        if expect["ok"]:
            message = expect["message"]
            checks = field_checks(expect["fields"])
            out.append(f"static bool vector_{i}_fields(const uint8_t *payload)")
            out.append("{")
            if checks:
                out.append(f"    cb_{message.lower()}_t m;")
                out.append("    memcpy(&m, payload, sizeof m);")
                out.append("    return " + "\n        && ".join(checks) + ";")
            else:
                out.append("    (void)payload;")
                out.append("    return true;")
            out.append("}")
            rows.append(f'{{"{vector["name"]}", vector_{i}_frame, sizeof vector_{i}_frame, kFrameOk, '
                        f'CB_MSG_{message}, {expect["seq"]}, vector_{i}_fields}}')
        else:
            result = NO_REPLY.get(expect["error"])
            if result is None:
                result = str(int(expect["nack"]))
            rows.append(f'{{"{vector["name"]}", vector_{i}_frame, sizeof vector_{i}_frame, {result}, 0, 0, nullptr}}')
    out.append("static const ProtocolVector kProtocolVectors[] = {")
    out += [f"    {row}," for row in rows]
    out.append("};")
    out += synthesis_vectors(doc["synthesis"])
    out.append(f"static const uint16_t kCrcCheckExpected = {int(doc['crc_check']['crc16'])};")
    out.append(f"static const char kCrcCheckInput[] = {json.dumps(doc['crc_check']['input_ascii'])};")
    out.append(f"static const uint32_t kVectorsDefinitionsHash = {int(doc['definitions_hash'])}UL;")
    open(target, "w").write("\n".join(out) + "\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
