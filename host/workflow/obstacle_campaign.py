"""The obstacle campaign: goto runs among random obstacle fields, chance-constrained and nominal side by side.

`cellbot campaign --obstacles N` runs this mode of the scenario campaign
(cellbot.workflow.campaign: the same draws, workers, campaign.json and report.md).
Per drawn scenario, `draw_fields` places N obstacle fields from the distribution's
[obstacle_field] section (sim/scenarios/distribution.toml), each saved as an
obstacle CSV with its goal, and each one the planner can cross. A worker
(`run_fields`) trains the scenario's model once (circular training, as the
tracking campaign does) and runs `cellbot goto` on every field twice, on the same
seed: with the chance constraints at the rig file's probability ("chance") and
with the constraints untightened (probability 0.5, z = 0: "nominal"). Each run
reports what `cellbot goto --json` does, plus the contacts the simulator's
physics counted. This is a composition root: it wires host and simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..control.constraints import KeepOutCircle, Workspace
from ..control.planner import PlanningError, plan_path
from ..rig import RigConfig

NOMINAL_PROBABILITY = 0.5  # z = 0: the keep-out constraints untightened
VARIANTS = ("chance", "nominal")  # the rig file's keep_out_probability, and NOMINAL_PROBABILITY
OUTCOME_KEYS = ("reached_goal", "time_to_goal_s", "min_clearance_um", "min_true_clearance_um", "contacts")


@dataclass(frozen=True)
class FieldRun:
    """One obstacle field of a scenario, as plain data a worker can run."""

    run: int
    obstacles_file: str
    goal_um: tuple[float, float]
    count: int


def draw_fields(distribution, seed: int, index: int, scenario, rig: RigConfig, runs: int, folder: Path):
    """`runs` obstacle fields for scenario `index`, each saved as folder/<index>_field_<run>.csv."""
    start = (scenario.physics.start_x_um, scenario.physics.start_y_um)

    def crossable(field) -> bool:
        try:
            plan_path(start, field.goal_um, _workspace(field.circles, rig))
        except PlanningError:
            return False
        return True

    fields = []
    for run in range(runs):
        field = distribution.obstacle_field(seed, index, run, start, crossable)
        path = folder / f"{index:03d}_field_{run:02d}.csv"
        path.write_text(
            "x_um,y_um,radius_um\n" + "".join(f"{x!r},{y!r},{r!r}\n" for x, y, r in field.circles)
        )
        fields.append(FieldRun(run, str(path), field.goal_um, len(field.circles)))
    return tuple(fields)


def _workspace(circles, rig: RigConfig) -> Workspace:
    return Workspace(
        circles=tuple(KeepOutCircle((x, y), r) for x, y, r in circles),
        robot_radius_um=rig.control.robot_radius_um,
    )


def run_fields(job, rig: RigConfig) -> dict:
    """Circular training and fit on the job's scenario, then every field with both variants."""
    from ..control.obstacle_files import load_obstacles
    from ..sim.scenario import load, with_obstacle_cells
    from . import steps
    from .jobs import JobSpec, LocalExecutor
    from .lockstep import LockstepRig

    out = Path(job.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = load(job.scenario_file)
    with LockstepRig(rig, scenario, firmware=job.firmware, seed=scenario.seed) as session:
        _, circular = steps.collect_circular(
            LocalExecutor(session, rig), out / "circular.npz", sweeps=1 if job.quick else 3
        )
    model_path = out / "model_circular.npz"
    steps.fit_model([circular], rig).save(model_path)
    runs = []
    for field in job.fields:
        circles, _ = load_obstacles(field.obstacles_file)
        workspace = Workspace(circles=circles, robot_radius_um=rig.control.robot_radius_um)
        world = with_obstacle_cells(scenario, [(*c.center_um, c.radius_um) for c in circles])
        seed = scenario.seed + 1 + field.run  # both variants meet the same noise
        entry: dict = {
            "run": field.run,
            "obstacles": field.count,
            "goal_um": list(field.goal_um),
            "rerun": {},
        }
        for variant in VARIANTS:
            probability = None if variant == "chance" else NOMINAL_PROBABILITY
            log_path = out / f"goto_{field.run:02d}_{variant}.npz"
            spec = JobSpec(
                "goto",
                str(log_path),
                model_path=str(model_path),
                mode=rig.control.mode,
                path=steps.PathSpec(speed_um_s=job.speed_um_s),
                name=log_path.stem,
                goal_um=field.goal_um,
                obstacles_file=field.obstacles_file,
                keep_out_probability=probability,
            )
            entry["rerun"][variant] = _rerun(job, field, seed, model_path, log_path, probability)
            try:
                with LockstepRig(rig, world, firmware=job.firmware, seed=seed) as session:
                    log = LocalExecutor(session, rig).run(spec)
                    contacts = session.contacts
            except Exception as exc:  # one failed run must not lose the others; counted by cause
                entry[variant] = {
                    "failure": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                }
                continue
            entry[variant] = {**steps.goto_outcome(log, workspace, field.goal_um), "contacts": contacts}
        runs.append(entry)
    return {"goto": runs}


def _rerun(job, field: FieldRun, seed: int, model_path: Path, log_path: Path, probability) -> str:
    return (
        f"cellbot goto --scenario {job.scenario_file} --seed {seed} --obstacles {field.obstacles_file} "
        # --goal=: a goal with a negative x would read as an option; full precision: a rounded goal or
        # speed would be another run
        f"--goal={field.goal_um[0]!r},{field.goal_um[1]!r} --model {model_path} --speed {job.speed_um_s!r}"
        + (f" --keep-out-probability {probability:g}" if probability is not None else "")
        + (f" --rig {job.rig_file}" if job.rig_file else "")
        + f" --out {log_path} --json"
    )


def summarize(done: list[dict]) -> dict:
    """Per variant over every goto run: contacts, reached-goal rate, time to goal, clearances, failures."""
    runs = [run for entry in done for run in entry.get("goto", [])]
    stats = {}
    for variant in VARIANTS:
        ran = [r[variant] for r in runs if variant in r and "failure" not in r[variant]]
        failed = [r[variant]["failure"] for r in runs if variant in r and "failure" in r[variant]]
        times = [o["time_to_goal_s"] for o in ran if o["reached_goal"]]
        clearance = [o["min_true_clearance_um"] for o in ran if o.get("min_true_clearance_um") is not None]
        stats[variant] = {
            "runs": len(ran) + len(failed),
            "contacts": int(sum(o["contacts"] for o in ran)),
            "runs_with_contact": sum(o["contacts"] > 0 for o in ran),
            "reached_goal_rate": sum(o["reached_goal"] for o in ran) / max(len(ran) + len(failed), 1),
            "time_to_goal_s": _median_p90(times),
            "min_true_clearance_um": {
                **_median_p90(clearance),
                "worst": float(min(clearance)) if clearance else None,
            },
            "failures": {cause: failed.count(cause) for cause in sorted(set(failed))},
        }
    return {"runs": len(runs), "obstacles_per_run": _median_p90([r["obstacles"] for r in runs]), **stats}


def _median_p90(values) -> dict:
    if not values:
        return {"median": None, "p90": None}
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90))}


def markdown(c: dict) -> list[str]:
    """The report's goto table: one row per variant."""
    g = c["goto"]
    lines = [
        f"## Goto among obstacles ({g['runs']} fields, obstacles per field median "
        f"{_num(g['obstacles_per_run']['median'], '%.0f')}; both variants on every field, same seed)",
        "",
        "| constraints | runs | contacts (runs with one) | reached goal | time to goal median / p90 (s) "
        "| min true clearance median / p90 / worst (um) | failed runs |",
        "|---|---|---|---|---|---|---|",
    ]
    for variant in VARIANTS:
        s = g[variant]
        clear = s["min_true_clearance_um"]
        lines.append(
            f"| {variant} | {s['runs']} | {s['contacts']} ({s['runs_with_contact']}) "
            f"| {100 * s['reached_goal_rate']:.0f} % "
            f"| {_num(s['time_to_goal_s']['median'])} / {_num(s['time_to_goal_s']['p90'])} "
            f"| {_num(clear['median'])} / {_num(clear['p90'])} / {_num(clear['worst'])} "
            f"| {sum(s['failures'].values())} |"
        )
    failures = {cause: n for v in VARIANTS for cause, n in g[v]["failures"].items()}
    if failures:
        lines += ["", "Failed runs by cause: " + "; ".join(f"{cause} ({n})" for cause, n in failures.items())]
    lines += [
        "",
        "chance: the keep-out constraints tightened to hold with the rig file's probability; nominal: "
        f"untightened (probability {NOMINAL_PROBABILITY:g}). Contacts are the simulator's physics' count; the "
        "clearance is the rig file's cellbot outline (robot_radius_um) to the obstacle edges, true positions.",
    ]
    return lines


def _num(value, fmt: str = "%.2f") -> str:
    return "-" if value is None else fmt % value
