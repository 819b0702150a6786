"""`cellbot sim`: run a simulated rig in real time and say how to reach it.

The firmware (Python emulator or the real firmware in simavr) is served on a pty
that the host's link opens like the board's serial port; camera frames are
published on the bus key `cellbot/<rig>/camera/frame`. The rig file gives the
rig's name, its bus endpoint and (section [sim]) the scenario and firmware;
the command line overrides the last two. With --follow-driver there is no
simulated firmware: a real coil driver runs on the rig's serial port (driver
bring-up, `cellbot up --sim-camera`), and the simulated cellbot and camera
follow the field it reports in the link's FirmwareStatus. With --lockstep-with
(`cellbot up` passes it for `[supervisor] clock = "simulated"`) it runs in
simulated time instead, publishing its clock on the bus and stepping only when the
named nodes have done their part (cellbot.bus.clock, sim.rig.LockstepRunner).
"""

from __future__ import annotations

import contextlib
import signal
import sys
from pathlib import Path

from cellbot.settings_file import option

from .rig import FIRMWARE_BACKENDS, BackendUnavailable, LockstepRunner, RealTimeRunner, SimulatedRig

BUS_MODES = ("router", "peer", "off")


def register(sub) -> None:
    parser = sub.add_parser("sim", help="run a simulated rig (firmware on a pty, camera frames on the bus)")
    parser.add_argument("--rig", help="rig file (default: the simulated rig, host/rigs/sim.toml)")
    parser.add_argument(
        "--scenario", help="scenario TOML file or a shipped scenario's name (default: the rig file's)"
    )
    parser.add_argument(
        "--firmware",
        choices=FIRMWARE_BACKENDS,
        help="python: fast emulator; avr: the real firmware in simavr (default: the rig file's)",
    )
    parser.add_argument(
        "--bus",
        choices=BUS_MODES,
        default="router",
        help="router: be the bus router at the rig file's endpoint (running alone); peer: connect "
        "to it (started by a supervisor); off: publish no frames (default: router)",
    )
    parser.add_argument(
        "--seed",
        type=option(int, minimum=0),
        help="seed of the physics and camera noise (default: the scenario's)",
    )
    parser.add_argument(
        "--fps", type=float, help="camera frame rate (default: the scenario's camera.frame_rate_hz)"
    )
    parser.add_argument(
        "--duration", type=float, help="stop after this many seconds (default: run until Ctrl-C)"
    )
    parser.add_argument(
        "--driver-config",
        type=Path,
        help="file the driver's saved configuration lives in across runs: JSON for the python "
        "firmware, the 4 kB EEPROM image for avr (default: memory only)",
    )
    parser.add_argument(
        "--follow-driver",
        action="store_true",
        help="no simulated firmware: the cellbot and camera follow the field the rig's real coil "
        "driver reports on the bus (driver bring-up; `cellbot up --sim-camera` starts this)",
    )
    parser.add_argument(
        "--lockstep-with",
        metavar="NODES",
        help="run on a simulated clock published on the bus, stepping only when these nodes (comma "
        "separated, e.g. supervisor,link,vision) have done their part; `cellbot up` passes it",
    )
    parser.set_defaults(func=run)


def run(args) -> int:
    """Start the rig, print where it is, serve until Ctrl-C or --duration."""
    from cellbot.errors import UserError
    from cellbot.rig import SettingsError, load_rig

    if args.fps is not None and not args.fps > 0:
        raise UserError(f"--fps is {args.fps}; give a frame rate above 0")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration is {args.duration}; give a number of seconds above 0")
    try:
        rig_config = load_rig(args.rig)
    except SettingsError as exc:
        raise UserError(str(exc)) from None
    if args.follow_driver:
        return _follow_driver(args, rig_config)
    followers = [n for n in (args.lockstep_with or "").split(",") if n]
    if args.lockstep_with is not None and (not followers or args.bus == "off"):
        raise UserError("--lockstep-with needs node names (e.g. supervisor,link) and the bus (not --bus off)")
    firmware = args.firmware or rig_config.sim.firmware
    backend_options = {}
    if args.driver_config is not None:
        backend_options["config_path"] = args.driver_config
    scenario = _load_scenario(args.scenario or rig_config.sim.scenario or None)
    fps = args.fps or scenario.camera.frame_rate_hz
    frame_key = rig_config.bus.key("camera/frame")
    try:
        rig = SimulatedRig.from_scenario(scenario, firmware=firmware, seed=args.seed, **backend_options)
    except BackendUnavailable as exc:
        raise UserError(str(exc)) from None
    with contextlib.ExitStack() as stack:
        stack.callback(rig.close)
        on_frame = None
        runner: RealTimeRunner
        if followers:
            bus = stack.enter_context(_bus(rig_config, "sim", args.bus == "router", sim_time=rig))
            runner = _lockstep_runner(rig, bus, rig_config, followers, fps)
        else:
            if args.bus != "off":
                on_frame = _frame_publisher(
                    stack.enter_context(_bus(rig_config, "sim", args.bus == "router")), rig_config
                )
            runner = RealTimeRunner(rig, frame_period_s=1.0 / fps, on_frame=on_frame)
        print(
            f"cellbot sim: rig {rig_config.name!r}, firmware {firmware}, scenario {scenario.name!r}, {fps:g} fps"
        )
        if followers:
            print(f"clock: simulated, in lockstep with {', '.join(followers)}")
        print(f"serial port: {runner.path}")
        if args.bus == "off":
            print("camera frames: not published (--bus off)")
        else:
            print(f"camera frames: {frame_key} (bus {args.bus} at {rig_config.bus.router})")
        print("stop with Ctrl-C" if args.duration is None else f"running for {args.duration:g} s", flush=True)
        _serve(runner, args.duration)  # a supervisor stops it cleanly with SIGTERM
        print(
            f"cellbot sim: stopped after {rig.time_s:.1f} s, {runner.frames_rendered} frames", file=sys.stderr
        )
    return 0


def _follow_driver(args, rig_config) -> int:
    """The simulated cellbot and camera moved by the field the rig's real driver reports."""
    from cellbot.bus.messages import FirmwareStatus
    from cellbot.errors import UserError

    if args.bus == "off" or args.firmware or args.driver_config:
        raise UserError(
            "--follow-driver follows a real driver over the bus: leave out --bus off, --firmware and "
            "--driver-config"
        )
    scenario = _load_scenario(args.scenario or rig_config.sim.scenario or None)
    fps = args.fps or scenario.camera.frame_rate_hz
    rig = SimulatedRig.following_driver(scenario, seed=args.seed)
    with contextlib.ExitStack() as stack:
        bus = stack.enter_context(_bus(rig_config, "sim", args.bus == "router"))
        on_frame = _frame_publisher(bus, rig_config)
        bus.subscribe(
            FirmwareStatus,
            callback=lambda s: rig.backend.report(
                s.link == "connected" and s.state == "ACTIVE", s.frequency_hz, s.heading_rad, s.amplitude
            ),
        )
        runner = RealTimeRunner(
            rig, frame_period_s=1.0 / fps, on_frame=on_frame, serve_port=False, step_s=0.01
        )
        print(
            f"cellbot sim: rig {rig_config.name!r}, following the coil driver on {rig_config.serial.port or '?'}, "
            f"scenario {scenario.name!r}, {fps:g} fps"
        )
        print(f"following: {rig_config.bus.key(FirmwareStatus.TOPIC)}")
        print(
            f"camera frames: {rig_config.bus.key('camera/frame')} (bus {args.bus} at {rig_config.bus.router})"
        )
        print("stop with Ctrl-C" if args.duration is None else f"running for {args.duration:g} s", flush=True)
        _serve(runner, args.duration)
        print(
            f"cellbot sim: stopped after {rig.time_s:.1f} s, {runner.frames_rendered} frames", file=sys.stderr
        )
    return 0


def _serve(runner, duration_s) -> None:
    """Run until SIGTERM (a supervisor, also by dying: follow_supervisor), SIGHUP (a closed terminal),
    Ctrl-C or the duration."""
    from cellbot.supervised_process import follow_supervisor

    previous = {sig: signal.signal(sig, lambda *_: runner.stop()) for sig in (signal.SIGTERM, signal.SIGHUP)}
    follow_supervisor()
    runner.start()
    try:
        runner.wait(duration_s)
    except KeyboardInterrupt:
        pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        runner.close()


def _lockstep_runner(rig, bus, rig_config, followers: list[str], fps: float):
    """The rig in lockstep with `followers`; every frame it publishes counts as their input."""
    from cellbot.bus.clock import ClockMaster
    from cellbot.bus.messages import Frame

    master = ClockMaster(bus, followers)
    publish = _frame_publisher(bus, rig_config)

    def on_frame(frame, t_ns: int) -> None:
        publish(frame, t_ns)
        master.published(Frame.TOPIC, t_ns)

    return LockstepRunner(rig, master, frame_period_s=1.0 / fps, on_frame=on_frame)


def _bus(rig_config, node: str, as_router: bool, sim_time=None):
    """The simulator's bus session; stamps in the time of `sim_time` (a SimulatedRig) when given."""
    from cellbot.bus.clock import WallClock
    from cellbot.bus.zenoh_bus import Bus, BusUnavailable
    from cellbot.errors import UserError

    clock = None if sim_time is None else WallClock(lambda: round(sim_time.time_s * 1e9))
    try:
        return Bus(rig_config.bus, node, as_router=as_router, clock=clock)
    except BusUnavailable as exc:
        raise UserError(f"{exc} Set [bus] router in the rig file, or run with --bus off.") from None


def _frame_publisher(bus, rig_config):
    """on_frame(frame, t_ns) that publishes a bus Frame on `bus`.

    With [camera] track_window_px set it sends what the lab camera would: a window around the
    cellbot where vision's newest Detection puts it, and whole frames as the rig file says.
    """
    from cellbot.bus.messages import Detection, Frame
    from cellbot.errors import UserError
    from cellbot.vision.tracking_window import TrackingWindow

    try:
        window = TrackingWindow.from_settings(rig_config.camera, rig_config.vision)
    except ValueError as exc:
        raise UserError(f"{exc} (fix the rig file)") from None
    publisher = bus.publisher(Frame)
    detections = bus.subscribe(Detection, newest_only=True) if window else None

    def on_frame(frame, t_ns: int) -> None:
        pixels, roi_x, roi_y = frame, 0, 0
        if window is not None:
            detection = detections.get(0)
            if detection is not None:
                window.observe(detection.found, detection.x_px, detection.y_px)
            pixels, roi_x, roi_y = window.cut(frame)
        publisher.put(Frame(t_ns=t_ns, seq=0, pixels=pixels, roi_x=roi_x, roi_y=roi_y))

    return on_frame


def _load_scenario(name_or_path: str | None):
    from cellbot.errors import UserError

    from . import scenario

    try:
        return scenario.load_default() if name_or_path is None else scenario.load(name_or_path)
    except scenario.ScenarioError as exc:
        raise UserError(str(exc)) from None
