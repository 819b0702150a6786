"""`cellbot campaign`: the whole workflow on scenarios drawn from a distribution, in parallel, with a report."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import UserError


def register(sub) -> None:
    from .demo import CONTROLLERS, ORACLE

    p = sub.add_parser(
        "campaign", help="the workflow on N drawn scenarios (simulated rig), with campaign.json and report.md"
    )
    p.add_argument("--scenarios", type=int, default=4, help="how many scenarios to draw (default 4)")
    p.add_argument("--seed", type=int, default=1, help="seed of the draws (default 1)")
    p.add_argument(
        "--controllers",
        nargs="+",
        choices=[*CONTROLLERS, ORACLE],
        default=list(CONTROLLERS),
        help=f"controllers to compare (naive always runs; default: all but {ORACLE}, the default controller "
        "steering by the simulator's noise-free velocity: what no learned model could do better than)",
    )
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: the CPU count)")
    p.add_argument("--quick", action="store_true", help="one heading sweep per frequency (faster, rougher)")
    p.add_argument("--out", default="out/campaign", help="output folder (default out/campaign)")
    p.add_argument(
        "--cluster",
        default="",
        metavar="ADDRESS",
        help="run on this dask.distributed scheduler (e.g. tcp://host:8786) instead of local workers",
    )
    p.add_argument(
        "--distribution", default="", help="distribution file (default sim/scenarios/distribution.toml)"
    )
    p.add_argument(
        "--obstacles",
        type=int,
        default=0,
        metavar="FIELDS",
        help="goto runs instead of tracking: per scenario, FIELDS random obstacle fields, each run with the "
        "chance-constrained and the nominal keep-out constraints (runs = scenarios x FIELDS)",
    )
    p.add_argument("--rig", default=None, help="simulated rig file (default: the simulated rig)")
    p.set_defaults(func=_campaign)


def _campaign(args) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..rig import SettingsError, load_rig
    from ..sim.scenario import ScenarioError
    from .campaign import CampaignSettings, run_campaign

    if args.scenarios < 1:
        raise UserError(f"--scenarios {args.scenarios}: give at least 1")
    if args.obstacles < 0:
        raise UserError(
            f"--obstacles {args.obstacles}: give a number of obstacle fields per scenario, e.g. 5"
        )
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise UserError(f"--jobs {jobs}: give at least 1 worker")
    try:
        rig = load_rig(args.rig)
    except SettingsError as exc:
        raise UserError(str(exc)) from None
    if not rig.simulated:
        raise UserError(f"{rig.source} is a real rig; a campaign runs on simulated ones (omit --rig)")
    settings = CampaignSettings(
        out=Path(args.out),
        scenarios=args.scenarios,
        seed=args.seed,
        controllers=tuple(args.controllers),
        jobs=jobs,
        quick=args.quick,
        cluster=args.cluster,
        distribution=args.distribution,
        firmware=rig.sim.firmware,
        obstacle_fields=args.obstacles,
    )
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()
    ) as progress:
        task = progress.add_task(f"campaign: {args.scenarios} scenarios", total=args.scenarios)
        try:
            campaign = run_campaign(settings, rig, on_done=lambda k, n: progress.update(task, completed=k))
        except (ScenarioError, RuntimeError, OSError) as exc:
            raise UserError(str(exc)) from None
    if args.obstacles:
        g = campaign["goto"]
        print(
            f"{g['runs']} goto runs: contacts {g['chance']['contacts']} with the chance constraints, "
            f"{g['nominal']['contacts']} nominal; reached the goal {100 * g['chance']['reached_goal_rate']:.0f} % "
            f"/ {100 * g['nominal']['reached_goal_rate']:.0f} %; {campaign['failures']['count']} scenarios failed"
        )
        print(f"report: {Path(args.out) / 'report.md'}")
        return 0
    default = campaign["controllers"].get(campaign["default_controller"], {})
    print(
        f"default controller {campaign['default_controller']}: beats naive on "
        f"{100 * default.get('win_rate_vs_naive', 0):.0f} % of {campaign['scenarios']} scenarios; "
        f"{campaign['failures']['count']} failed"
    )
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0
