"""Model predictive control of a cellbot: the tracking QP, references and tracking metrics.

Pure core: values in, values out; no bus, serial port or camera.
"""

from .command import FieldCommand
from .config import MpcConfig
from .controller import ActuationModel, MpcController, StepResult
from .frequency_disk import FrequencyDisk

__all__ = ["ActuationModel", "FieldCommand", "FrequencyDisk", "MpcConfig", "MpcController", "StepResult"]
