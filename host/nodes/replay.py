"""Replay: publish a recorded log back onto the bus with its original timing.

Command topics (`cmd/...`), supervisor status and vision picks/settings are skipped unless asked for:
a replay next to a live rig must never drive its coils or release its safe stop.
The log's rig name can be remapped (`cellbot/<recorded rig>/` -> `cellbot/<rig>/`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..bus.messages import FieldRequest, SupervisorStatus, VisionPick, VisionSettingsUpdate
from .recorder import read_log

# Topics that change what a live rig does: never replayed onto it unless asked for.
CONTROL_TOPICS = (
    FieldRequest.TOPIC.split("/")[0] + "/",
    SupervisorStatus.TOPIC,
    VisionPick.TOPIC,
    VisionSettingsUpdate.TOPIC,
)


@dataclass
class ReplayCounts:
    published: int = 0
    skipped: int = 0


def is_control_topic(topic: str) -> bool:
    return any(topic == t or topic.startswith(t) for t in CONTROL_TOPICS)


def replay(
    path: str | Path,
    put: Callable[[str, bytes], None],
    *,
    rig: str | None = None,
    speed: float = 1.0,
    include_commands: bool = False,
    sleep=time.sleep,
    clock=time.monotonic,
) -> ReplayCounts:
    """Publish every record of the log through `put(key, data)`; speed 0 means as fast as possible."""
    if speed < 0:
        raise ValueError(f"speed is {speed}; give 0 (as fast as possible) or a positive factor")
    counts = ReplayCounts()
    start_log_ns = start_s = None
    for record in read_log(path):
        parts = record.key.split("/", 2)
        if len(parts) < 3 or parts[0] != "cellbot":
            counts.skipped += 1
            continue
        topic = parts[2]
        if is_control_topic(topic) and not include_commands:
            counts.skipped += 1
            continue
        if start_log_ns is None:
            start_log_ns, start_s = record.log_time_ns, clock()
        if speed > 0:
            delay_s = (record.log_time_ns - start_log_ns) * 1e-9 / speed - (clock() - start_s)
            if delay_s > 0:
                sleep(delay_s)
        put(f"cellbot/{rig or parts[1]}/{topic}", record.data)
        counts.published += 1
    return counts
