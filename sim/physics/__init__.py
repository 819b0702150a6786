"""Cellbot physics: the coil duties a firmware really produces -> field -> rolling -> motion.

`CellbotPhysics` is the stateful integrator the rig composition advances in
lockstep; the pieces it chains are separate so tests can check each one.
"""

from cellbot.sim.physics.cellbot import CellbotPhysics
from cellbot.sim.physics.coil_field import COIL_AXIS, CoilField
from cellbot.sim.physics.motion import RollingMotion
from cellbot.sim.physics.reference_field import reference_duties, rolling_field
from cellbot.sim.physics.rotation import rolling_heading_and_rate, rotation_per_substep

__all__ = [
    "COIL_AXIS",
    "CellbotPhysics",
    "CoilField",
    "RollingMotion",
    "reference_duties",
    "rolling_field",
    "rolling_heading_and_rate",
    "rotation_per_substep",
]
