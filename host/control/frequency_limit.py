"""Which field rotation limit applies: the one rule between the driver's, the rig file's and the model's.

Three limits meet on a rig (docs/safety.md, "Which frequency limit applies"):

- the driver's f_max_hz, reported in INFO after HELLO (its stored configuration; SET_CONFIG
  changes it): the driver refuses anything above it with NACK OUT_OF_RANGE, so nothing may
  exceed it;
- the rig file's [control] f_max_hz: the operator's limit for this rig (the paper's 5 Hz by
  default), never above the protocol's SET_ROLLING bound;
- a model's f_max_hz, the range its training commands covered: outside it the model is
  extrapolating, so a controller using it stays inside.

The limit in force is the smallest of those known; no limit ever raises another. `source` says
which one it is, for logs and error messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

DRIVER, RIG_FILE, MODEL = "driver", "rig file [control] f_max_hz", "model's trained range"


@dataclass(frozen=True)
class FrequencyLimit:
    hz: float
    source: str  # which limit is the smallest (the first of driver, rig file, model on a tie)

    def __str__(self) -> str:
        return f"{self.hz:g} Hz ({self.source})"


def frequency_limit(
    rig_hz: float, *, driver_hz: float | None = None, model_hz: float | None = None
) -> FrequencyLimit:
    """The field rotation limit in force: the smallest of the rig file's and, where known, the driver's
    and the model's (None: not known here)."""
    limits = [(driver_hz, DRIVER), (rig_hz, RIG_FILE), (model_hz, MODEL)]
    known = [(float(hz), source) for hz, source in limits if hz is not None]
    for hz, source in known:
        if not math.isfinite(hz) or hz <= 0:
            raise ValueError(f"{source} = {hz!r}; it must be a positive frequency in Hz")
    hz, source = min(known, key=lambda limit: limit[0])
    return FrequencyLimit(hz, source)
