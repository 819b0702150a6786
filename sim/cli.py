"""`cellbot sim`: run a simulated rig in real time and say how to reach it.

The firmware (Python emulator or the real firmware in simavr) is served on a pty
that the host's link opens like the board's serial port; camera frames go to the
bus key `cellbot/<rig>/camera/frame`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .rig import FIRMWARE_BACKENDS, BackendUnavailable, RealTimeRunner, SimulatedRig

FRAME_TOPIC = "camera/frame"


def register(sub) -> None:
    parser = sub.add_parser("sim", help="run a simulated rig (firmware on a pty, camera frames on the bus)")
    parser.add_argument("--scenario", help="scenario TOML file or the name of a shipped one (default: default)")
    parser.add_argument("--firmware", choices=FIRMWARE_BACKENDS, default="python",
                        help="python: fast emulator; avr: the real firmware ELF in simavr (default: python)")
    parser.add_argument("--rig", default="sim", help="rig name in the bus keys cellbot/<rig>/... (default: sim)")
    parser.add_argument("--seed", type=int, help="seed of the physics and camera noise (default: the scenario's)")
    parser.add_argument("--fps", type=float, help="camera frame rate (default: the scenario's camera.frame_rate_hz)")
    parser.add_argument("--duration", type=float, help="stop after this many seconds (default: run until Ctrl-C)")
    parser.add_argument("--driver-config", type=Path,
                        help="python firmware only: JSON file the emulated EEPROM lives in (default: memory)")
    parser.set_defaults(func=run)  # fmt: skip


def run(args, on_frame=None) -> int:
    """Start the rig, print where it is, serve until Ctrl-C or --duration. `on_frame` receives every frame."""
    from cellbot.cli import UserError

    if args.fps is not None and not args.fps > 0:
        raise UserError(f"--fps is {args.fps}; give a frame rate above 0")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration is {args.duration}; give a number of seconds above 0")
    backend_options = {}
    if args.driver_config is not None:
        if args.firmware != "python":
            raise UserError("--driver-config applies to --firmware python only; the avr firmware has its own EEPROM")
        backend_options["config_path"] = args.driver_config
    scenario = _load_scenario(args.scenario)
    try:
        rig = SimulatedRig.from_scenario(scenario, firmware=args.firmware, seed=args.seed, **backend_options)
    except BackendUnavailable as exc:
        raise UserError(str(exc)) from None
    fps = args.fps or scenario.camera.frame_rate_hz
    runner = RealTimeRunner(rig, frame_period_s=1.0 / fps, on_frame=on_frame)
    print(f"cellbot sim: rig {args.rig!r}, firmware {args.firmware}, scenario {scenario.name!r}, {fps:g} fps")
    print(f"serial port: {runner.path}")
    print(f"camera frames: cellbot/{args.rig}/{FRAME_TOPIC}")
    print("stop with Ctrl-C" if args.duration is None else f"running for {args.duration:g} s", flush=True)
    runner.start()
    try:
        runner.wait(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        runner.close()
    print(f"cellbot sim: stopped after {rig.time_s:.1f} s simulated, {runner.frames_rendered} frames", file=sys.stderr)
    return 0


def _load_scenario(name_or_path: str | None):
    from cellbot.cli import UserError

    from . import scenario

    try:
        return scenario.load_default() if name_or_path is None else scenario.load(name_or_path)
    except scenario.ScenarioError as exc:
        raise UserError(str(exc)) from None
