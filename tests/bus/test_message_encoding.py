"""A small message's JSON is exactly its dataclass's fields in order, NaN and infinity as null (standard
JSON), whatever the values: the recorder's files and other languages' readers rely on it."""

import dataclasses
import json
import math

from hypothesis import given
from hypothesis import strategies as st

from cellbot.bus.messages import SCHEMA_VERSION, FieldRequest, RobotState, VisionStatus


def reference(msg) -> bytes:
    """The encoding as specified: every field (deep-copied by asdict), non-finite floats as null."""

    def null(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: null(x) for k, x in v.items()}
        if isinstance(v, list):
            return [null(x) for x in v]
        return v

    data = {"v": SCHEMA_VERSION, **null(dataclasses.asdict(msg))}
    return json.dumps(data, separators=(",", ":"), allow_nan=False).encode()


floats = st.floats(allow_nan=True, allow_infinity=True)


@given(st.integers(0, 2**62), floats, floats, floats, floats, st.booleans())
def test_a_state_encodes_as_its_fields_with_non_finite_as_null(t_ns, x, y, vx, vy, valid):
    msg = RobotState(t_ns=t_ns, x_um=x, y_um=y, vx_um_s=vx, vy_um_s=vy, valid=valid)
    assert msg.encode() == reference(msg)
    back = RobotState.decode(msg.encode())
    for name in ("x_um", "y_um", "vx_um_s", "vy_um_s"):
        sent = getattr(msg, name)
        assert getattr(back, name) == sent or (math.isnan(getattr(back, name)) and not math.isfinite(sent))


@given(floats, floats, st.text(max_size=20))
def test_a_field_request_encodes_as_its_fields(frequency, heading, reason):
    msg = FieldRequest(frequency_hz=frequency, heading_rad=heading, amplitude=1.0, reason=reason)
    assert msg.encode() == reference(msg)


@given(st.dictionaries(st.text(max_size=8), st.one_of(floats, st.lists(floats, max_size=3)), max_size=4))
def test_nested_values_lose_their_nan_too(settings):
    msg = VisionStatus(settings=settings)
    assert msg.encode() == reference(msg)
    json.loads(msg.encode())  # standard JSON
