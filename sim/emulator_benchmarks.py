"""Benchmarks of the simulated rig (firmware emulator + physics): `bench_<name>(quick) -> dict`.

Collected by `cellbot bench` with the other benchmark modules. Figures are wall
times on this machine (shared, noisy: medians and p99 over many calls).
"""

from __future__ import annotations

import time

import numpy as np

from cellbot import protocol as p

ROLL = p.SetRolling(frequency_hz=3.0, heading_rad=0.8, amplitude=0.8)


def _stats_us(seconds: list[float]) -> dict:
    us = np.asarray(seconds) * 1e6
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "calls": len(us)}


def bench_rig_lockstep(quick: bool) -> dict:
    """The composed rig (emulator + physics, default scenario) stepped at a 10 Hz control rate, no frames."""
    from cellbot.sim.rig import SimulatedRig
    from cellbot.sim.scenario import load_default

    sim_s = 3.0 if quick else 30.0
    rig = SimulatedRig.from_scenario(load_default())
    rig.write(p.encode(ROLL, 1))
    steps, start = [], time.perf_counter()
    for k in range(round(sim_s / 0.1)):
        rig.write(p.encode(p.Heartbeat(), 2 + k))
        t0 = time.perf_counter()
        rig.step(0.1)
        steps.append(time.perf_counter() - t0)
    rig.read()
    return {"realtime_factor": sim_s / (time.perf_counter() - start), "step_0.1s": _stats_us(steps)}
