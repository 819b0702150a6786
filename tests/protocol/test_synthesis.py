"""SPEC 7's arithmetic (protocol/synthesis.py), the model rig check judges field samples against."""

import math

import numpy as np

from cellbot import protocol as p
from cellbot.protocol import synthesis


def test_phase_increment_rounds_half_up_and_wraps():
    assert synthesis.phase_increment(2.5, 8000) == round(2.5 * 2**32 / 8000)
    assert synthesis.phase_increment(0.0, 8000) == 0
    assert synthesis.phase_after(2**32 - 1, 5, 1) == 4


def test_a_command_change_is_found_where_it_happened_and_a_jump_is_not_continuous():
    old, new = synthesis.phase_increment(3.0, 8000), synthesis.phase_increment(1.5, 8000)
    start = 123_456_789
    after = synthesis.phase_after(synthesis.phase_after(start, old, 17), new, 40 - 17)
    assert synthesis.ticks_taking_effect(start, after, 40, old, new) == 17
    assert synthesis.ticks_taking_effect(start, (after + 2**30) % 2**32, 40, old, new) is None


def test_rolling_field_points_up_at_phase_zero_and_turns_toward_chirality_times_d():
    config = p.DEFAULT_CONFIG
    up = synthesis.rolling_duties(config, 0, 0.3, 0.5)
    assert np.allclose(up, [0, 0, 0, 0, 0.5, -0.5])
    quarter = synthesis.rolling_duties(config, 2**30, 0.3, 0.5)  # phi = pi/2: B = A c d
    assert np.allclose(quarter[[0, 2, 4]], [0.5 * math.cos(0.3), 0.5 * math.sin(0.3), 0], atol=1e-9)
    flipped = synthesis.rolling_duties(p.SetConfig(**{**vars(config), "chirality": -1}), 2**30, 0.3, 0.5)
    assert np.allclose(flipped[:4], -quarter[:4])


def test_duties_are_clamped_and_a_zero_sign_disables_the_coil():
    config = p.SetConfig(**{**vars(p.DEFAULT_CONFIG), "coil_sign": (1, -1, 0, -1, 1, -1)})
    duty = synthesis.static_duties(config, 1.0, 0.5, -1.0)
    assert list(duty) == [1.0, -1.0, 0.0, -0.5, -1.0, 1.0]


def test_the_model_reproduces_every_synthesis_vector():
    import json

    from cellbot.protocol.make_vectors import VECTOR_FILE

    for vector in json.loads(VECTOR_FILE.read_text())["synthesis"]:
        config = p.SetConfig(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in vector["config"].items()}
        )
        command, expect = vector["command"], vector["expect"]
        increment = synthesis.phase_increment(command["frequency_hz"], vector["synthesis_rate_hz"])
        phase = synthesis.phase_after(vector["start_phase"], increment, vector["ticks"])
        assert (increment, phase) == (expect["phase_increment"], expect["phase"]), vector["name"]
        duty = synthesis.rolling_duties(config, phase, command["heading_rad"], command["amplitude"])
        assert np.allclose(duty, expect["duty"], atol=1e-8), vector["name"]
