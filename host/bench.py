"""The benchmark suite behind `cellbot bench`: which measurements make it up, run in one process.

The measuring code lives beside what it measures (`bench_<name>(quick) -> dict` in each
package's benchmarks module); this module only lists those functions, picks each one's
headline figures with its target, runs them one after the other and reports a table or JSON. Nothing is asserted: a figure that
misses its target is printed as such, and a benchmark that cannot run here (a module or
tool missing, a failure) becomes a skipped row with the reason, never a crashed run.
It is a composition root, like the CLI's sim and demo commands: it runs the simulator's
benchmarks beside the host's.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.metadata
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FORMAT, VERSION = "cellbot-bench", 1
PACKAGES = (
    "cellbot",
    "numpy",
    "scipy",
    "scikit-learn",
    "piqp",
    "osqp",
    "opencv-python-headless",
    "eclipse-zenoh",
    "pyserial",
)


@dataclass(frozen=True)
class Figure:
    """One headline row: a value in a benchmark's result (`key`, "/" into nested dicts), its target, a ratio.

    limit / limit_key: the value should stay at or under this number, or under the value at
    limit_key (element-wise for lists). ratio: key of "alternative / ours" measured in the same run.
    """

    label: str
    key: str
    target: str = ""
    limit: float | None = None
    limit_key: str = ""
    ratio: str = ""
    ratio_label: str = ""


@dataclass(frozen=True)
class Benchmark:
    """One benchmark function of the suite; `quick_skip` says why --quick leaves it out (empty: it runs)."""

    name: str
    title: str
    function: str  # "module:function"
    figures: tuple[Figure, ...]
    quick_skip: str = ""


def _step_figures(n: int, limit: float | None) -> tuple[Figure, ...]:
    target = f"<= {limit:g} us" if limit else ""
    return (
        Figure(
            f"N = {n}: PIQP step median",
            f"n{n}_piqp_condensed_median_us",
            target,
            limit,
            ratio=f"n{n}_osqp_over_piqp_median",
            ratio_label="OSQP at matched accuracy / PIQP",
        ),
        Figure(f"N = {n}: PIQP step p99", f"n{n}_piqp_condensed_p99_us"),
        Figure(f"N = {n}: OSQP step median (eps as accurate as PIQP)", f"n{n}_osqp_condensed_median_us"),
        Figure(f"N = {n}: OSQP eps matched to PIQP's error", f"n{n}_osqp_eps"),
    )


SUITE: tuple[Benchmark, ...] = (
    Benchmark(
        "controller_step",
        "Controller step (GP mean + QP + encoding), PIQP vs OSQP",
        "cellbot.control.benchmarks:bench_controller_step",
        _step_figures(4, 60.0) + _step_figures(50, None),
    ),
    Benchmark(
        "shipped_controller_step",
        "Controller step of every mode and of the shipped default (the sim rig "
        "file's mode), real GP fitted on the lab recording",
        "cellbot.workflow.benchmarks:bench_shipped_controller_step",
        (
            Figure("default mode's step median", "default_median_us", "<= 1000 us", 1000.0),
            Figure("default mode's step p99", "default_p99_us"),
            Figure("naive (none) median", "none_median_us"),
            Figure("gp_constant median", "gp_constant_median_us"),
            Figure(
                "gp_along_horizon median",
                "gp_along_horizon_median_us",
                ratio="gp_along_horizon_over_gp_constant_median",
                ratio_label="along horizon / constant",
            ),
            Figure(
                "gp_tabulated median",
                "gp_tabulated_median_us",
                "<= 1000 us",
                1000.0,
                ratio="gp_tabulated_over_gp_constant_median",
                ratio_label="tabulated / constant",
            ),
            Figure("gp_tabulated p99", "gp_tabulated_p99_us"),
        ),
    ),
    Benchmark(
        "constrained_step",
        "Controller step with 10 keep-out circles (chance constraints) and path following",
        "cellbot.control.benchmarks:bench_constrained_and_contouring_step",
        (
            Figure("tracking MPC step median", "tracking_median_us"),
            Figure(
                "constrained step median, 10 obstacles",
                "constrained_median_us",
                ratio="constrained_over_tracking_median",
                ratio_label="constrained / tracking",
            ),
            Figure("constrained step p99", "constrained_p99_us"),
            Figure(
                "contouring step median",
                "contouring_median_us",
                ratio="contouring_over_tracking_median",
                ratio_label="contouring / tracking",
            ),
            Figure("contouring step p99", "contouring_p99_us"),
        ),
    ),
    Benchmark(
        "gp_fit",
        "GP fit of 2400 points and held-out MAE, ours vs scikit-learn (C*RBF + C*White, 10 restarts)",
        "cellbot.learning.benchmarks:bench_fit_and_heldout_mae",
        (
            Figure(
                "fit median, ours",
                "fit_ours_median_s",
                "<= 3 s",
                3.0,
                ratio="fit_speedup",
                ratio_label="scikit-learn / ours",
            ),
            Figure("fit median, scikit-learn", "fit_sklearn_median_s"),
            Figure("fit of all 2400 (lag estimate included)", "fit_all_2400_s", "<= 3 s", 3.0),
            Figure(
                "held-out MAE x, y, ours",
                "heldout_mae_ours_xy",
                "<= scikit-learn",
                limit_key="heldout_mae_sklearn_xy",
            ),
            Figure("held-out MAE x, y, scikit-learn", "heldout_mae_sklearn_xy"),
            Figure("held-out MAE x, y, linear only", "heldout_mae_linear_xy"),
        ),
        quick_skip="one scikit-learn optimiser start takes tens of seconds at 2400 points",
    ),
    Benchmark(
        "gp_predict",
        "GP predict mean + std, one point, ours vs scikit-learn predict(return_std=True)",
        "cellbot.learning.benchmarks:bench_predict",
        (
            Figure(
                "one point median, ours",
                "single_median_us",
                "<= 100 us",
                100.0,
                ratio="speedup_single",
                ratio_label="scikit-learn / ours",
            ),
            Figure("one point p99, ours", "single_p99_us"),
            Figure("one point median, scikit-learn", "sklearn_single_median_us"),
            Figure("per point in batches of 1000, median (us)", "batch1000_median_us_per_point"),
            Figure(
                "largest mean difference to scikit-learn on all points", "max_abs_mean_diff_vs_sklearn_full"
            ),
        ),
    ),
    Benchmark(
        "gp_online_update",
        "Online GP update during a run (both axes, guard included), lab model and "
        "3 unseen sweep cycles streamed, against conditioning afresh per sample",
        "cellbot.learning.benchmarks:bench_online_update",
        (
            Figure(
                "guarded update median",
                "update_median_us",
                "<= 200 us",
                200.0,
                ratio="refit_over_update_median",
                ratio_label="refit / online update",
            ),
            Figure("guarded update p99", "update_p99_us"),
            Figure("guarded update max (a roll-back refactors)", "update_max_us"),
            Figure("refit of both axes' conditioning, median", "refit_both_axes_median_us"),
            Figure("bins x, y after the stream", "bins_after"),
        ),
    ),
    Benchmark(
        "vision_full_frame",
        "Vision: acquisition on a full 2448 x 2048 frame",
        "cellbot.vision.benchmarks:bench_vision_full_frame",
        (
            Figure(
                "per frame median",
                "median_us",
                "<= 3000 us",
                3000.0,
                ratio="speedup_vs_full_resolution_pass",
                ratio_label="one full-resolution pass / ours",
            ),
            Figure("per frame p99", "p99_us"),
            Figure(
                "connectedComponentsWithStats median",
                "connected_components_median_us",
                ratio="speedup_vs_connected_components",
                ratio_label="connected components / ours",
            ),
            Figure("largest position error (px)", "max_position_error_px"),
        ),
    ),
    Benchmark(
        "vision_roi",
        "Vision: ROI tracking around the last position",
        "cellbot.vision.benchmarks:bench_vision_roi_tracking",
        (
            Figure(
                "per frame median",
                "median_us",
                "<= 300 us",
                300.0,
                ratio="speedup_vs_full_acquisition",
                ratio_label="full acquisition / ROI",
            ),
            Figure("per frame p99", "p99_us"),
            Figure("largest position error (px)", "max_position_error_px"),
        ),
    ),
    Benchmark(
        "vision_pick",
        "Vision: operator's click-pick on a full frame, against a full acquisition",
        "cellbot.vision.benchmarks:bench_vision_pick",
        (
            Figure(
                "pick median",
                "median_us",
                ratio="speedup_vs_full_acquisition",
                ratio_label="full acquisition / pick",
            ),
            Figure("pick p99", "p99_us"),
        ),
    ),
    Benchmark(
        "dashboard_frame_update",
        "Dashboard: one page update on a 2448 x 2048 frame (overview + zoom, mask preview, candidates)",
        "cellbot.dashboard.benchmarks:bench_frame_update",
        (
            Figure("JPEG overview + zoom median", "encode_jpeg_median_us"),
            Figure("PNG overview median", "encode_png_overview_median_us"),
            Figure(
                "overview JPEG (bytes)",
                "overview_jpeg_bytes",
                ratio="png_over_jpeg_bytes",
                ratio_label="PNG / JPEG bytes",
            ),
            Figure("mask preview median", "mask_preview_median_us"),
            Figure("candidates search median", "candidates_median_us"),
        ),
    ),
    Benchmark(
        "dashboard_state_json",
        "Dashboard: the page's state as JSON (600-point trail and error history)",
        "cellbot.dashboard.benchmarks:bench_state_json",
        (Figure("snapshot JSON median", "snapshot_json_median_us"), Figure("state (bytes)", "state_bytes")),
    ),
    Benchmark(
        "dashboard_round_trip",
        "Dashboard: WebSocket request -> notice round trip through the real server (STOP's first hop)",
        "cellbot.dashboard.benchmarks:bench_websocket_round_trip",
        (Figure("round trip median", "round_trip_median_us"), Figure("round trip p99", "round_trip_p99_us")),
    ),
    Benchmark(
        "dashboard_page_requests",
        "Dashboard: a path's feasibility check (GP model) and a goto click's plan around 10 zones, "
        "on the node's asking thread",
        "cellbot.dashboard.benchmarks:bench_page_requests",
        (
            Figure("feasibility median", "feasibility_median_us"),
            Figure("feasibility p99", "feasibility_p99_us"),
            Figure("goto plan median", "goto_plan_median_us"),
            Figure("goto plan p99", "goto_plan_p99_us"),
        ),
    ),
    Benchmark(
        "frame_to_serial",
        "Frame captured to serial bytes at 2448 x 2048: camera process (vision and estimator inline) -> "
        "controller -> link over Zenoh, quiet and beside two busy processes; and full frames to a vision process",
        "cellbot.nodes.benchmarks:bench_frame_to_serial",
        tuple(
            figure
            for fps in (10, 75)
            for figure in (
                Figure(f"{fps} fps quiet: total p50", f"fps{fps}_quiet/total_median_us"),
                Figure(f"{fps} fps quiet: total p99", f"fps{fps}_quiet/total_p99_us", "<= 3000 us", 3000.0),
                Figure(f"{fps} fps busy: total p50", f"fps{fps}_busy/total_median_us"),
                Figure(f"{fps} fps busy: total p99", f"fps{fps}_busy/total_p99_us", "<= 10000 us", 10000.0),
                Figure(f"{fps} fps quiet: frames that drove a command", f"fps{fps}_quiet/samples"),
            )
        )
        + tuple(
            Figure(f"10 fps {load}: part {label}", f"fps10_{load}/{key}")
            for load in ("quiet", "busy")
            for label, key in (
                ("capture -> state (camera process) p50", "frame_to_state_median_us"),
                ("capture -> state p99", "frame_to_state_p99_us"),
                ("state -> command (controller) p50", "state_to_command_median_us"),
                ("state -> command p99", "state_to_command_p99_us"),
                ("command -> bytes (link) p50", "command_to_serial_median_us"),
                ("command -> bytes p99", "command_to_serial_p99_us"),
            )
        )
        + (
            Figure("link priority granted (busy run)", "fps10_busy/priority/link"),
            Figure("full frames to a vision process, 10 fps quiet: total p50", "vision_node/total_median_us"),
            Figure("full frames to a vision process: total p99", "vision_node/total_p99_us"),
            Figure(
                "full frames to a vision process: frame -> state p50", "vision_node/frame_to_state_median_us"
            ),
        ),
    ),
    Benchmark(
        "link_heartbeat",
        "Link heartbeat gaps to a driver with a 60 ms watchdog (commands at 10 Hz), quiet and beside two "
        "busy processes",
        "cellbot.nodes.benchmarks:bench_link_heartbeat",
        tuple(
            figure
            for load in ("quiet", "busy")
            for figure in (
                Figure(f"{load}: gap p50 (ms)", f"{load}/gap_p50_ms"),
                Figure(f"{load}: gap p99 (ms)", f"{load}/gap_p99_ms"),
                Figure(
                    f"{load}: gap p99.9 (ms)",
                    f"{load}/gap_p999_ms",
                    "<= watchdog / 3 + 10 ms",
                    limit_key="limit_ms",
                ),
                Figure(f"{load}: gap max (ms)", f"{load}/gap_max_ms"),
                Figure(f"{load}: gaps measured", f"{load}/gaps"),
            )
        )
        + (Figure("link priority granted", "busy/link_priority"),),
    ),
    Benchmark(
        "bus_hop",
        "One hop of a small message, publisher process -> router process: through the Bus (RobotState) and "
        "as raw zenoh bytes, at 10 Hz (idle between messages) and at 1 kHz (kept awake)",
        "cellbot.nodes.benchmarks:bench_bus_hop",
        (
            Figure("Bus at 10 Hz: p50", "bus_10hz_median_us"),
            Figure("Bus at 10 Hz: p99", "bus_10hz_p99_us"),
            Figure(
                "raw zenoh at 10 Hz: p50",
                "raw_10hz_median_us",
                ratio="bus_over_raw_10hz_median",
                ratio_label="Bus / raw",
            ),
            Figure(
                "Bus at 1 kHz: p50",
                "bus_1khz_median_us",
                ratio="bus_10hz_over_1khz_median",
                ratio_label="10 Hz / 1 kHz",
            ),
        ),
    ),
    Benchmark(
        "command_to_serial",
        "Command to serial bytes through the link process alone",
        "cellbot.nodes.benchmarks:bench_command_to_serial",
        (Figure("p50", "median_us"), Figure("p99", "p99_us")),
        quick_skip="frame_to_serial reports this part",
    ),
    Benchmark(
        "frame_to_state",
        "Frame (640 x 480) to state through the vision and estimator processes",
        "cellbot.nodes.benchmarks:bench_frame_to_state",
        (Figure("p50", "median_us"), Figure("p99", "p99_us")),
        quick_skip="frame_to_serial reports this part",
    ),
    Benchmark(
        "lockstep",
        "Lockstep simulation (physics + camera renderer), times faster than real time",
        "cellbot.sim.benchmarks:bench_lockstep_with_frames",
        (
            Figure("no rendering", "no_frames/times_real_time"),
            Figure(
                "rendering a 256 px ROI at the camera rate",
                "roi_frames/times_real_time",
                ratio="full_over_roi_wall_ratio",
                ratio_label="full frames' wall time / ROI's",
            ),
            Figure("rendering full frames at the camera rate", "full_frames/times_real_time"),
            Figure("full frame render median", "full_frames/render/median_us"),
        ),
    ),
    Benchmark(
        "lockstep_rig",
        "Lockstep rig as demo and campaign run it (node code on the in-process bus, Python firmware, "
        "ROI frames), times faster than real time",
        "cellbot.workflow.benchmarks:bench_lockstep_rig",
        (
            Figure("times faster than real time", "roi_frames/times_real_time", ">= 200x (campaign)"),
            Figure("control period median", "roi_frames/period_median_us"),
            Figure("control period p99", "roi_frames/period_p99_us"),
        ),
    ),
    Benchmark(
        "rig_lockstep",
        "Simulated rig (Python firmware emulator + physics) at a 10 Hz control rate, no frames",
        "cellbot.sim.emulator_benchmarks:bench_rig_lockstep",
        (
            Figure("times faster than real time", "realtime_factor"),
            Figure("0.1 s step median", "step_0.1s/median_us"),
        ),
    ),
    Benchmark(
        "firmware_synthesis",
        "Firmware in simavr: synthesis interrupt, six coils rolling",
        "cellbot.sim.avr_benchmarks:bench_synthesis_isr",
        (
            Figure("interrupt rate (Hz)", "rate_hz"),
            Figure("cycles per interrupt, mean", "cycles_mean"),
            Figure("cycles per interrupt, max", "cycles_max"),
            Figure(
                "CPU share, mean", "cpu_share_mean", "<= 0.15 (firmware target)", limit_key="cpu_share_target"
            ),
            Figure(
                "CPU share, max", "cpu_share_max", "<= 0.15 (firmware target)", limit_key="cpu_share_target"
            ),
            Figure("CPU share the firmware reports (permille)", "firmware_reported_permille"),
        ),
    ),
    Benchmark(
        "firmware_uart",
        "Firmware in simavr: UART receive interrupt against one byte time",
        "cellbot.sim.avr_benchmarks:bench_uart_rx_isr",
        (
            Figure("cycles per received byte, max", "cycles_max"),
            Figure("share of a byte time at 500 kbaud (352 cycles)", "ratio_max_to_byte_500k", "< 1", 1.0),
            Figure("share of a byte time at 1 Mbaud (176 cycles)", "ratio_max_to_byte_1M", "< 1", 1.0),
        ),
    ),
    Benchmark(
        "firmware_size",
        "Firmware: flash and static RAM of the ELF",
        "cellbot.sim.avr_benchmarks:bench_flash_ram",
        (
            Figure("flash (bytes)", "flash_bytes"),
            Figure("flash share of 256 kB", "flash_share"),
            Figure("static RAM (bytes)", "ram_static_bytes"),
            Figure("RAM share of 8 kB", "ram_share"),
        ),
    ),
    Benchmark(
        "firmware_reply",
        "Firmware in simavr: reply latency, request's last byte to reply's end",
        "cellbot.sim.avr_benchmarks:bench_reply_latency",
        tuple(
            Figure(f"{name} median", f"{name}_median_us", "<= 5000 us (SPEC)", limit_key="spec_deadline_us")
            for name in ("HELLO", "SET_ROLLING", "HEARTBEAT", "SET_CONFIG", "STOP")
        ),
    ),
    Benchmark(
        "firmware_pty_reply",
        "Firmware in simavr in real time on a pty: HEARTBEAT -> ACK at the host, wire "
        "time taken out (harness, pty and scheduling on top of the firmware's own ~0.24 ms)",
        "cellbot.sim.avr_benchmarks:bench_pty_reply_latency",
        (
            Figure("median", "round_trip_minus_wire_median_us"),
            Figure("p99", "round_trip_minus_wire_p99_us", "<= 5000 us (SPEC)", 5000.0),
            Figure("share over 5 ms", "share_over_5ms"),
            Figure("host load, 1 min", "load_1min"),
            Figure("ACKs to 50 back-to-back HEARTBEATs", "burst_acks"),
            Figure("replies the firmware counted as dropped", "burst_replies_dropped"),
        ),
    ),
    Benchmark(
        "firmware_lockstep",
        "Firmware in simavr in lockstep, six coils rolling",
        "cellbot.sim.avr_benchmarks:bench_simulation_speed",
        (Figure("times faster than real time", "realtime_factor"),),
    ),
)


@dataclass
class Outcome:
    """What one benchmark gave: its raw result (status "ok") or why it did not run (status "skipped")."""

    benchmark: Benchmark
    status: str
    wall_s: float = 0.0
    reason: str = ""
    results: dict[str, Any] = field(default_factory=dict)

    def rows(self) -> list[dict[str, Any]]:
        results = _plain(self.results)
        return [_row(figure, results) for figure in self.benchmark.figures]


def select(names: list[str] | None) -> tuple[Benchmark, ...]:
    """The suite, or the named benchmarks of it (ValueError naming the known ones)."""
    if not names:
        return SUITE
    known = {b.name: b for b in SUITE}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown benchmark {', '.join(unknown)}; the suite has: {', '.join(known)}")
    return tuple(b for b in SUITE if b.name in names)


def run(benchmark: Benchmark, quick: bool) -> Outcome:
    """Run one benchmark; anything that stops it becomes a skipped outcome with the reason."""
    if quick and benchmark.quick_skip:
        return Outcome(benchmark, "skipped", reason=f"--quick: {benchmark.quick_skip}")
    start = time.perf_counter()
    try:
        module, name = benchmark.function.split(":")
        function = getattr(importlib.import_module(module), name)
        with _stdout_to_stderr():
            results = function(quick)
    except Exception as exc:  # a benchmark that cannot run here must not stop the others
        return Outcome(benchmark, "skipped", time.perf_counter() - start, f"{type(exc).__name__}: {exc}")
    return Outcome(benchmark, "ok", time.perf_counter() - start, results=results)


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send file descriptor 1 to stderr while a benchmark runs (C libraries print past sys.stdout),
    so that the table or the JSON on stdout stays clean."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _lookup(results: dict, key: str) -> Any:
    value: Any = results
    for part in key.split("/"):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    return value


def _row(figure: Figure, results: dict) -> dict[str, Any]:
    value = _lookup(results, figure.key)
    limit = _lookup(results, figure.limit_key) if figure.limit_key else figure.limit
    pairs = (
        list(zip(value, limit)) if isinstance(value, list) and isinstance(limit, list) else [(value, limit)]
    )
    numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for pair in pairs for x in pair)
    meets = all(v <= bound for v, bound in pairs) if numeric else None
    return {
        "label": figure.label,
        "key": figure.key,
        "value": value,
        "target": figure.target,
        "meets": meets,
        "ratio": _lookup(results, figure.ratio) if figure.ratio else None,
        "ratio_label": figure.ratio_label,
    }


def machine() -> dict[str, Any]:
    """Where the figures were measured: they mean little without it."""
    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    info = {
        "cpu": model,
        "cores": os.cpu_count(),
        "cores_usable": len(os.sched_getaffinity(0)),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "thread_pools": _thread_pools(),
    }
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        commit = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
        if commit:
            info["git"] = commit
    return info


def _thread_pools() -> str:
    """The BLAS / OpenMP pools loaded now and their thread counts (numpy's and scipy's, e.g. openblas 2)."""
    from threadpoolctl import threadpool_info

    return ", ".join(sorted({f"{p['internal_api']} {p['num_threads']}" for p in threadpool_info()}))


def versions() -> dict[str, str]:
    found = {}
    for package in PACKAGES:
        try:
            found[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            found[package] = "not installed"
    return found


def report(
    outcomes: list[Outcome], quick: bool, machine_info: dict, package_versions: dict
) -> dict[str, Any]:
    """The run as a JSON-ready document (versioned, like every file users keep)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "quick": quick,
        "machine": machine_info,
        "versions": package_versions,
        "benchmarks": [
            {
                "name": o.benchmark.name,
                "title": o.benchmark.title,
                "function": o.benchmark.function,
                "status": o.status,
                "reason": o.reason,
                "wall_s": round(o.wall_s, 2),
                "figures": o.rows() if o.status == "ok" else [],
                "results": _plain(o.results),
            }
            for o in outcomes
        ],
    }


def _plain(value: Any) -> Any:
    """Numpy scalars and arrays, tuples and non-finite floats as plain JSON values."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist"):
        return _plain(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def format_value(key: str, value: Any) -> str:
    """A value with the unit its key names (_us, _s, times real time)."""
    if value is None:
        return "missing"
    if isinstance(value, list):
        return ", ".join(format_value(key, v) for v in value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if key.endswith("_us"):
        return f"{value:,.0f} us" if abs(value) >= 100 else f"{value:.1f} us"
    if key.endswith("_s"):
        return f"{value:.2f} s"
    if key.endswith(("times_real_time", "realtime_factor")):
        return f"{value:.1f}x"
    if isinstance(value, int):
        return str(value)
    return f"{value:.3g}"


def print_report(doc: dict[str, Any], console) -> None:
    """The report as rich tables: machine and versions first, then one table per benchmark."""
    from rich.console import JustifyMethod
    from rich.table import Table

    m = doc["machine"]
    console.print(
        f"[bold]cellbot bench[/bold]{' --quick' if doc['quick'] else ''}: {m['cpu']}, {m['cores']} cores "
        f"({m['cores_usable']} usable), load {m['load_average_1min']} at start, Python {m['python']}, "
        f"{m['platform']}, threads {m['thread_pools']}{', git ' + m['git'] if 'git' in m else ''}"
    )
    console.print("versions: " + ", ".join(f"{k} {v}" for k, v in doc["versions"].items()))
    console.print(
        "Wall-clock times on this machine: medians are the figures to compare between runs (they "
        "need a quiet machine); p99 shows its noise. Nothing is asserted."
    )
    for item in doc["benchmarks"]:
        title = f"{item['title']}  [dim]({item['name']}, {item['wall_s']:.1f} s)[/dim]"
        if item["status"] != "ok":
            console.print(f"\n[bold]{title}[/bold]\n  [yellow]skipped[/yellow]: {item['reason']}")
            continue
        table = Table(title=title, title_justify="left", expand=False)
        columns: tuple[tuple[str, JustifyMethod], ...] = (
            ("figure", "left"),
            ("value", "right"),
            ("target", "left"),
            ("meets", "left"),
            ("ratio vs alternative", "left"),
        )
        for column, justify in columns:
            table.add_column(column, justify=justify)
        for row in item["figures"]:
            meets = {True: "[green]yes[/green]", False: "[red]NO[/red]", None: ""}[row["meets"]]
            ratio = (
                f"{row['ratio']:.1f}x  {row['ratio_label']}" if isinstance(row["ratio"], (int, float)) else ""
            )
            table.add_row(row["label"], format_value(row["key"], row["value"]), row["target"], meets, ratio)
        console.print()
        console.print(table)
