"""Workflow commands: `cellbot demo`, `collect circular`, `track`, `iterate`, `report`.

Each runs on the rig its rig file names. A simulated rig runs in lockstep in
this process (fast, exact); a real rig (or a simulated one with --live) runs
through the live stack that `cellbot up` started: its controller node runs the
job (cellbot.workflow.bus_session). This module is a composition root, the one
place (with `cellbot sim`) where host and simulator are wired together.
"""

from __future__ import annotations

import argparse
import json
import math
from contextlib import contextmanager
from pathlib import Path

from ..errors import DataError, Interrupted, UserError
from ..output_paths import check_output, check_output_folder
from ..settings import MPC_MODES
from ..settings_file import option

# Options that set a job's fields (--sweeps, --size, --speed) are checked by the job's own settings
# (jobs.py), when the job is built, before anything runs; the others here.
SEED = option(int, minimum=0)


def register(sub) -> None:
    demo = sub.add_parser("demo", help="the paper's whole workflow on the simulated rig, with a report")
    demo.add_argument("--rig", default=None, help="rig file (default: the simulated rig)")
    demo.add_argument(
        "--scenario", default="", help="scenario file or shipped name (default: the default scenario)"
    )
    demo.add_argument(
        "--firmware",
        choices=["python", "avr"],
        default=None,
        help="firmware back end (default: the rig file's [sim] firmware)",
    )
    demo.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    demo.add_argument("--force", action="store_true", help="replace an earlier demo in the --out folder")
    demo.add_argument("--seed", type=SEED, default=None)
    demo.add_argument("--speed", type=float, default=15.0, help="reference speed, um/s (default 15)")
    demo.add_argument("--size", type=float, default=120.0, help="lemniscate half width, um (default 120)")
    demo.add_argument(
        "--quick", action="store_true", help="one heading sweep per frequency (a faster, rougher run)"
    )
    demo.add_argument(
        "--allow-infeasible",
        action="store_true",
        help="track even at a speed the learned model says no direction reaches (as the campaign does)",
    )
    demo.add_argument(
        "--oracle",
        action="store_true",
        help="also track with the default controller steering by the simulator's noise-free velocity "
        "(what no learned model could do better than)",
    )
    demo.set_defaults(func=_demo)

    collect = sub.add_parser("collect", help="record training data on a rig")
    kinds = collect.add_subparsers(dest="kind", required=True)
    circular = kinds.add_parser("circular", help="circular training: f = 1..f_max, heading sweeps")
    _rig_args(circular)
    circular.add_argument(
        "--out", required=True, help="dataset file to write (.npz); the run log goes beside it"
    )
    _force_arg(circular)
    circular.add_argument(
        "--sweeps", type=int, default=3, help="heading sweeps per frequency (default 3, at most 20)"
    )
    circular.add_argument(
        "--steps-per-sweep",
        type=int,
        default=160,
        help="headings per sweep, one control period each (default 160: 16 s at 10 Hz)",
    )
    circular.add_argument(
        "--recentre-radius-um",
        type=option(float, minimum=0.0),
        default=250.0,
        help="between sweeps, drive the cellbot back to its start when it is (or the coming "
        "sweep would take it) farther than this (default 250 um)",
    )
    circular.add_argument("--no-recentring", action="store_true", help="play the sweeps open loop only")
    circular.set_defaults(func=_collect)

    track = sub.add_parser("track", help="track a path with the MPC on a rig")
    _rig_args(track)
    track.add_argument(
        "--path", default="lemniscate", help="lemniscate, circle, or a CSV of x_um,y_um waypoints"
    )
    track.add_argument("--size", type=float, default=120.0, help="lemniscate half width / circle radius, um")
    track.add_argument(
        "--speed",
        type=_speed,
        default=15.0,
        help="reference speed, um/s, or auto: the fastest the model says is feasible at --margin",
    )
    track.add_argument(
        "--margin",
        type=float,
        default=0.8,
        help="--speed auto: this fraction of the model's top speed (mean less 2 sigma) along the "
        "path (default 0.8)",
    )
    track.add_argument(
        "--allow-infeasible",
        action="store_true",
        help="track even when the model says the path is too fast for the cellbot",
    )
    model = track.add_mutually_exclusive_group(required=True)
    model.add_argument("--model", help="model file from `cellbot learn fit`")
    model.add_argument("--no-gp", metavar="MODEL", help="naive MPC with this model's linear calibration only")
    track.add_argument(
        "--mode",
        choices=[m for m in MPC_MODES if m != "none"] + ["contouring"],
        default=None,
        help="GP use in the MPC, or contouring: follow the path and slow down when the cellbot "
        "cannot keep up (default: the rig file's [control] mode)",
    )
    _online_arg(track)
    track.add_argument("--out", required=True, help="run log to write (.npz)")
    _force_arg(track)
    track.set_defaults(func=_track)

    goto = sub.add_parser(
        "goto",
        help="go to a point among obstacles: plan a path, track it with the "
        "constrained MPC, replan when the cellbot strays",
    )
    _rig_args(goto)
    goto.add_argument(
        "--goal", required=True, type=_point, metavar="X_UM,Y_UM", help="where to, stage frame (um)"
    )
    goto.add_argument(
        "--obstacles",
        default="",
        metavar="FILE",
        help="keep-out zones: CSV x_um,y_um,radius_um, or TOML [[circle]] / [[polygon]]; auto: the cells and "
        "debris vision sees in the frame (saved beside the run log as <log>.obstacles.csv)",
    )
    goto.add_argument(
        "--keep-out-probability",
        type=_probability,
        default=None,
        metavar="P",
        help="chance constraints: each keep-out zone holds with this probability; 0.5 leaves them "
        "untightened (default: the rig file's [control] keep_out_probability)",
    )
    goto.add_argument("--model", default="", help="model file (default: the rig file's [control] model)")
    goto.add_argument("--speed", type=_speed, default=10.0, help="path speed, um/s (default 10)")
    goto.add_argument("--out", required=True, help="run log to write (.npz)")
    goto.add_argument("--json", action="store_true", help="print the outcome as JSON")
    goto.set_defaults(func=_goto)

    iterate = sub.add_parser("iterate", help="iterative training: track, add the new samples, refit")
    _rig_args(iterate)
    iterate.add_argument("--model", required=True)
    iterate.add_argument("--path", default="lemniscate")
    iterate.add_argument("--speed", type=float, default=15.0)
    _online_arg(iterate)
    iterate.add_argument("--out", required=True, help="refitted model file to write")
    _force_arg(iterate)
    iterate.set_defaults(func=_iterate)

    report = sub.add_parser("report", help="report (figures, tables, summary.json) of tracking runs")
    report.add_argument("runs", nargs="+", help="run logs (.npz) from `cellbot track`")
    report.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="STAGE=FILE",
        help="models to score, e.g. circular=model.npz (repeatable)",
    )
    report.add_argument("--heldout", help="run log whose data scores the models")
    report.add_argument("--out", required=True, help="report folder")
    report.set_defaults(func=_report)


def _rig_args(parser) -> None:
    parser.add_argument("--rig", default=None, help="rig file (default: the simulated rig)")
    parser.add_argument(
        "--live",
        action="store_true",
        help="run through the live stack (`cellbot up`) even on a simulated rig",
    )
    parser.add_argument("--scenario", default="", help="simulated rig only: scenario file or shipped name")
    parser.add_argument("--seed", type=SEED, default=None, help="simulated rig only")


def _force_arg(parser) -> None:
    parser.add_argument("--force", action="store_true", help="replace --out (and its run log) if it exists")


def _online_arg(parser) -> None:
    parser.add_argument(
        "--online",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="learn the GP during the run, guarded; the updated model goes beside the run log as "
        "<log>.model.npz (default: the rig file's [control] online, off when unset)",
    )


def _online(args, rig, mode: str) -> bool:
    online = rig.control.online if args.online is None else args.online
    if online and mode == "none":
        if args.online:
            raise UserError("--online needs the GP: the naive MPC (--no-gp) has none; drop one of them")
        return False  # the rig file's default does not apply to the naive MPC
    return online


def _load_rig(path):
    from ..rig import load_rig

    return load_rig(path)


@contextmanager
def _progress():
    """A rich progress display; yields a factory of per-stage callbacks."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("{task.description:<40}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()
    ) as progress:

        def stage(name: str):
            task = None

            def on_period(k: int, total: int) -> None:
                nonlocal task
                if task is None:
                    task = progress.add_task(name, total=total)
                progress.update(task, completed=k, total=total)  # a run's periods may grow

            return on_period

        yield stage


def _runs_here(args, rig) -> bool:
    """Whether jobs run in this process (a simulated rig in lockstep), whose executor checks them too."""
    return rig.simulated and not args.live


@contextmanager
def _executor(args, rig, obstacle_circles=()):
    """Where jobs run: the simulated rig in lockstep here, or the live stack's controller node.
    obstacle_circles (keep-out circles) are added to a simulated rig's scenario: solid, drawn, counted."""
    if _runs_here(args, rig):
        from ..sim.scenario import load, load_default, with_obstacle_cells
        from .jobs import LocalExecutor
        from .lockstep import LockstepRig

        name = args.scenario or rig.sim.scenario
        scenario = with_obstacle_cells(
            load(name) if name else load_default(), [(*c.center_um, c.radius_um) for c in obstacle_circles]
        )
        with LockstepRig(rig, scenario, firmware=rig.sim.firmware, seed=args.seed) as session:
            yield LocalExecutor(session, rig)
    else:
        from .bus_session import BusExecutor

        with BusExecutor(rig) as executor:
            yield executor


def _demo(args) -> int:
    from .demo import CONTROLLERS, ORACLE, DemoSettings, run_demo

    rig = _load_rig(args.rig)
    if not rig.simulated:
        raise UserError(f"{rig.source} is a real rig; the demo runs on a simulated one (omit --rig)")
    check_output_folder(args.out, force=args.force)
    settings = DemoSettings(
        out=Path(args.out),
        scenario=args.scenario,
        firmware=args.firmware or rig.sim.firmware,
        seed=args.seed,
        path=_path_spec(size_um=args.size, speed_um_s=args.speed),
        sweeps=1 if args.quick else 3,
        allow_infeasible=args.allow_infeasible,
        controllers=(*CONTROLLERS, ORACLE) if args.oracle else tuple(CONTROLLERS),
    )
    with _progress() as stage:
        summary = run_demo(rig, settings, progress=stage)
    print(_headline(summary))
    print(f"report: {Path(args.out) / 'report' / 'report.md'}")
    return 0


def _headline(summary: dict) -> str:
    parts = [
        f"{label}: mean {m['mean_error_um']:.2f} um, max {m['max_error_um']:.2f} um"
        + (f" (stopped: {m['stopped']})" if "stopped" in m else "")
        for label, m in summary["tracking"].items()
    ]
    return "\n".join(parts)


def _path_spec(**fields):
    """A PathSpec from options; its bounds (jobs.py) checked now, naming the option."""
    from .jobs import PathSpec

    try:
        return PathSpec(**fields)
    except ValueError as exc:
        raise UserError(_option_names(str(exc))) from None


def _option_names(message: str) -> str:
    """A settings message in the words of the options that set them."""
    for field, flag in (
        ("size_um", "--size"),
        ("speed_um_s", "--speed"),
        ("sweeps", "--sweeps"),
        ("steps_per_sweep", "--steps-per-sweep"),
        ("radius_um", "--recentre-radius-um"),
    ):
        message = message.replace(f"{field} = ", f"{flag} ")
    return message


def _outputs(args, *paths: Path, inputs=()) -> None:
    """Every file the command will write, checked before it starts."""
    for path in paths:
        check_output(path, inputs=inputs, force=args.force)


def _collect(args) -> int:
    from .jobs import JobSpec
    from .recentring import RecentringSettings
    from .steps import collect_circular, run_log_of

    rig = _load_rig(args.rig)
    out = Path(args.out).absolute()
    try:
        recentring = RecentringSettings(enabled=not args.no_recentring, radius_um=args.recentre_radius_um)
        JobSpec("circular", str(out), sweeps=args.sweeps, steps_per_sweep=args.steps_per_sweep)
    except ValueError as exc:
        raise UserError(_option_names(str(exc))) from None
    _outputs(args, out, run_log_of(out))
    with _executor(args, rig) as executor, _progress() as stage:
        try:
            _, dataset = collect_circular(
                executor,
                out,
                sweeps=args.sweeps,
                steps_per_sweep=args.steps_per_sweep,
                recentring=recentring,
                on_period=stage("circular training"),
            )
        except (
            KeyboardInterrupt
        ) as exc:  # live: JobInterrupted says whether the controller confirmed the abort
            raise Interrupted(_joined(exc, _kept_after_interrupt(out))) from None
    print(f"{len(dataset)} samples -> {out}")
    return 0


def _joined(interrupt: KeyboardInterrupt, kept: str) -> str:
    return f"{interrupt}; {kept}" if str(interrupt) else kept


def _kept_after_interrupt(out: Path) -> str:
    """Turn an interrupted collection's run log into its dataset; say what was kept."""
    from .runlog import RunLog
    from .steps import run_log_of

    log_path = run_log_of(out)
    try:
        log = RunLog.load(log_path)
        dataset = log.to_dataset()
    except DataError as exc:
        return f"nothing to keep ({exc})"
    if not len(dataset):
        return f"after {len(log)} periods: kept the run log {log_path}, too short for samples; collect again"
    dataset.save(out)
    return (
        f"after {len(log)} periods: kept the run log {log_path} and its {len(dataset)} samples "
        f"as the dataset {out} (fit it with `cellbot learn fit {out.name} --out model.npz`, or collect again)"
    )


def _load_model(path):
    from ..learning.model import CellbotModel

    return CellbotModel.load(path)


def _track(args) -> int:
    from .jobs import check_job
    from .steps import track, track_job

    rig = _load_rig(args.rig)
    model_path = Path(args.model or args.no_gp).absolute()
    _load_model(model_path)  # a bad file fails here, with its name, before the rig moves
    mode = "none" if args.no_gp else (args.mode or rig.control.mode)
    online = _online(args, rig, mode)
    spec = _path_spec(
        name=args.path, size_um=args.size, speed_um_s=1.0 if args.speed == "auto" else args.speed
    )
    out = Path(args.out).absolute()
    _outputs(args, out, inputs=[model_path])
    if not 0 < args.margin <= 1:
        raise UserError(f"--margin {args.margin}: give a fraction in (0, 1], e.g. 0.8")
    job = track_job(model_path, mode, spec, out, online, args.allow_infeasible)
    spec = _feasible_path(
        spec,
        check_job(
            job, rig, margin=args.margin, speed_auto=args.speed == "auto", warn=not _runs_here(args, rig)
        ),
        rig,
        args,
        contouring=mode == "contouring",
    )
    with _executor(args, rig) as executor, _progress() as stage:
        try:
            log, metrics = track(
                executor,
                model_path,
                mode,
                spec,
                out,
                online=online,
                allow_infeasible=args.allow_infeasible,
                on_period=stage(f"track ({mode}{', online' if online else ''})"),
            )
        except KeyboardInterrupt as exc:
            kept = (
                f"the run so far is in {out} (`cellbot report` reads it)"
                if out.exists()
                else "nothing recorded yet"
            )
            raise Interrupted(_joined(exc, kept)) from None
    print(json.dumps(metrics.to_dict(), indent=1))
    if online:
        _print_online(log, out)
    return 0


def _speed(text: str):
    """--speed: a positive number of um/s, or auto."""
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a speed; give um/s, e.g. 15, or auto") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text} is not finite; give a speed in um/s, or auto")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text}: give a positive speed in um/s, or auto")
    return value


def _feasible_path(spec, schedule, rig, args, *, contouring: bool):
    """The path spec at a speed the model says the cellbot can hold (--speed auto picks it) by the job's
    schedule (jobs.check_job); an infeasible one stops here, before the rig moves, unless contouring
    (which slows down) or --allow-infeasible."""
    from dataclasses import replace

    if args.speed == "auto":
        speed = schedule.auto_speed_um_s
        if speed <= 0:
            raise UserError(
                "the model gives no speed the cellbot can hold along the whole path (top speed 0 "
                f"along {schedule.speeds.slowest_direction_deg:.0f} deg); relearn the model or change the path"
            )
        print(
            f"speed auto: {speed:.2f} um/s ({100 * args.margin:.0f} % of the slowest top speed along the path)"
        )
        auto = replace(spec, speed_um_s=speed)
        auto.build(None, rig.workspace)  # the slower path may take longer than a job may run
        return auto
    problem = schedule.problem
    if problem is None:
        return spec
    if contouring or args.allow_infeasible:
        print(
            f"warning: infeasible schedule: {problem.message()}; "
            + (
                "contouring slows down where it must"
                if contouring
                else "tracking anyway (--allow-infeasible)"
            )
        )
        return spec
    raise UserError(
        f"infeasible schedule: {problem.message()}; use --speed auto ({schedule.auto_speed_um_s:.1f} um/s at "
        f"--margin {args.margin:g}), --mode contouring to follow the path more slowly, or --allow-infeasible"
    )


FRAME_TRIES = 20  # --obstacles auto: frames the simulated camera may drop in a row


def _point(text: str) -> tuple[float, float]:
    """--goal X_UM,Y_UM."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give X_UM,Y_UM, e.g. 120,-40") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"{text!r}: give finite X_UM,Y_UM")
    return x, y


def _probability(text: str) -> float:
    """--keep-out-probability P."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.5 <= value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give a probability in [0.5, 1), e.g. 0.95")
    return value


def _goto(args) -> int:
    from ..control.constraints import Workspace
    from ..control.obstacle_files import load_obstacles
    from .jobs import JobSpec
    from .steps import PathSpec, goto_outcome

    rig = _load_rig(args.rig)
    if args.speed == "auto":
        raise UserError("--speed auto is for `cellbot track`; give goto a speed in um/s, e.g. --speed 10")
    model_path = args.model or rig.control.model
    if not model_path:
        raise UserError(f"no model: give --model or set [control] model in {rig.source}")
    model_path = Path(model_path).absolute()
    _load_model(model_path)
    auto = args.obstacles == "auto"
    obstacles_file = str(Path(args.obstacles).absolute()) if args.obstacles and not auto else ""

    def keep_out(obstacles_file: str) -> Workspace:
        try:
            circles, polygons = load_obstacles(obstacles_file) if obstacles_file else ((), ())
            return Workspace(circles=circles, polygons=polygons, robot_radius_um=rig.control.robot_radius_um)
        except ValueError as exc:
            raise UserError(str(exc)) from None

    workspace = keep_out(obstacles_file)  # a bad file is refused before the rig opens
    with _executor(args, rig, workspace.circles) as executor, _progress() as stage:
        if auto:
            obstacles_file = _seen_obstacles_file(executor, rig, Path(args.out).absolute())
            workspace = keep_out(obstacles_file)
        spec = JobSpec(
            "goto",
            str(Path(args.out).absolute()),
            model_path=str(model_path),
            mode=rig.control.mode,
            path=PathSpec(speed_um_s=args.speed),
            name=Path(args.out).stem,
            goal_um=args.goal,
            obstacles_file=obstacles_file,
            keep_out_probability=args.keep_out_probability,
        )
        try:
            log = executor.run(spec, stage("goto"))
        except ValueError as exc:  # no path (start or goal in an obstacle, closed off): nothing moved
            raise UserError(str(exc)) from None
        contacts = _contacts(executor)
    outcome = goto_outcome(log, workspace, args.goal)
    if contacts is not None:
        outcome["contacts"] = contacts
    print(
        json.dumps(outcome, indent=1)
        if args.json
        else f"{'reached' if outcome['reached_goal'] else 'did not reach'} the goal; min clearance "
        f"{outcome['min_clearance_um']:.1f} um"
    )
    return 0 if outcome["reached_goal"] else 1


def _seen_obstacles_file(executor, rig, out: Path) -> str:
    """--obstacles auto: the obstacles vision sees now, written beside the run log (empty: none seen)."""
    from ..vision.obstacles import SeenObstacle

    seen: list[SeenObstacle] = (
        _obstacles_in_frame(executor, rig) if _lockstep(executor) else _obstacles_on_the_bus(executor, rig)
    )
    if not seen:
        return ""
    path = out.with_name(out.stem + ".obstacles.csv")
    path.write_text(
        "x_um,y_um,radius_um\n" + "".join(f"{o.x_um:.3f},{o.y_um:.3f},{o.radius_um:.3f}\n" for o in seen)
    )
    return str(path)


def _lockstep(executor):
    """The lockstep rig an executor runs on (None: the live stack)."""
    from .jobs import LocalExecutor
    from .lockstep import LockstepRig

    if isinstance(executor, LocalExecutor) and isinstance(executor.session, LockstepRig):
        return executor.session
    return None


def _obstacles_in_frame(executor, rig):
    """The simulated camera's whole frame now, searched (the cellbot, where vision has it, left out)."""
    from ..vision import PixelToStage
    from ..vision.obstacles import ObstacleFinder
    from .experiment import wait_until_seen

    session = _lockstep(executor)
    cellbot = wait_until_seen(session).position_um
    frames = (session.full_frame() for _ in range(FRAME_TRIES))
    pixels = next((f for f in frames if f is not None), None)
    if pixels is None:
        raise UserError(f"--obstacles auto: the camera dropped {FRAME_TRIES} frames in a row; try again")
    finder = ObstacleFinder.from_settings(rig.obstacles, PixelToStage.from_settings(rig.calibration))
    return finder.find(pixels, cellbot_um=cellbot, cellbot_radius_um=rig.control.robot_radius_um)


def _obstacles_on_the_bus(executor, rig):
    """The newest Obstacles vision publishes on the live stack's bus."""
    from ..bus.messages import Obstacles
    from ..vision.obstacles import SeenObstacle

    period = rig.obstacles.publish_period_s
    if not period:
        raise UserError(
            f"--obstacles auto: vision publishes no obstacles ([obstacles] publish_period_s = 0 in "
            f"{rig.source}); set it, e.g. 5, or give an obstacle file"
        )
    message = executor.bus.subscribe(Obstacles, newest_only=True).get(timeout_s=2 * period + 1.0)
    if message is None:
        raise UserError(
            f"--obstacles auto: no obstacles from vision within {2 * period + 1.0:g} s; check `cellbot status` "
            "(vision running?) or give an obstacle file"
        )
    return [SeenObstacle(x, y, r) for x, y, r in zip(message.x_um, message.y_um, message.radius_um)]


def _contacts(executor) -> int | None:
    """Times the cellbot touched an obstacle cell (simulated rig in lockstep; None elsewhere)."""
    session = _lockstep(executor)
    return None if session is None else session.contacts


def _iterate(args) -> int:
    from .jobs import JobSpec, check_job
    from .steps import iterate, run_log_of, track

    rig = _load_rig(args.rig)
    model_path = Path(args.model).absolute()
    model = _load_model(model_path)
    spec = _path_spec(name=args.path, speed_um_s=args.speed)
    out = Path(args.out).absolute()
    online = _online(args, rig, rig.control.mode)
    run_path = run_log_of(out)
    _outputs(args, out, run_path, inputs=[model_path])
    check_job(
        JobSpec(
            "track",
            str(run_path),
            model_path=str(model_path),
            mode=rig.control.mode,
            online=online,
            path=spec,
        ),
        rig,
        warn=not _runs_here(args, rig),
    )
    with _executor(args, rig) as executor, _progress() as stage:
        log, _ = track(
            executor,
            model_path,
            rig.control.mode,
            spec,
            run_path,
            online=online,
            on_period=stage("track for iterative training"),
        )
    refined, added = iterate(model, [log])
    refined.save(out)
    if online:
        _print_online(log, run_path)
    print(f"added {added} new samples; model -> {out}")
    return 0


def _print_online(log, run_path: Path) -> None:
    from .experiment import online_model_path

    counts = log.metadata["online"]["counts"]
    refused = ", ".join(f"{n} {kind}" for kind, n in counts.items() if kind not in ("learned", "held back"))
    print(
        f"online: learned {counts.get('learned', 0)} samples, held back {counts.get('held back', 0)}"
        f"{', refused ' + refused if refused else ''}; model -> {online_model_path(run_path)}"
    )


def _report(args) -> int:
    from .report import ExperimentRecord, write_report
    from .runlog import RunLog

    runs = {Path(p).stem.removeprefix("track_"): RunLog.load(p) for p in args.runs}
    for path, log in zip(args.runs, runs.values()):
        if log.metadata.get("kind", "track") != "track":
            raise UserError(
                f"{path}: is a {log.metadata['kind']} run log; `cellbot report` takes tracking runs "
                "from `cellbot track` (fit circular training with `cellbot learn fit`)"
            )
    heldout = RunLog.load(args.heldout).to_dataset() if args.heldout else None
    models = {}
    for item in args.model:
        stage, sep, path = item.partition("=")
        if not sep:
            raise UserError(f"--model {item!r}: give STAGE=FILE, e.g. circular=model.npz")
        models[stage] = _load_model(path)
    check_output_folder(args.out, force=True)
    record = ExperimentRecord(runs=runs, models=models, evaluation=heldout)
    write_report(record, Path(args.out))
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0
