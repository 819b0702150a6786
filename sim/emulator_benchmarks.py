"""Benchmarks of the firmware emulator, the simulated rig and the pty runner: `bench_<name>(quick) -> dict`.

Collected by `cellbot bench` with the other benchmark modules. Figures are wall
times on this machine (shared, noisy: medians and p99 over many calls).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from cellbot import protocol as p
from cellbot.sim.emulator import FirmwareEmulator, phase_increment

ROLL = p.SetRolling(frequency_hz=3.0, heading_rad=0.8, amplitude=0.8)


def _stats_us(seconds: list[float]) -> dict:
    us = np.asarray(seconds) * 1e6
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "calls": len(us)}


def _per_tick_loop(driver: FirmwareEmulator, ticks: int) -> np.ndarray:
    """The alternative to the vectorised synthesis: one Python iteration per tick, as firmware code reads."""
    cfg, out, phase = driver.config, np.empty((ticks, 6)), 0
    inc = phase_increment(ROLL.frequency_hz, driver.rate_hz)
    ch, hx, hy = cfg.chirality, math.cos(ROLL.heading_rad), math.sin(ROLL.heading_rad)
    for k in range(ticks):
        phase = (phase + inc) & 0xFFFFFFFF
        phi = phase * (2 * math.pi / 2**32)
        s, c = ch * math.sin(phi) * ROLL.amplitude, math.cos(phi) * ROLL.amplitude
        b = (s * hx, s * hy, c)
        for i in range(6):
            out[k, i] = max(-1.0, min(1.0, cfg.coil_sign[i] * cfg.coil_gain[i] * b[i // 2]))
    return out


def bench_emulator_synthesis(quick: bool) -> dict:
    """Simulated seconds per wall second of a rolling field, by advance_to chunk, against a per-tick loop."""
    sim_s = 2.0 if quick else 20.0
    figures: dict[str, Any] = {}
    for chunk_s in (0.001, 0.01, 0.1):
        driver = FirmwareEmulator()
        driver.write(p.encode(ROLL, 1))
        calls, start = [], time.perf_counter()
        for k in range(1, round(sim_s / chunk_s) + 1):
            if k % round(0.1 / chunk_s) == 0:
                driver.write(p.encode(p.Heartbeat(), k))
            t0 = time.perf_counter()
            driver.advance_to(k * chunk_s)
            calls.append(time.perf_counter() - t0)
        wall = time.perf_counter() - start
        figures[f"chunk_{chunk_s * 1e3:g}ms"] = {"realtime_factor": sim_s / wall, **_stats_us(calls)}
    driver = FirmwareEmulator()
    ticks = driver.rate_hz // (10 if quick else 1)
    t0 = time.perf_counter()
    _per_tick_loop(driver, ticks)
    loop_s = time.perf_counter() - t0
    driver.write(p.encode(ROLL, 1))
    t0 = time.perf_counter()
    driver.advance_to(ticks / driver.rate_hz)
    vector_s = time.perf_counter() - t0
    figures["per_tick_loop_realtime_factor"] = ticks / driver.rate_hz / loop_s
    figures["vectorised_over_loop_speedup"] = loop_s / vector_s
    return figures


def bench_emulator_reply(quick: bool) -> dict:
    """In-process time from a host frame written to its answer read (SPEC allows 5 ms on the wire)."""
    driver = FirmwareEmulator()
    frames = {
        "hello": p.encode(p.Hello(), 1),
        "set_rolling": p.encode(ROLL, 2),
        "heartbeat": p.encode(p.Heartbeat(), 3),
    }
    figures: dict[str, Any] = {}
    for name, frame in frames.items():
        times = []
        for _ in range(200 if quick else 2000):
            t0 = time.perf_counter()
            driver.write(frame)
            driver.read()
            times.append(time.perf_counter() - t0)
        figures[name] = _stats_us(times)
    return figures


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


def bench_pty_round_trip(quick: bool) -> dict:
    """HELLO -> INFO through the pty with pyserial, real-time runner, with and without full camera frames."""
    import serial

    from cellbot.sim.rig import RealTimeRunner, SimulatedRig
    from cellbot.sim.scenario import load_default

    figures: dict[str, Any] = {}
    for name, on_frame in (("camera_off", None), ("camera_full_frames_10fps", lambda frame, t_ns: None)):
        rig = SimulatedRig.from_scenario(load_default())
        times = []
        with RealTimeRunner(rig, frame_period_s=0.1, on_frame=on_frame) as runner:
            with serial.Serial(runner.path, 500000, timeout=0.5) as port:
                decoder = p.StreamDecoder()
                for k in range(50 if quick else 300):
                    port.reset_input_buffer()
                    t0 = time.perf_counter()
                    port.write(p.encode(p.Hello(), k))
                    while not any(
                        isinstance(i, p.Packet) and isinstance(i.message, p.Info)
                        for i in decoder.feed(port.read(port.in_waiting or 1))
                    ):
                        if time.perf_counter() - t0 > 1.0:
                            break
                    times.append(time.perf_counter() - t0)
                    time.sleep(0.01)
        figures[name] = {**_stats_us(times), "over_5ms": int(sum(t > 5e-3 for t in times))}
        rig.close()
    return figures
