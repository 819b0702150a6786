"""Synthetic recordings with a known actuation map, and the real lab fixture."""

from pathlib import Path

import numpy as np
import pytest

from cellbot.learning import Dataset, import_legacy

LAB_FILE = Path(__file__).resolve().parents[1] / "data" / "lab_circular_2400.npy"


def rotation(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def known_map(rotation_rad: float, gains: tuple[float, float], handedness: int) -> np.ndarray:
    """G = Rot(rotation) diag(gains) diag(1, handedness), the calibration's parametrisation."""
    return rotation(rotation_rad) @ np.diag(gains) @ np.diag([1.0, handedness])


def circular_run(
    gain_matrix,
    drift=(0.0, 0.0),
    *,
    frequencies=(1, 2, 3, 4, 5),
    steps=160,
    cycles=1,
    noise=0.0,
    lag_frames=0,
    disturbance=None,
    seed=0,
    frame_s=0.1,
) -> Dataset:
    """A circular-training run: heading sweeps 0..2 pi `cycles` times per frequency.

    velocity[k] = G u[k - lag_frames] + drift + disturbance(u) + noise; positions integrate it.
    """
    rng = np.random.default_rng(seed)
    heading = np.tile(np.arange(steps) * 2 * np.pi / steps, cycles * len(frequencies))
    frequency = np.repeat(np.asarray(frequencies, float), steps * cycles)
    u = frequency[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    cause = np.concatenate([np.repeat(u[:1], lag_frames, axis=0), u[: len(u) - lag_frames]])
    velocity = cause @ np.asarray(gain_matrix).T + np.asarray(drift)
    if disturbance is not None:
        velocity = velocity + disturbance(cause)
    velocity = velocity + noise * rng.standard_normal(velocity.shape)
    time_s = np.arange(len(u)) * frame_s
    position = np.cumsum(velocity * frame_s, axis=0)
    return Dataset.from_arrays(
        time_s,
        position,
        frequency,
        heading,
        velocity,
        position_unit="um",
        metadata={"rig": "synthetic", "sources": [f"synthetic-{seed}"]},
    )


def heading_bias(u: np.ndarray) -> np.ndarray:
    """A smooth heading- and frequency-dependent disturbance (um/s), like a tilted dish."""
    f = np.hypot(u[:, 0], u[:, 1])
    h = np.arctan2(u[:, 1], u[:, 0])
    return np.column_stack([6 * np.sin(2 * h) * f / 5, 4 * np.cos(3 * h) + 0.5 * f])


@pytest.fixture(scope="session")
def lab_dataset() -> Dataset:
    return import_legacy(LAB_FILE, rig="lab")
