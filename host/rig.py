"""The rig file: one TOML per rig, every node's section (defined in cellbot.settings) in one file.

`host/rigs/sim.toml` is the simulated rig (the default of every command);
`host/rigs/lab-example.toml` is a starting point for a real one. A section missing
from the file takes its defaults; an unknown key is an error.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .bus.config import BusConfig
from .settings import (
    CalibrationSettings,
    CameraSettings,
    ControlSettings,
    DashboardSettings,
    EstimatorSettings,
    ObstacleSettings,
    RecorderSettings,
    SafetySettings,
    SerialSettings,
    SimSettings,
    SupervisorSettings,
    VisionSettings,
    WorkspaceSettings,
)
from .settings_file import SettingsError, from_table, read_toml

RIGS_DIR = Path(__file__).resolve().parent / "rigs"
DEFAULT_RIG = RIGS_DIR / "sim.toml"


@dataclass
class RigConfig:
    name: str = "sim"
    simulated: bool = True
    bus: BusConfig = field(default_factory=BusConfig)
    serial: SerialSettings = field(default_factory=SerialSettings)
    camera: CameraSettings = field(default_factory=CameraSettings)
    vision: VisionSettings = field(default_factory=VisionSettings)
    obstacles: ObstacleSettings = field(default_factory=ObstacleSettings)
    calibration: CalibrationSettings = field(default_factory=CalibrationSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    control: ControlSettings = field(default_factory=ControlSettings)
    workspace: WorkspaceSettings = field(default_factory=WorkspaceSettings)
    safety: SafetySettings = field(default_factory=SafetySettings)
    sim: SimSettings = field(default_factory=SimSettings)
    recorder: RecorderSettings = field(default_factory=RecorderSettings)
    supervisor: SupervisorSettings = field(default_factory=SupervisorSettings)
    dashboard: DashboardSettings = field(default_factory=DashboardSettings)
    source: str = ""  # the file it came from

    def check(self) -> None:
        if not self.name.replace("-", "").replace("_", "").isalnum():
            raise ValueError("name may hold letters, digits, - and _ only (it is part of bus keys)")
        if self.supervisor.clock == "simulated" and not self.simulated:
            raise ValueError(
                'supervisor.clock = "simulated" needs a simulated rig (simulated = true); a real rig '
                'runs on the wall clock: set clock = "wall"'
            )


def load_rig(path: str | Path | None = None) -> RigConfig:
    """Load a rig file (the simulated rig when None); errors name the file and field."""
    path = Path(path) if path else DEFAULT_RIG
    table = read_toml(path)
    table.setdefault("bus", {})
    rig = from_table(RigConfig, {**table, "source": str(path)}, f"{path}:")
    rig.bus.rig = rig.name
    return rig


__all__ = ["RigConfig", "load_rig", "SettingsError", "DEFAULT_RIG"]
