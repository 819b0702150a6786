"""Learning: datasets, velocity estimation, actuation calibration, GP disturbance model.

The data-driven half of the method: from recorded (command, motion) samples,
learn v = gain_matrix @ u + disturbance(u) with u = f [cos heading, sin heading],
the disturbance a per-axis Gaussian process with the paper's kernel. Pure
numerical code: no bus, serial port or camera.
"""

from ..errors import DataError
from .calibration import ActuationCalibration
from .dataset import Dataset
from .evaluation import cross_validate, evaluate, sweep_cycles
from .gaussian_process import BinnedGaussianProcess
from .iterative import novel_samples, refine
from .lag import align_commands, estimate_lag
from .legacy import import_legacy
from .model import CellbotModel
from .velocity import SavitzkyGolayVelocity

__all__ = [
    "ActuationCalibration",
    "BinnedGaussianProcess",
    "CellbotModel",
    "DataError",
    "Dataset",
    "SavitzkyGolayVelocity",
    "align_commands",
    "cross_validate",
    "estimate_lag",
    "evaluate",
    "import_legacy",
    "novel_samples",
    "refine",
    "sweep_cycles",
]
