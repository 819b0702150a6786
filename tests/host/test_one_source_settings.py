"""Each setting is defined once (cellbot.settings): the cores' configurations read its default and bounds.

A core that wrote a default or a bound of its own, beside the rig file's, would let the two drift apart;
these tests fail when one does.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import textwrap

import pytest

from cellbot.control.config import MpcConfig
from cellbot.dashboard.frame_stream import FrameEncoder
from cellbot.dashboard.live_state import LiveState
from cellbot.estimation import StateEstimator
from cellbot.settings import (
    CalibrationSettings,
    ControlSettings,
    DashboardSettings,
    DetectorSettings,
    EstimatorSettings,
    ObstacleSettings,
    VisionSettings,
)
from cellbot.settings_file import BOUNDS
from cellbot.vision.blobs import DarkBlobDetector
from cellbot.vision.calibration import PixelToStage
from cellbot.vision.obstacles import ObstacleFinder
from cellbot.vision.tracker import CellbotTracker

# (a core's configuration, the rig file section it shares settings with, how to build it with one setting)
CORES = [
    (MpcConfig, ControlSettings, lambda **kw: MpcConfig(rig="testrig", **kw)),
    (StateEstimator.__init__, EstimatorSettings, lambda **kw: StateEstimator(**kw)),
    (DarkBlobDetector.__init__, DetectorSettings, lambda **kw: DarkBlobDetector(**kw)),
    (CellbotTracker.__init__, VisionSettings, lambda **kw: CellbotTracker(DarkBlobDetector(), **kw)),
    (ObstacleFinder.__init__, ObstacleSettings, lambda **kw: ObstacleFinder(PixelToStage(), **kw)),
]
IDS = ["MpcConfig", "StateEstimator", "DarkBlobDetector", "CellbotTracker", "ObstacleFinder"]
# Defaults only: (a core's configuration, the section, its names for the section's settings where they differ)
DEFAULTS_ONLY = [
    (PixelToStage.__init__, CalibrationSettings, {"rotation_rad": "rotation_deg"}),
    (FrameEncoder.__init__, DashboardSettings, {"width_px": "stream_width_px"}),
    (LiveState.__init__, DashboardSettings, {}),
]


def _shared_defaults(core) -> dict[str, ast.expr]:
    """The default expressions a core writes for its settings (dataclass fields or keyword defaults)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(core)))
    node = tree.body[0]
    if isinstance(node, ast.ClassDef):
        return {
            s.target.id: s.value
            for s in node.body
            if isinstance(s, ast.AnnAssign) and isinstance(s.target, ast.Name) and s.value is not None
        }
    args = node.args
    return {a.arg: d for a, d in zip(args.kwonlyargs, args.kw_defaults) if d is not None}


def _reads_the_definition(expr: ast.expr) -> bool:
    """same_as(Section, "name"), default_of(Section, "name"), or a field(default=default_of(...))."""
    calls = [n for n in ast.walk(expr) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)]
    return any(c.func.id in ("same_as", "default_of") for c in calls)


@pytest.mark.parametrize(
    "core, section, aliases",
    [(core, section, {}) for core, section, _ in CORES] + DEFAULTS_ONLY,
    ids=IDS + [core.__qualname__ for core, _, _ in DEFAULTS_ONLY],
)
def test_a_core_writes_no_default_of_a_rig_file_setting_itself(core, section, aliases):
    names = {f.name for f in dataclasses.fields(section)}
    defaults = {aliases.get(name, name): value for name, value in _shared_defaults(core).items()}
    shared = names & set(defaults)
    assert shared, f"{core.__qualname__} shares no setting with {section.__name__}"
    copied = sorted(name for name in shared if not _reads_the_definition(defaults[name]))
    assert copied == [], f"{core.__qualname__} defines its own default of {copied}: read {section.__name__}'s"


@pytest.mark.parametrize("core, section, build", CORES, ids=IDS)
def test_a_core_has_the_definitions_defaults(core, section, build):
    built = build()
    for f in dataclasses.fields(section):
        if hasattr(built, f.name) and f.name not in ("q", "r"):  # MpcConfig's weights become matrices
            assert getattr(built, f.name) == getattr(section(), f.name), f.name


def _outside(f: dataclasses.Field) -> list:
    """Values just outside the setting's bounds (and a non-integer for an integer setting)."""
    meta = f.metadata
    values = []
    if meta.get("minimum") is not None:
        values.append(meta["minimum"] - 1)
    if meta.get("above") is not None:
        values.append(meta["above"])
    if meta.get("maximum") is not None:
        values.append(meta["maximum"] + 1)
    if meta.get("choices") is not None:
        values.append("not one of them")
    if isinstance(f.default, int) and not isinstance(f.default, bool):
        values.append(f.default + 0.5)
    elif isinstance(f.default, float):
        values.append(math.nan)
    return values


@pytest.mark.parametrize("core, section, build", CORES, ids=IDS)
def test_a_core_refuses_what_the_definition_bounds_refuse(core, section, build):
    shared = set(inspect.signature(core).parameters) & {f.name for f in dataclasses.fields(section)}
    checked = 0
    for f in dataclasses.fields(section):
        if f.name not in shared or not any(f.metadata.get(k) is not None for k in BOUNDS):
            continue
        for value in _outside(f):
            with pytest.raises(ValueError, match=f.name):
                build(**{f.name: value})
            checked += 1
    assert checked, f"no bounded setting of {section.__name__} reaches {core.__qualname__}"


def test_mpc_config_f_max_is_the_rig_files():
    assert MpcConfig(rig="testrig").f_max_hz == ControlSettings().f_max_hz
    field = {f.name: f for f in dataclasses.fields(MpcConfig)}["f_max_hz"]
    assert field.metadata == {f.name: f for f in dataclasses.fields(ControlSettings)}["f_max_hz"].metadata
