"""Import the lab's legacy 7-column circular-training recordings (.npy).

Columns: frame_dt [s], px, py [px, image y down], vx, vy [px/s, image y down],
alpha [rad, the lab firmware's heading], freq [Hz]. Time is the cumulative sum of
frame_dt. The result is in the stage convention (x right, y up): y of position
and velocity is negated. With `um_per_px` the units become um and um/s,
otherwise they stay px and px/s. The file's own velocity columns (a backward
difference over 15 frames, so they lag) are kept unless a velocity estimator is
given to recompute them from the positions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError
from .dataset import Dataset
from .velocity import SavitzkyGolayVelocity

COLUMNS = ("frame_dt", "px", "py", "vx", "vy", "alpha", "freq")


def import_legacy(
    path: str | Path,
    *,
    um_per_px: float | None = None,
    rig: str = "",
    velocity_estimator: SavitzkyGolayVelocity | None = None,
    drop_nan: bool = False,
) -> Dataset:
    """Read a legacy recording into a Dataset; errors name the file and the fix."""
    try:
        table = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"{path}: not a numpy .npy array ({exc})") from None
    if isinstance(table, np.lib.npyio.NpzFile):
        table.close()
        raise DataError(
            f"{path}: is a .npz archive (a cellbot dataset or run log?), not a legacy 7-column .npy "
            "recording; use it as it is with `cellbot learn fit`"
        )
    if table.ndim != 2 or table.shape[1] != len(COLUMNS):
        raise DataError(
            f"{path}: expected a 2-D array with {len(COLUMNS)} columns ({', '.join(COLUMNS)}), "
            f"got shape {table.shape}"
        )
    if len(table) == 0:
        raise DataError(f"{path}: the recording has no rows")
    if not np.issubdtype(table.dtype, np.number):
        raise DataError(f"{path}: expected numbers, got dtype {table.dtype}")
    table = table.astype(float)
    bad = ~np.isfinite(table).all(axis=1)
    if bad.any():
        if not drop_nan:
            columns = sorted({COLUMNS[c] for c in np.flatnonzero(~np.isfinite(table[bad]).all(axis=0))})
            raise DataError(
                f"{path}: {bad.sum()} rows contain NaN or inf (first rows {np.flatnonzero(bad)[:5].tolist()}, "
                f"columns {columns}); pass --drop-nan to skip them"
            )
        table = table[~bad]
    if um_per_px is not None and not um_per_px > 0:
        raise DataError(f"--um-per-px must be > 0 (got {um_per_px})")
    frame_dt = table[:, 0]
    if np.any(frame_dt <= 0):
        raise DataError(
            f"{path}: column frame_dt has values <= 0 (rows {np.flatnonzero(frame_dt <= 0)[:5].tolist()}); "
            "it must be the time since the previous frame"
        )
    scale = um_per_px or 1.0
    flip = np.array([1.0, -1.0])
    metadata = {
        "rig": rig,
        "sources": [Path(path).name],
        "imported_from": "legacy 7-column recording (image y down; y negated on import)",
        "um_per_px": um_per_px,
        "velocity_source": "recomputed from positions" if velocity_estimator else "file columns vx, vy",
    }
    dataset = Dataset.from_arrays(
        time_s=np.cumsum(frame_dt) - frame_dt[0],
        position=table[:, 1:3] * flip * scale,
        frequency_hz=table[:, 6],
        heading_rad=table[:, 5],
        velocity=table[:, 3:5] * flip * scale,
        position_unit="um" if um_per_px else "px",
        metadata=metadata,
    )
    if velocity_estimator is not None:
        dataset = dataset.with_velocity(velocity_estimator.estimate(dataset))
    return dataset
