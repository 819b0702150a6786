"""Recorded samples of commands and motion, in one open, versioned file format.

A `Dataset` holds n samples, one per camera frame:

- `time_s` (n,): monotonic time within each segment, s
- `position` (n, 2): stage position (x right, y up), in `position_unit`
- `frequency_hz` (n,), `heading_rad` (n,): the command in effect (coil frame)
- `velocity` (n, 2): measured stage velocity, in `velocity_unit`
- `segment` (n,): integer id of the contiguous recording a sample belongs to
  (time and positions are only comparable within one segment)
- `metadata`: JSON-able dict (rig, sources, scale, notes)

Build one with `Dataset.from_arrays(...)`, combine runs with `merge`, keep part
with `subset`, and store it with `save` / `Dataset.load`. The file is a numpy
`.npz` of plain arrays plus a JSON header string (`format`, `version`, units,
metadata); it loads with `allow_pickle=False`, so it is safe to open from anyone.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from .archive import read_archive, write_archive

FORMAT = "cellbot-dataset"
VERSION = 1
_ARRAYS = ("time_s", "position", "frequency_hz", "heading_rad", "velocity", "segment")


@dataclass(frozen=True, eq=False)
class Dataset:
    """Samples of (time, position, command, velocity); validated on construction."""

    time_s: np.ndarray
    position: np.ndarray
    frequency_hz: np.ndarray
    heading_rad: np.ndarray
    velocity: np.ndarray
    segment: np.ndarray
    position_unit: str = "um"
    velocity_unit: str = "um/s"
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.time_s)
        shapes = {
            "time_s": (n,),
            "position": (n, 2),
            "frequency_hz": (n,),
            "heading_rad": (n,),
            "velocity": (n, 2),
            "segment": (n,),
        }
        for name, shape in shapes.items():
            value = getattr(self, name)
            if value.shape != shape:
                raise DataError(
                    f"field {name} has shape {value.shape}, expected {shape} "
                    f"(one row per sample, {n} samples)"
                )
            if name != "segment" and not np.all(np.isfinite(value)):
                rows = np.flatnonzero(~np.isfinite(value.reshape(n, -1)).all(axis=1))
                raise DataError(
                    f"field {name} has NaN or infinite values in {len(rows)} rows "
                    f"(first: {rows[:5].tolist()}); drop those samples first"
                )
        if np.any(self.frequency_hz < 0):
            raise DataError("field frequency_hz has negative values; frequencies are >= 0 Hz")
        if self.velocity_unit != f"{self.position_unit}/s":
            raise DataError(
                f"velocity_unit {self.velocity_unit!r} does not match position_unit "
                f"{self.position_unit!r}; expected {self.position_unit}/s"
            )

    @classmethod
    def from_arrays(
        cls,
        time_s,
        position,
        frequency_hz,
        heading_rad,
        velocity,
        *,
        segment=None,
        position_unit: str = "um",
        metadata: dict[str, Any] | None = None,
    ) -> Dataset:
        """Build a dataset from array-likes; `segment` defaults to one recording."""
        time_s = np.asarray(time_s, dtype=float)
        seg = (
            np.zeros(len(time_s), dtype=np.int64) if segment is None else np.asarray(segment, dtype=np.int64)
        )
        return cls(
            time_s=time_s,
            position=np.asarray(position, dtype=float),
            frequency_hz=np.asarray(frequency_hz, dtype=float),
            heading_rad=np.asarray(heading_rad, dtype=float),
            velocity=np.asarray(velocity, dtype=float),
            segment=seg,
            position_unit=position_unit,
            velocity_unit=f"{position_unit}/s",
            metadata=dict(metadata or {}),
        )

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def command(self) -> np.ndarray:
        """(n, 2) command vectors u = f [cos heading, sin heading]."""
        return self.frequency_hz[:, None] * np.column_stack(
            [np.cos(self.heading_rad), np.sin(self.heading_rad)]
        )

    def subset(self, keep: np.ndarray) -> Dataset:
        """Samples where `keep` (bool mask) holds; a gap starts a new segment."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (len(self),):
            raise DataError(f"subset mask has shape {keep.shape}, expected ({len(self)},)")
        index = np.flatnonzero(keep)
        new_run = np.ones(len(index), dtype=bool)
        new_run[1:] = (np.diff(index) != 1) | (np.diff(self.segment[index]) != 0)
        return self._with_rows(index, np.cumsum(new_run) - 1)

    def merge(self, other: Dataset) -> Dataset:
        """Both datasets' samples; `other`'s segments stay separate from ours."""
        if other.position_unit != self.position_unit:
            raise DataError(
                f"cannot merge datasets in {self.position_unit} and {other.position_unit}; "
                "import both with the same scale (--um-per-px)"
            )
        offset = (self.segment.max() + 1) if len(self) else 0
        sources = _sources(self) + [s for s in _sources(other) if s not in _sources(self)]
        metadata = {**other.metadata, **self.metadata, "sources": sources}
        arrays: dict[str, Any] = {
            a: np.concatenate([getattr(self, a), getattr(other, a) + (offset if a == "segment" else 0)])
            for a in _ARRAYS
        }
        return Dataset(
            **arrays,
            position_unit=self.position_unit,
            velocity_unit=self.velocity_unit,
            metadata=metadata,
        )

    def with_velocity(self, velocity: np.ndarray) -> Dataset:
        """The same samples with another velocity estimate."""
        return replace(self, velocity=np.asarray(velocity, dtype=float))

    def _with_rows(self, index: np.ndarray, segment: np.ndarray) -> Dataset:
        rows = {a: getattr(self, a)[index] for a in _ARRAYS if a != "segment"}
        return replace(self, **rows, segment=segment.astype(np.int64), metadata=dict(self.metadata))

    def save(self, path: str | Path) -> None:
        """Write an .npz (plain arrays + JSON header); the path is used as given."""
        header = {
            "position_unit": self.position_unit,
            "velocity_unit": self.velocity_unit,
            "metadata": self.metadata,
        }
        write_archive(path, FORMAT, VERSION, header, {a: getattr(self, a) for a in _ARRAYS})

    @classmethod
    def load(cls, path: str | Path) -> Dataset:
        """Read a file written by `save`; errors name the file and the fix."""
        header, arrays = read_archive(path, FORMAT, VERSION, "re-import or re-record it with this cellbot")
        missing = [a for a in _ARRAYS if a not in arrays]
        if missing:
            raise DataError(f"{path}: dataset is missing arrays {missing}; re-import or re-record it")
        try:
            return cls(
                **{a: arrays[a] for a in _ARRAYS},
                position_unit=str(header.get("position_unit")),
                velocity_unit=str(header.get("velocity_unit")),
                metadata=header.get("metadata", {}),
            )
        except DataError as exc:
            raise DataError(f"{path}: {exc}") from None


def _sources(dataset: Dataset) -> list[str]:
    return list(dataset.metadata.get("sources", []))
