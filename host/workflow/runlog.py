"""One experiment run, period by period: what was measured, commanded and wanted.

A run log is what `cellbot collect` and `cellbot track` write and what
`cellbot report` and iterative training read. It is saved as the learning
package's open container (.npz of plain arrays + a JSON header, no pickle),
and saved again every `checkpoint_every` periods so a crash loses little.

The `recentring` column marks periods a closed-loop re-centring phase
commanded during circular training (recentring.py). It was added within
version 1: a log without it has no such periods, and a reader that does not
know it sees those periods as ordinary (command, velocity) samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from ..learning.archive import read_archive, write_archive
from ..learning.dataset import Dataset

FORMAT = "cellbot-run"
VERSION = 1
COLUMNS = {
    "time_s": 1,
    "position_um": 2,
    "velocity_um_s": 2,
    "found": 1,
    "true_position_um": 2,
    "frequency_hz": 1,
    "heading_rad": 1,
    "amplitude": 1,
    "reference_um": 2,
    "recentring": 1,
}
OPTIONAL_COLUMNS = {"recentring": 0.0}  # columns added within the version: their value in older logs


@dataclass
class RunLog:
    """Rows appended once per control period; `metadata` says what the run was."""

    metadata: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None
    checkpoint_every: int = 50
    _rows: dict[str, list] = field(default_factory=lambda: {k: [] for k in COLUMNS})

    def append(self, obs, command, reference_um=None, *, recentring: bool = False) -> None:
        """One period: the observation it started with, the command then applied, what it aimed at."""
        row = {
            "time_s": obs.t_s,
            "position_um": obs.position_um,
            "velocity_um_s": obs.velocity_um_s,
            "found": float(obs.found),
            "true_position_um": obs.true_position_um,
            "frequency_hz": 0.0 if command.is_field_off else command.frequency_hz,
            "heading_rad": command.heading_rad,
            "amplitude": command.amplitude,
            "reference_um": (math.nan, math.nan) if reference_um is None else reference_um,
            "recentring": float(recentring),
        }
        for key, value in row.items():
            self._rows[key].append(value)
        if self.path is not None and len(self) % self.checkpoint_every == 0:
            self.save(self.path)

    def since(self, period: int) -> RunLog:
        """The periods from `period` on (a run's second lap, say) as a run log of their own, not saved."""
        return RunLog(metadata=dict(self.metadata), _rows={k: v[period:] for k, v in self._rows.items()})

    def __len__(self) -> int:
        return len(self._rows["time_s"])

    def array(self, key: str) -> np.ndarray:
        values = np.asarray(self._rows[key], dtype=float)
        return values.reshape(len(self), COLUMNS[key]) if COLUMNS[key] > 1 else values.reshape(len(self))

    @property
    def control_u(self) -> np.ndarray:
        f = self.array("frequency_hz")
        h = self.array("heading_rad")
        return np.column_stack([f * np.cos(h), f * np.sin(h)])

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        write_archive(tmp, FORMAT, VERSION, {"metadata": self.metadata}, {k: self.array(k) for k in COLUMNS})
        tmp.replace(path)  # atomic: a crash mid-write leaves the previous checkpoint

    @classmethod
    def load(cls, path: str | Path) -> RunLog:
        header, arrays = read_archive(path, FORMAT, VERSION, "record the run again with this cellbot")
        log = cls(metadata=header.get("metadata", {}))
        for key, width in COLUMNS.items():
            if key not in arrays and key in OPTIONAL_COLUMNS:
                arrays[key] = np.full(len(arrays.get("time_s", ())), OPTIONAL_COLUMNS[key])
            if key not in arrays:
                raise DataError(f"{path}: run log has no {key!r} column (damaged?); record the run again")
            values = arrays[key]
            if len(values) != len(arrays["time_s"]):
                raise DataError(
                    f"{path}: run log's {key!r} column has {len(values)} rows, its time_s {len(arrays['time_s'])}"
                    " (damaged?); record the run again"
                )
            log._rows[key] = [tuple(v) for v in values] if width > 1 else list(values)
        return log

    def to_dataset(self, min_segment: int = 5, *, with_recentring: bool = True) -> Dataset:
        """The periods where the cellbot was seen, as learning samples.

        Velocity is each period's displacement / dt, paired with the command
        applied during that period: a tracking controller changes its command
        every period, and any smoothing across periods would mix the motion of
        several commands (Brownian motion makes it noisy instead; the GP learns
        that noise). A lost stretch splits the recording; pieces shorter than
        `min_segment` periods are left out, and so is each piece's last period (5: a camera that drops
        one frame in ten still leaves nine samples in ten).

        Re-centring periods (circular training's closed-loop phases) are kept: they are valid
        (command, velocity) samples, and they lie where a controller fighting the same flow will
        command (the demo's strong_flow scenario: held-out model error ~40 % lower with them).
        `with_recentring=False` leaves them out, for the sweep design alone (balanced headings at
        integer frequencies, as in the paper); the period after each re-centring stretch then
        goes too, since the actuation lag carries the re-centring command into it.
        """
        seen = _long_runs(self.array("found") > 0, min_segment)
        index = np.flatnonzero(seen)
        index = index[np.isin(index + 1, index)]  # the next period's position is needed too
        if not with_recentring:
            recentring = self.array("recentring") > 0
            after = np.concatenate([[False], recentring[:-1]])
            index = index[~(recentring | after)[index]]
        time_s, position = self.array("time_s"), self.array("position_um")
        velocity = (position[index + 1] - position[index]) / np.diff(time_s)[index, None]
        return Dataset.from_arrays(
            time_s[index],
            position[index],
            self.array("frequency_hz")[index],
            self.array("heading_rad")[index],
            velocity,
            segment=_segments(index),
            metadata={"rig": self.metadata.get("rig", ""), "sources": [self.metadata.get("name", "run")]},
        )


def _long_runs(mask: np.ndarray, min_length: int) -> np.ndarray:
    """`mask` with its runs of True shorter than min_length cleared."""
    out = mask.copy()
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    for start, end in zip(edges[::2], edges[1::2]):
        if end - start < min_length:
            out[start:end] = False
    return out


def _segments(index: np.ndarray) -> np.ndarray:
    """Segment ids of the kept rows: a gap breaks the recording in two."""
    breaks = np.ones(len(index), dtype=bool)
    breaks[1:] = np.diff(index) != 1
    return np.cumsum(breaks) - 1
