"""Codec: golden vectors, CRC check value, round trips, streaming resynchronisation."""

import json
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellbot import protocol as p
from cellbot.protocol import make_vectors
from cellbot.protocol.definition import DEFINITIONS

VECTORS = json.loads(make_vectors.VECTOR_FILE.read_text())


def test_crc_check_value_matches_spec():
    # SPEC.md names CRC-16/CCITT-FALSE with check value 0x29B1 over "123456789".
    assert p.crc16(b"123456789") == 0x29B1
    assert VECTORS["crc_check"]["crc16"] == 0x29B1


@given(st.binary(max_size=80))
def test_crc_agrees_with_an_independent_implementation(data):
    from crc import Calculator, Crc16

    assert p.crc16(data) == Calculator(Crc16.IBM_3740).checksum(data)


def test_vector_file_is_fresh():
    assert make_vectors.main(["--check"]) == 0


def test_vectors_cover_every_message_and_every_error_kind():
    names = {v["expect"]["message"] for v in VECTORS["vectors"] if v["expect"]["ok"]}
    assert names == {m.name for m in DEFINITIONS.messages}
    errors = {v["expect"]["error"] for v in VECTORS["vectors"] if not v["expect"]["ok"]}
    assert errors >= {
        "CrcError",
        "FramingError",
        "FrameTooLong",
        "BadVersion",
        "UnknownMessage",
        "BadLength",
        "NotFinite",
        "OutOfRange",
    }


@pytest.mark.parametrize("vector", VECTORS["vectors"], ids=lambda v: v["name"])
def test_every_vector_decodes_as_expected(vector):
    out = p.StreamDecoder().feed(bytes.fromhex(vector["frame_hex"]))
    assert len(out) == 1
    expect = vector["expect"]
    if expect["ok"]:
        packet = out[0]
        assert isinstance(packet, p.Packet)
        assert packet.message.DEF.name == expect["message"]
        assert packet.seq == expect["seq"]
        for name, value in expect["fields"].items():
            got = getattr(packet.message, name)
            assert (list(got) if isinstance(got, tuple) else got) == value
    else:
        err = out[0]
        assert type(err).__name__ == expect["error"]
        assert (None if err.error is None else int(err.error)) == expect["nack"]


def test_nack_errors_carry_sequence_and_message_id():
    vec = next(v for v in VECTORS["vectors"] if v["name"] == "nan_frequency")
    (err,) = p.StreamDecoder().feed(bytes.fromhex(vec["frame_hex"]))
    assert (err.seq, err.msg_id, err.error) == (7, 0x10, p.ErrorCode.NOT_FINITE)


def test_encode_refuses_out_of_range_and_nan():
    with pytest.raises(p.OutOfRange, match="frequency_hz"):
        p.encode(p.SetRolling(frequency_hz=101.0, heading_rad=0.0, amplitude=0.5), seq=1)
    with pytest.raises(p.NotFinite, match="amplitude"):
        p.encode(p.SetRolling(frequency_hz=1.0, heading_rad=0.0, amplitude=math.nan), seq=1)


def test_not_finite_is_reported_before_out_of_range_whatever_the_field_order():
    with pytest.raises(p.NotFinite, match="amplitude"):
        p.validate(p.SetRolling(frequency_hz=500.0, heading_rad=0.0, amplitude=math.nan))


def test_longest_message_fits_the_frame_limit():
    longest = max(m.payload_size for m in DEFINITIONS.messages)
    assert longest <= p.MAX_PAYLOAD_BYTES
    msg = p.Status(**make_vectors.EXAMPLES["STATUS"])
    assert len(p.encode(msg, 1)) - 2 <= p.MAX_FRAME_BYTES


def test_definitions_hash_changes_with_any_field():
    import dataclasses

    from cellbot.protocol.definition import Definitions

    m0 = DEFINITIONS.messages[1]
    f0 = dataclasses.replace(m0.fields[0], type="u32")
    changed = Definitions(
        DEFINITIONS.version,
        DEFINITIONS.max_payload_bytes,
        DEFINITIONS.header_bytes,
        (dataclasses.replace(m0, fields=(f0, *m0.fields[1:])), *DEFINITIONS.messages[2:]),
        DEFINITIONS.enums,
    )
    assert changed.hash != DEFINITIONS.hash


# ---- properties ---------------------------------------------------------------

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def _field_strategy(f):
    if f.is_float:
        one = f32 if f.min is None else st.floats(min_value=f.min, max_value=f.max, width=32)
    else:
        bits = int(f.type[1:])
        signed = f.type.startswith("i")
        lo = -(2 ** (bits - 1)) if signed else 0
        hi = 2 ** (bits - 1) - 1 if signed else 2**bits - 1
        one = st.integers(
            min_value=int(lo if f.min is None else f.min), max_value=int(hi if f.max is None else f.max)
        )
    return st.tuples(*[one] * f.count) if f.count > 1 else one


def message_strategy():
    def build(mdef):
        return st.builds(p.MESSAGE_CLASSES[mdef.id], **{f.name: _field_strategy(f) for f in mdef.fields})

    return st.one_of([build(m) for m in DEFINITIONS.messages])


@given(message_strategy(), st.integers(0, 0xFFFF))
def test_round_trip_every_message(msg, seq):
    packet = p.decode_frame(p.encode(msg, seq)[1:-1])
    assert packet == p.Packet(seq, msg)


@settings(max_examples=200)
@given(
    st.lists(
        st.tuples(st.binary(max_size=100), message_strategy(), st.integers(0, 0xFFFF)), min_size=1, max_size=6
    ),
    st.binary(max_size=100),
    st.data(),
)
def test_stream_decoder_recovers_every_frame_among_garbage(items, tail, data):
    stream = b"".join(garbage + p.encode(msg, seq) for garbage, msg, seq in items) + tail
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    decoder = p.StreamDecoder()
    out = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)]):
        out += decoder.feed(stream[a:b])
    packets = [o for o in out if isinstance(o, p.Packet)]
    expected = [p.Packet(seq, msg) for _, msg, seq in items]
    # Garbage may by chance contain a valid frame; every real frame is there, in order.
    it = iter(packets)
    assert all(any(got == want for got in it) for want in expected)
    assert all(isinstance(o, (p.Packet, p.ProtocolError)) for o in out)


@settings(max_examples=300)
@given(st.binary(max_size=400))
def test_decoders_raise_only_their_own_errors(data):
    p.StreamDecoder().feed(data)  # never raises
    try:
        p.decode_frame(data)
    except p.ProtocolError:
        pass


@given(st.binary(min_size=1, max_size=60))
def test_single_bit_errors_are_caught(payload):
    raw = struct.pack("<BBH", 1, 0x10, 1) + payload
    raw += struct.pack("<H", p.crc16(raw))
    for bit in range(0, len(raw) * 8, 7):
        bad = bytearray(raw)
        bad[bit // 8] ^= 1 << (bit % 8)
        from cobs import cobs

        with pytest.raises(p.CrcError):
            p.decode_frame(cobs.encode(bytes(bad)))
