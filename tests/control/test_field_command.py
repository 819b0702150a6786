"""The command convention: u = f [cos heading, sin heading]; field off is STOP."""

import numpy as np
import pytest

from cellbot import protocol
from cellbot.control import FieldCommand


@pytest.mark.parametrize("heading", [0.0, 0.5, np.pi / 2, 3.0, -2.0])
def test_control_round_trip(heading):
    u = 3.0 * np.array([np.cos(heading), np.sin(heading)])
    command = FieldCommand.from_control(u, amplitude=0.8)
    assert command.frequency_hz == pytest.approx(3.0) and command.heading_rad == pytest.approx(heading)
    np.testing.assert_allclose(command.control, u, atol=1e-12)
    message = protocol.decode_frame(protocol.encode(command.to_message(), seq=5)[1:-1]).message
    assert message == protocol.SetRolling(
        frequency_hz=pytest.approx(3.0), heading_rad=pytest.approx(heading), amplitude=pytest.approx(0.8)
    )


def test_zero_frequency_still_holds_a_field_but_field_off_does_not():
    hold = FieldCommand.from_control(np.zeros(2), amplitude=1.0)
    assert isinstance(hold.to_message(), protocol.SetRolling) and not hold.is_field_off
    off = FieldCommand.field_off()
    assert isinstance(off.to_message(), protocol.Stop) and off.frequency_hz == 0.0
    np.testing.assert_array_equal(off.control, [0.0, 0.0])
