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
    out.append(f"static const uint16_t kCrcCheckExpected = {int(doc['crc_check']['crc16'])};")
    out.append(f"static const char kCrcCheckInput[] = {json.dumps(doc['crc_check']['input_ascii'])};")
    out.append(f"static const uint32_t kVectorsDefinitionsHash = {int(doc['definitions_hash'])}UL;")
    open(target, "w").write("\n".join(out) + "\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
