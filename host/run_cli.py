"""Running a rig: `cellbot up` (supervisor), `cellbot status` (health), `cellbot abort` (stop a live job),
`cellbot replay` (a log back on the bus)."""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from collections.abc import Callable

from .settings_file import option

BUS_SETTLE_S = 0.5
HOLDERS_SHOWN = 6  # `cellbot up` names at most this many processes in its way


def register(sub) -> None:
    up = sub.add_parser(
        "up", help="run the rig: bus router, simulator (simulated rigs) and every node, with safe stop"
    )
    up.add_argument("--rig", default=None, help="rig file (default: the simulated rig)")
    up.add_argument(
        "--sim-camera",
        action="store_true",
        help="driver bring-up: the real coil driver on the rig's serial port, a simulated camera and "
        "cellbot that follow the field it reports (no microscope needed)",
    )
    up.add_argument("--scenario", default=None, help="with --sim-camera: scenario file or shipped name")
    up.set_defaults(func=_up)

    status = sub.add_parser("status", help="show node health, firmware state and counters of a running rig")
    status.add_argument("--rig", default=None, help="rig file (default: the simulated rig)")
    status.add_argument(
        "--seconds",
        type=option(float, above=0.0, maximum=3600.0),
        default=1.0,
        help="how long to listen (default: 1)",
    )
    status.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (supervisor, nodes, firmware, job) for scripts",
    )
    status.set_defaults(func=_status)

    abort = sub.add_parser("abort", help="abort the workflow job a running rig's controller runs (field off)")
    abort.add_argument("--rig", default=None, help="rig file (default: the simulated rig)")
    abort.set_defaults(func=_abort)

    replay = sub.add_parser("replay", help="publish a recorded MCAP log back onto the bus")
    replay.add_argument("log", help="an .mcap file written by the recorder")
    replay.add_argument(
        "--rig", default=None, help="rig file whose bus to publish on (default: the simulated rig)"
    )
    replay.add_argument(
        "--speed",
        type=option(float, minimum=0.0, maximum=1000.0),
        default=1.0,
        help="time factor; 0: as fast as possible (default: 1)",
    )
    replay.add_argument(
        "--include-commands",
        action="store_true",
        help="also replay cmd/* and supervisor/status (never next to a live rig: it drives the coils)",
    )
    replay.add_argument("--as-router", action="store_true", help="be the bus router (when no rig is running)")
    replay.add_argument("--list", action="store_true", help="only print the log's topics and message counts")
    replay.set_defaults(func=_replay)


def _rig(args):
    from .errors import UserError
    from .rig import SettingsError, load_rig

    try:
        return load_rig(args.rig)
    except SettingsError as exc:
        raise UserError(str(exc)) from None


def _bus(rig, node: str):
    """A client session on the rig's bus; UserError when no stack runs there."""
    from .bus.zenoh_bus import Bus, BusUnavailable
    from .errors import UserError

    try:
        return Bus(rig.bus, node, connect_timeout_s=2.0)
    except BusUnavailable as exc:
        raise UserError(str(exc)) from None


def _up(args) -> int:
    from .bus.zenoh_bus import BusUnavailable
    from .errors import UserError
    from .nodes.realtime import request_priority
    from .port_holders import rig_holders
    from .preflight import rig_problems
    from .supervisor import Supervisor, supervised_nodes

    if args.scenario is not None and not args.sim_camera:
        raise UserError(
            "--scenario goes with --sim-camera (a simulated rig takes its scenario from [sim] scenario)"
        )
    rig = _rig(args)
    holders = rig_holders(rig, rig.source)  # first: with another stack running, nothing else matters
    if holders:
        shown = "; ".join(str(h) for h in holders[:HOLDERS_SHOWN]) + (
            "; ..." if len(holders) > HOLDERS_SHOWN else ""
        )
        raise UserError(
            f"another stack holds this rig: {shown}. Stop it first "
            f"(kill {' '.join(str(h.pid) for h in holders)}), or give this rig other ports"
        )
    problems = rig_problems(rig, supervised_nodes(rig, args.sim_camera), sim_camera=args.sim_camera)
    if problems:
        raise UserError(f"{len(problems)} problem(s), nothing started:\n" + "\n".join(problems))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    sim_camera = (args.scenario or "") if args.sim_camera else None
    supervisor = Supervisor(rig, rig.source, sim_camera=sim_camera)
    if rig.supervisor.asks_realtime:  # the router carries the real-time nodes' messages
        supervisor.priority = request_priority(rig.supervisor.realtime_priority)
        logging.getLogger("cellbot.supervisor").info("priority: %s", supervisor.priority)
    stop_signals = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
    stop = set_once(supervisor.stopping)
    previous = {sig: signal.signal(sig, stop) for sig in stop_signals}
    try:
        supervisor.run()
    except (RuntimeError, BusUnavailable) as exc:
        raise UserError(str(exc)) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def set_once(event: threading.Event) -> Callable[..., None]:
    """A signal handler that sets `event` the first time only. A second signal can land inside the
    first one's `set()` (Ctrl-C twice, a closed terminal's SIGHUP after it), and its own `set()` would
    wait for the Event's lock, which that same thread holds, forever: the supervisor would hang with
    every node, and the field, still on."""
    asked = False

    def stop(*_) -> None:
        nonlocal asked
        if not asked:
            asked = True
            event.set()

    return stop


def _status(args) -> int:
    from .bus.messages import FirmwareStatus, JobStatus, NodeHeartbeat, SupervisorStatus

    rig = _rig(args)
    beats: dict[str, NodeHeartbeat] = {}
    alive: dict[str, bool] = {}
    with _bus(rig, "status") as bus:
        supervisor = bus.subscribe(SupervisorStatus, newest_only=True)
        firmware = bus.subscribe(FirmwareStatus, newest_only=True)
        job = bus.subscribe(JobStatus, newest_only=True)
        bus.subscribe(NodeHeartbeat, suffix="*", callback=lambda m: beats.__setitem__(m.node, m))
        bus.watch_alive(alive.__setitem__)
        time.sleep(max(0.1, args.seconds))
        sup, fw, job = supervisor.get(0), firmware.get(0), job.get(0)
    if args.json:
        print(json.dumps(status_record(rig, sup, fw, job, beats, alive), indent=1))
    else:
        print(status_report(rig, sup, fw, beats, alive, job))
    return 0 if sup is not None else 1


def status_record(rig, sup, fw, job, beats: dict, alive: dict) -> dict:
    """What `cellbot status --json` prints: null where nothing was heard."""
    names = sorted(set(beats) | set(alive) | set(sup.nodes if sup else {}))
    nodes = {
        name: {
            "state": _node_state(name, sup, alive),
            "loop_hz": beats[name].loop_hz if name in beats else None,
            "detail": beats[name].detail if name in beats else "",
            "priority": beats[name].priority if name in beats else "",
            "deadline_misses": beats[name].deadline_misses if name in beats else None,
        }
        for name in names
    }
    fields = (
        "link",
        "state",
        "fault",
        "uptime_ms",
        "frequency_hz",
        "heading_rad",
        "amplitude",
        "counters",
        "detail",
    )
    return {
        "rig": rig.name,
        "router": rig.bus.router,
        "supervisor": None
        if sup is None
        else {"safe": sup.safe, "reason": sup.reason, "priority": sup.priority},
        "nodes": nodes,
        "firmware": None if fw is None else {k: getattr(fw, k) for k in fields},
        "job": None
        if job is None
        else {k: getattr(job, k) for k in ("job_id", "kind", "state", "k", "total", "log_path", "error")},
    }


def _node_state(name: str, sup, alive: dict) -> str:
    return (sup.nodes.get(name) if sup else None) or ("alive" if alive.get(name) else "no token")


def _abort(args) -> int:
    from .bus.messages import JobStatus
    from .errors import UserError
    from .workflow.bus_session import JobFailed, abort_job

    rig = _rig(args)
    with _bus(rig, "workflow") as bus:
        statuses = bus.subscribe(JobStatus, depth=256)
        try:
            reply = abort_job(bus, statuses)
        except JobFailed as exc:
            raise UserError(str(exc)) from None
    if reply is None:
        raise UserError(
            "the controller took the abort but did not confirm the job's end in time; "
            "check with `cellbot status`"
        )
    print(f"aborted job {reply.job_id}; field off" if reply.accepted else f"nothing to abort: {reply.error}")
    return 0


def status_report(rig, sup, fw, beats: dict, alive: dict, job=None) -> str:
    """The text `cellbot status` prints."""
    lines = [f"rig {rig.name} on {rig.bus.router}"]
    if sup is None:
        lines.append("supervisor: not seen (is `cellbot up` running with this rig file?)")
    else:
        lines.append(
            f"supervisor: {'SAFE STOP' if sup.safe else 'running'}"
            + (f" ({sup.reason})" if sup.reason else "")
            + (f"  [priority {sup.priority}]" if sup.priority else "")
        )
        lines += [f"warning: {node}: {text}" for node, text in sup.warnings.items()]
    names = sorted(set(beats) | set(alive) | set(sup.nodes if sup else {}))
    for name in names:
        state = _node_state(name, sup, alive)
        beat = beats.get(name)
        extra = f"{beat.loop_hz:6.1f} Hz  {beat.detail}" if beat else "no heartbeat"
        if beat and (beat.priority or beat.deadline_misses):
            extra += f"  [priority {beat.priority or 'not asked'}, {beat.deadline_misses} deadline misses]"
        lines.append(f"  {name:<12} {state:<9} {extra}")
    if job is not None:
        lines.append(
            f"job: {job.kind} {job.job_id} {job.state}"
            + (f" {job.k}/{job.total}" if job.total else "")
            + (f" ({job.error})" if job.error else "")
        )
    if fw is None and alive.get("link"):
        lines.append("firmware: the link node runs but has published no FirmwareStatus yet")
    elif fw is None:
        lines.append("firmware: no FirmwareStatus (is the link running?)")
    else:
        lines.append(
            f"firmware: link {fw.link}, state {fw.state}, fault {fw.fault}, uptime {fw.uptime_ms / 1000:.1f} s, "
            f"f {fw.frequency_hz:.2f} Hz heading {fw.heading_rad:.2f} rad amplitude {fw.amplitude:.2f}"
        )
        for group, counters in fw.counters.items():
            lines.append(f"  {group}: " + ", ".join(f"{k} {v}" for k, v in counters.items()))
        if fw.detail:
            lines.append(f"  detail: {fw.detail}")
    return "\n".join(lines)


def _replay(args) -> int:
    from .bus.zenoh_bus import Bus
    from .errors import UserError
    from .nodes.recorder import LogError, read_log
    from .nodes.replay import replay

    try:
        if args.list:
            per_key: dict[str, int] = {}
            for record in read_log(args.log):
                per_key[record.key] = per_key.get(record.key, 0) + 1
            for key, n in sorted(per_key.items()):
                print(f"{n:8d}  {key}")
            return 0
        rig = _rig(args)
        with Bus(rig.bus, "replay", as_router=args.as_router) as bus:
            time.sleep(BUS_SETTLE_S)  # let the session learn who subscribes before the first put
            counts = replay(
                args.log, bus.put_raw, rig=rig.name, speed=args.speed, include_commands=args.include_commands
            )
            time.sleep(BUS_SETTLE_S)  # deliver the last puts before the session closes
    except LogError as exc:
        raise UserError(str(exc)) from None
    except ValueError as exc:
        raise UserError(f"--speed: {exc}") from None
    print(f"replayed {counts.published} messages ({counts.skipped} skipped)")
    return 0
