"""Figures of the real firmware, measured in simavr (`cellbot bench` collects the bench_* functions).

Each function runs the firmware ELF through the harness and returns measured
numbers; none of them asserts anything.
"""

from __future__ import annotations

import re
import subprocess
import time

import numpy as np

from cellbot import protocol as p

from .avr_firmware import CPU_HZ, AvrFirmware, firmware_elf

SPEC_BAUD = 500_000
TARGET_CPU_SHARE = 0.15


def _rolling_firmware(duration_s: float, **paths) -> tuple[AvrFirmware, p.Status]:
    """Firmware driving all six coils with a rolling field for `duration_s`; returns it and its last STATUS.

    `paths`: AvrFirmware's elf_path / harness_path, to measure another build (e.g. another synthesis rate)."""
    fw = AvrFirmware(**paths)
    fw.advance_to(0.01)
    fw.write(p.encode(p.SetRolling(frequency_hz=7.0, heading_rad=0.6, amplitude=1.0), 1))
    t, seq, statuses = 0.01, 1, []
    decoder = p.StreamDecoder()
    while t < duration_s:
        t += 0.1
        seq += 1
        fw.advance_to(t)
        fw.write(p.encode(p.Heartbeat(), seq))
        statuses += [
            x.message
            for x in decoder.feed(fw.read())
            if isinstance(x, p.Packet) and isinstance(x.message, p.Status)
        ]
    return fw, statuses[-1]


def bench_synthesis_isr(quick: bool) -> dict:
    """Synthesis interrupt cycles (simavr count + entry/RETI) and CPU share, six coils rolling."""
    return synthesis_isr_figures(0.3 if quick else 2.0)


def synthesis_isr_figures(duration_s: float, **paths) -> dict:
    """bench_synthesis_isr's figures for a run of `duration_s`, of the default build or the one at `paths`."""
    fw, status = _rolling_firmware(duration_s, **paths)
    try:
        isr = fw.stats().synthesis
        rate = fw.stats().synthesis_rate_hz
    finally:
        fw.close()
    cycles_per_tick = CPU_HZ / rate
    return {
        "rate_hz": rate,
        "cycles_mean": isr.mean,
        "cycles_max": isr.max,
        "cycles_min_field_off": isr.min,
        "cpu_share_mean": isr.mean / cycles_per_tick,
        "cpu_share_max": isr.max / cycles_per_tick,
        "cpu_share_target": TARGET_CPU_SHARE,
        "firmware_reported_permille": status.isr_load_permille,
        "simavr_permille_max": round(1000 * isr.max / cycles_per_tick),
        "ticks": isr.count,
    }


def bench_uart_rx_isr(quick: bool) -> dict:
    """Receive-interrupt cycles against one byte time at the SPEC baud (and at 1 Mbaud)."""
    fw = AvrFirmware()
    try:
        fw.advance_to(0.01)
        n = 50 if quick else 500
        for seq in range(n):
            fw.write(
                p.encode(p.SetRolling(frequency_hz=2.0, heading_rad=(0.1 * seq) % 6.0, amplitude=0.5), seq)
            )
            fw.advance_to(fw.time_s + 0.003)
            fw.read()
        rx = fw.stats().uart_rx
    finally:
        fw.close()
    byte_500k = CPU_HZ * 11 / SPEC_BAUD  # the notes' 11-bit accounting: 352 cycles
    byte_1m = CPU_HZ * 11 / 1_000_000
    return {
        "bytes": rx.count,
        "cycles_mean": rx.mean,
        "cycles_max": rx.max,
        "byte_time_cycles_500k": byte_500k,
        "byte_time_cycles_1M": byte_1m,
        "ratio_max_to_byte_500k": rx.max / byte_500k,
        "ratio_max_to_byte_1M": rx.max / byte_1m,
    }


def bench_reply_latency(quick: bool) -> dict:
    """Simulated time from a request's last byte to the end of its reply, per message (50 us resolution)."""
    fw = AvrFirmware()
    out = {}
    try:
        fw.advance_to(0.02)
        from .emulator import DEFAULT_CONFIG

        cases = {
            "HELLO": p.Hello(),
            "SET_ROLLING": p.SetRolling(frequency_hz=2.0, heading_rad=0.5, amplitude=0.5),
            "HEARTBEAT": p.Heartbeat(),
            "SET_CONFIG": DEFAULT_CONFIG,
            "STOP": p.Stop(),
        }
        repeats = 5 if quick else 30
        seq = 0
        for name, msg in cases.items():
            samples = []
            for _ in range(repeats):
                seq += 1
                frame = p.encode(msg, seq)
                fw.write(frame)
                end = fw.time_s + len(frame) * 11 / SPEC_BAUD
                got: list[p.Packet | p.ProtocolError] = []
                decoder = p.StreamDecoder()
                while not got:
                    fw.advance_to(fw.time_s + 50e-6)
                    got = [
                        x
                        for x in decoder.feed(fw.read())
                        if isinstance(x, p.Packet) and not isinstance(x.message, p.Status)
                    ]
                samples.append(fw.time_s - end)
                if name == "SET_ROLLING":  # leave ACTIVE so SET_CONFIG is accepted
                    seq += 1
                    fw.write(p.encode(p.Stop(), seq))
                fw.advance_to(fw.time_s + 0.005)
                fw.read()
            out[f"{name}_median_us"] = float(np.median(samples) * 1e6)
            out[f"{name}_p99_us"] = float(np.percentile(samples, 99) * 1e6)
    finally:
        fw.close()
    out["spec_deadline_us"] = 5000.0
    return out


def bench_flash_ram(quick: bool) -> dict:
    """Flash and static RAM of the ELF (avr-size)."""
    text = subprocess.run(
        ["avr-size", "-A", str(firmware_elf())], capture_output=True, text=True, check=True
    ).stdout
    sizes = {m.group(1): int(m.group(2)) for m in re.finditer(r"^\.(\w+)\s+(\d+)", text, re.M)}
    flash = sizes.get("text", 0) + sizes.get("data", 0)
    ram = sizes.get("data", 0) + sizes.get("bss", 0) + sizes.get("noinit", 0)
    return {
        "flash_bytes": flash,
        "flash_share": flash / 262144,
        "ram_static_bytes": ram,
        "ram_share": ram / 8192,
    }


def bench_simulation_speed(quick: bool) -> dict:
    """Simulated seconds per wall second in lockstep, six coils rolling (1 ms steps)."""
    sim_s = 0.5 if quick else 3.0
    start = time.perf_counter()
    fw, _ = _rolling_firmware(sim_s)
    fw.close()
    wall = time.perf_counter() - start
    return {"simulated_s": sim_s, "wall_s": wall, "realtime_factor": sim_s / wall}


def bench_pty_reply_latency(quick: bool) -> dict:
    """What the real-time harness adds to a reply, seen by a host on its pty (HEARTBEAT -> ACK).

    Round trip at the host minus the wire time of request and reply (11 bits a byte in simavr)
    minus the firmware's own reply latency in simulated time (bench_reply_latency): the rest is
    the harness's pacing and pty forwarding, plus this machine's scheduling. Also sends 50
    HEARTBEATs back to back and counts the ACKs (SPEC 8: every frame answered or the drop counted).
    """
    import os

    import serial

    from .avr_firmware import AvrFirmwarePty

    repeats = 200 if quick else 1000
    wire_s = (
        (len(p.encode(p.Heartbeat(), 1)) + len(p.encode(p.Ack(ack_seq=1, ack_msg_id=0x13), 1)))
        * 11
        / SPEC_BAUD
    )
    load_1min = os.getloadavg()[0]
    with AvrFirmwarePty(realtime=True, duties=False) as fw:  # never reads duties
        port = serial.Serial(fw.path, SPEC_BAUD, timeout=0)
        decoder = p.StreamDecoder()

        def acks(deadline_s: float, wanted: int) -> list:
            got: list = []
            end = time.monotonic() + deadline_s
            while len(got) < wanted and time.monotonic() < end:
                data = port.read(4096)
                if not data:
                    time.sleep(50e-6)
                    continue
                got += [
                    x.message
                    for x in decoder.feed(data)
                    if isinstance(x, p.Packet) and isinstance(x.message, p.Ack)
                ]
            return got

        time.sleep(0.3)
        port.reset_input_buffer()
        samples = []
        for seq in range(1, repeats + 1):
            frame = p.encode(p.Heartbeat(), seq)
            start = time.monotonic()
            port.write(frame)
            if acks(0.5, 1):
                samples.append(time.monotonic() - start - wire_s)
        time.sleep(0.2)
        port.reset_input_buffer()
        burst = b"".join(p.encode(p.Heartbeat(), repeats + 1 + i) for i in range(50))
        port.write(burst)
        burst_acks = len(acks(2.0, 50))
        time.sleep(0.3)
        port.write(p.encode(p.Hello(), repeats + 60))
        statuses: list[p.Status] = []
        end = time.monotonic() + 1.0
        while not statuses and time.monotonic() < end:
            statuses = [
                x.message
                for x in decoder.feed(port.read(4096))
                if isinstance(x, p.Packet) and isinstance(x.message, p.Status)
            ]
            time.sleep(0.01)
        port.close()
    samples_us = np.array(samples) * 1e6
    return {
        "answers": len(samples),
        "round_trip_minus_wire_median_us": float(np.median(samples_us)),
        "round_trip_minus_wire_p99_us": float(np.percentile(samples_us, 99)),
        "share_over_5ms": float(np.mean(samples_us > 5000.0)),
        "load_1min": load_1min,
        "burst_heartbeats": 50,
        "burst_acks": burst_acks,
        "burst_replies_dropped": getattr(statuses[-1], "replies_dropped", None) if statuses else None,
    }
