"""Vision core: find the dark cellbot in bright-field frames, map pixels to stage um.

Pure: takes arrays, returns values; the camera and the bus live in host/nodes.
"""

from .blobs import Blob, DarkBlobDetector
from .calibration import PixelToStage
from .tracker import CellbotTracker, Track

__all__ = ["Blob", "DarkBlobDetector", "PixelToStage", "CellbotTracker", "Track"]
