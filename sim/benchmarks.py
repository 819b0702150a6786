"""Simulator benchmarks: `bench_<name>(quick) -> dict` of measured figures, collected by `cellbot bench`.

Physics and camera figures run the parts alone, fed with the reference rolling
field at the firmware's 10 kHz duty rate, so they measure this code and not a
firmware back end.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from cellbot.sim.camera import MicroscopeRenderer
from cellbot.sim.physics import CellbotPhysics, reference_duties
from cellbot.sim.scenario import Scenario

DUTY_RATE_HZ = 10_000
ROI_PX = 256


def _duty_stream(duration_s: float):
    t = np.arange(round(duration_s * DUTY_RATE_HZ) + 1) / DUTY_RATE_HZ
    return t, reference_duties(t, 3.0, 0.8, 0.8)


def _lockstep(scenario: Scenario, duration_s: float, chunk_s: float, frame_roi=None, frames: bool = False):
    """Advance physics over `duration_s` in `chunk_s` pieces, rendering a frame at the camera rate if asked.

    Returns (wall seconds, per-advance wall times in s, per-frame wall times in s).
    """
    physics = CellbotPhysics(scenario)
    renderer = MicroscopeRenderer(scenario) if frames else None
    t, duties = _duty_stream(duration_s)
    per_chunk = round(chunk_s * DUTY_RATE_HZ)
    frame_every = max(1, round(1.0 / scenario.camera.frame_rate_hz / chunk_s))
    advance_times, frame_times = [], []
    start = time.perf_counter()
    for k in range(round(duration_s / chunk_s)):
        inside = slice(per_chunk * k + (k > 0), per_chunk * (k + 1) + 1)
        tick = time.perf_counter()
        physics.advance((k + 1) * chunk_s, t[inside], duties[inside])
        advance_times.append(time.perf_counter() - tick)
        if renderer is not None and (k + 1) % frame_every == 0:
            tick = time.perf_counter()
            roi = None
            if frame_roi:
                x, y = renderer.stage_to_pixel(physics.position_um).astype(int) - frame_roi // 2
                roi = (
                    int(np.clip(x, 0, scenario.camera.width_px - frame_roi)),
                    int(np.clip(y, 0, scenario.camera.height_px - frame_roi)),
                    frame_roi,
                    frame_roi,
                )
            renderer.render(physics.position_um, roi=roi)
            frame_times.append(time.perf_counter() - tick)
    return time.perf_counter() - start, np.array(advance_times), np.array(frame_times)


def _us(seconds: np.ndarray) -> dict:
    return {"median_us": float(np.median(seconds) * 1e6), "p99_us": float(np.percentile(seconds, 99) * 1e6)}


def bench_lockstep_with_frames(quick: bool) -> dict:
    """Physics in 10 ms pieces plus a frame at the camera rate: no frames, ROI frames, full frames."""
    scenario = Scenario()
    duration_s = 2.0 if quick else 10.0
    figures: dict[str, Any] = {
        "frame_rate_hz": scenario.camera.frame_rate_hz,
        "roi_px": ROI_PX,
        "simulated_s": duration_s,
        "frame_px": [scenario.camera.width_px, scenario.camera.height_px],
    }
    runs: dict[str, dict[str, Any]] = {
        "no_frames": dict(frames=False),
        "roi_frames": dict(frames=True, frame_roi=ROI_PX),
        "full_frames": dict(frames=True),
    }
    for name, options in runs.items():
        wall_s, _, frame_times = _lockstep(scenario, duration_s, 0.01, **options)
        figures[name] = {
            "times_real_time": duration_s / wall_s,
            "substeps_per_s": duration_s / scenario.physics.substep_s / wall_s,
        }
        if len(frame_times):
            figures[name]["render"] = _us(frame_times)
    figures["full_over_roi_wall_ratio"] = (
        figures["roi_frames"]["times_real_time"] / figures["full_frames"]["times_real_time"]
    )
    return figures
