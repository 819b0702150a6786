"""Bad input never escapes `step`: it gets field off with a reason. Bad settings fail at construction."""

import logging
from types import SimpleNamespace

import numpy as np
import piqp
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellbot import protocol
from cellbot.control import MpcConfig, MpcController

from .fake_model import LAB_LIKE_GAIN, AffineModel

REFS = np.array([[30.0, 10.0], [34.0, 12.0], [38.0, 14.0], [42.0, 16.0]])


def _controller(mode="gp_constant", **config):
    return MpcController(
        MpcConfig(rig="testrig", mode=mode, **config), AffineModel(LAB_LIKE_GAIN, offset=[1.0, 2.0])
    )


def _assert_field_off(result, reason_part):
    assert not result.ok and reason_part in result.reason
    assert result.command.is_field_off and result.command.frequency_hz == 0.0
    assert isinstance(result.command.to_message(), protocol.Stop)


@pytest.mark.parametrize(
    "position, reason",
    [
        (np.array([np.nan, 0.0]), "not finite"),
        (np.array([np.inf, 0.0]), "not finite"),
        (np.zeros(3), "shape"),
        ("here", "internal error"),
    ],
)
def test_bad_position_gives_field_off(position, reason):
    _assert_field_off(_controller().step(position, REFS), reason)


@pytest.mark.parametrize(
    "reference, reason",
    [
        (REFS[:1], "1 point(s), the horizon needs 4"),
        (np.vstack([REFS[:3], [[np.nan, 1.0]]]), "non-finite"),
        (REFS.ravel(), "shape"),
    ],
)
def test_bad_reference_gives_field_off(reference, reason):
    _assert_field_off(_controller().step(np.zeros(2), reference), reason)


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_huge_but_finite_input_is_not_called_non_finite():
    """The finite checks take a fast path through a float sum; a sum that overflows must fall back to
    the exact check, not refuse a finite input as lost track (the solver may still fail on it)."""
    huge = np.full(2, 1e308)
    for result in (
        _controller().step(huge, REFS),
        _controller().step(np.zeros(2), np.vstack([REFS[:2], [huge, huge]])),
    ):
        assert "finite" not in (result.reason or "")


def test_the_controller_recovers_after_bad_input():
    controller = _controller()
    first = controller.step(np.zeros(2), REFS)
    controller.step(np.array([np.nan, 0.0]), REFS)
    again = controller.step(np.zeros(2), REFS)
    assert again.ok  # and the field-off step reset the applied command, so the plan is the first one again
    np.testing.assert_allclose(again.command.control, first.command.control, atol=1e-9)


def test_field_off_is_logged_once_per_reason(caplog):
    controller = _controller()
    with caplog.at_level(logging.WARNING, logger="cellbot.control.controller"):
        for _ in range(3):
            controller.step(np.array([np.nan, 0.0]), REFS)
    assert len(caplog.records) == 1 and "not finite" in caplog.records[0].getMessage()


@pytest.mark.parametrize(
    "model_kwargs, reason",
    [
        ({"rig": "other"}, "rig 'other'"),
        ({"velocity_unit": "px/s"}, "'px/s'"),
        ({"f_max_hz": float("nan")}, "f_max_hz"),
    ],
)
def test_unusable_model_is_refused_at_construction(model_kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        MpcController(MpcConfig(rig="testrig"), AffineModel(LAB_LIKE_GAIN, **model_kwargs))


def test_model_without_the_interface_is_refused():
    with pytest.raises(ValueError, match="interface"):
        MpcController(MpcConfig(rig="testrig"), SimpleNamespace(rig="testrig"))


def test_model_for_another_rig_in_the_loop_turns_the_field_off_until_a_valid_one():
    controller = _controller()
    reason = controller.set_model(AffineModel(LAB_LIKE_GAIN, rig="lab2"))
    assert "rig 'lab2'" in reason
    _assert_field_off(controller.step(np.zeros(2), REFS), "rig 'lab2'")
    assert controller.set_model(AffineModel(2 * LAB_LIKE_GAIN)) is None
    assert controller.step(np.zeros(2), REFS).ok


def test_new_model_changes_the_plan():
    controller = _controller("none")
    before = controller.step(np.zeros(2), REFS).command
    controller.set_model(AffineModel(-LAB_LIKE_GAIN))  # reversed actuation: the optimal controls flip
    after = controller.step(np.zeros(2), REFS).command
    np.testing.assert_allclose(after.control, -before.control, atol=1e-6)


class _BrokenModel(AffineModel):
    def __init__(self, failure):
        super().__init__(LAB_LIKE_GAIN)
        self.failure = failure

    def disturbance(self, u):
        if self.failure == "nan":
            return np.full(u.shape, np.nan), np.zeros(u.shape)
        if self.failure == "shape":
            return np.zeros(2), np.zeros(2)
        raise RuntimeError("GP exploded")


@pytest.mark.parametrize("mode", ["gp_constant", "gp_along_horizon", "gp_tabulated"])
@pytest.mark.parametrize(
    "failure, reason", [("nan", "not finite"), ("shape", "shape"), ("raise", "GP exploded")]
)
def test_model_failure_gives_field_off(mode, failure, reason):
    controller = MpcController(MpcConfig(rig="testrig", mode=mode), _BrokenModel(failure))
    _assert_field_off(controller.step(np.zeros(2), REFS), reason)


def test_solver_failure_gives_field_off():
    controller = _controller()
    controller._qp._solver.settings.max_iter = 1  # a real PIQP failure: iteration limit
    result = controller.step(np.zeros(2), REFS * 100)
    _assert_field_off(result, piqp.PIQP_MAX_ITER_REACHED.name)


@pytest.mark.parametrize(
    "config, key",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"dt_s": 0.0}, "dt_s"),
        ({"dt_s": float("nan")}, "dt_s"),
        ({"gamma": 1.5}, "gamma"),
        ({"q": [[1.0, 0.0], [0.0, -1.0]]}, "not positive semidefinite"),
        ({"q": [[1.0, 2.0], [0.0, 1.0]]}, "not symmetric"),
        ({"r": [1.0, 2.0, 3.0]}, "r has shape"),
        ({"r": "big"}, "r = 'big'"),
        ({"mode": "gp"}, "mode"),
        ({"disk_sides": 6}, "disk_sides"),
        ({"formulation": "dense"}, "formulation"),
        ({"f_max_hz": -1.0}, "f_max_hz"),
        ({"amplitude": 0.0}, "amplitude"),
        ({"sequential_iterations": 0}, "sequential_iterations"),
        ({"linearisation_starts": -1}, "linearisation_starts"),
        ({"linearisation_starts": 2.0}, "linearisation_starts"),
        ({"dead_time_periods": 4}, "dead_time_periods"),
        ({"dead_time_periods": -1}, "dead_time_periods"),
    ],
)
def test_invalid_settings_fail_at_construction_naming_the_key(config, key):
    with pytest.raises(ValueError, match=key):
        MpcConfig(rig="testrig", source="rig.toml [control]", **config)


def test_settings_come_from_the_rig_files_control_section():
    rig = pytest.importorskip("cellbot.rig").load_rig()
    config = MpcConfig.from_settings(rig.control, rig=rig.name)
    assert (config.horizon, config.dt_s, config.gamma, config.mode) == (4, 0.1, 0.85, "gp_tabulated")
    np.testing.assert_array_equal(config.r, 0.01 * np.eye(2))
    custom = MpcConfig.from_settings(SimpleNamespace(horizon=8, q=[2.0, 1.0], model="m.npz"), rig="lab1")
    assert custom.horizon == 8 and custom.q[0, 0] == 2.0 and custom.gamma == 0.85


finite = st.floats(-1e4, 1e4, allow_nan=False)
gains = st.lists(st.floats(-30, 30, allow_nan=False), min_size=4, max_size=4).map(
    lambda v: np.reshape(v, (2, 2))
)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(
    gain=gains,
    f_max=st.floats(0.1, 20.0),
    p0=st.lists(finite, min_size=2, max_size=2),
    refs=st.lists(finite, min_size=8, max_size=8),
    slope=gains,
    offset=st.lists(finite, min_size=2, max_size=2),
    mode=st.sampled_from(["none", "gp_constant", "gp_along_horizon", "gp_tabulated"]),
    formulation=st.sampled_from(["condensed", "sparse"]),
    sides=st.sampled_from([4, 8, 16, 32]),
)
def test_frequency_never_exceeds_f_max(gain, f_max, p0, refs, slope, offset, mode, formulation, sides):
    model = AffineModel(gain, slope, offset, f_max_hz=f_max)
    controller = MpcController(
        MpcConfig(rig="testrig", mode=mode, formulation=formulation, disk_sides=sides), model
    )
    for _ in range(2):
        result = controller.step(np.array(p0), np.reshape(refs, (4, 2)))
        assert result.command.frequency_hz <= f_max
        assert np.hypot(*result.command.control) <= f_max * (1 + 1e-12)
        if result.ok:
            # the plan is the solver's (feasible to its tolerance); the command above is exact
            assert np.all(np.hypot(*result.planned_controls.T) <= f_max * (1 + 1e-6) + 1e-6)
        else:
            assert result.command.is_field_off
