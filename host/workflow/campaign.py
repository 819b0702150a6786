"""A scenario campaign: the whole workflow on many drawn scenarios, the evidence a control change is judged by.

`run_campaign` draws N scenarios from a distribution (cellbot.sim.distribution),
saves each one, runs `run_demo` on every one in lockstep in worker processes
(or on a dask.distributed cluster), and writes `campaign.json` and `report.md`
with plots: per controller the median / p90 / worst of the mean and max
error, the share of scenarios it beats the naive MPC on, failures by cause,
model error and sigma coverage. Any scenario reruns alone with the command in
its entry (`cellbot demo --scenario ...`). With `obstacle_fields` > 0 the
same campaign runs goto among random obstacle fields instead of tracking
(cellbot.workflow.obstacle_campaign: per variant of the keep-out constraints,
contacts, reached-goal rate, time to goal, clearance; every run's rerun command in
its entry). This is a composition root: it wires host and simulator, like
`cellbot demo`.
"""

from __future__ import annotations

import json
import os
import platform
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .. import __version__  # noqa: E402
from ..rig import RigConfig, load_rig  # noqa: E402
from ..supervised_process import end_with_parent  # noqa: E402
from . import obstacle_campaign  # noqa: E402
from .demo import CONTROLLERS, ORACLE, DemoSettings, default_controller, run_demo  # noqa: E402
from .report import improvements_vs_naive  # noqa: E402
from .steps import PathSpec  # noqa: E402

CAMPAIGN_VERSION = 1
WORSE_TOLERANCE_PCT = 5.0  # "never worse than naive": at most this much higher mean error


@dataclass
class CampaignSettings:
    out: Path = Path("out/campaign")
    scenarios: int = 4
    seed: int = 1
    controllers: tuple[str, ...] = tuple(CONTROLLERS)
    jobs: int = 2
    quick: bool = False  # one heading sweep per frequency in circular training
    cluster: str = ""  # dask.distributed scheduler address; empty: local worker processes
    distribution: str = ""  # distribution file; empty: sim/scenarios/distribution.toml
    firmware: str = "python"
    obstacle_fields: int = 0  # goto runs among random obstacle fields per scenario; 0: track the lemniscate


@dataclass(frozen=True)
class ScenarioJob:
    """One scenario's workflow, as plain data a worker process (or cluster worker) can run."""

    index: int
    scenario_file: str
    out: str
    rig_file: str
    speed_um_s: float
    size_um: float
    quick: bool
    controllers: tuple[str, ...]
    firmware: str
    fields: tuple[
        obstacle_campaign.FieldRun, ...
    ] = ()  # goto among these obstacle fields instead of tracking

    @property
    def rerun(self) -> str:
        return (
            f"cellbot demo --scenario {self.scenario_file} --speed {float(self.speed_um_s)!r} "
            f"--size {float(self.size_um)!r}"  # full precision: a rounded speed is another run
            + " --allow-infeasible"
            + (" --quick" if self.quick else "")
            + (" --oracle" if ORACLE in self.controllers else "")
            + (f" --rig {self.rig_file}" if self.rig_file else "")
            + f" --out {self.out}"
        )


def plan(settings: CampaignSettings, rig: RigConfig) -> list[ScenarioJob]:
    """Draw the scenarios, save each under out/scenarios/, and describe each one's workflow."""
    from ..sim.distribution import DEFAULT_DISTRIBUTION, ScenarioDistribution

    distribution = ScenarioDistribution.load(settings.distribution or DEFAULT_DISTRIBUTION)
    folder = settings.out / "scenarios"
    folder.mkdir(parents=True, exist_ok=True)
    jobs = []
    for index in range(settings.scenarios):
        draw = distribution.draw(settings.seed, index, rig.control.f_max_hz)
        path = folder / f"{index:03d}.toml"
        draw.scenario.dump(path)
        fields = obstacle_campaign.draw_fields(
            distribution, settings.seed, index, draw.scenario, rig, settings.obstacle_fields, folder
        )
        jobs.append(
            ScenarioJob(
                index,
                str(path),
                str(settings.out / "runs" / f"{index:03d}"),
                rig.source,
                draw.path_speed_um_s,
                draw.path_size_um,
                settings.quick,
                settings.controllers,
                settings.firmware,
                fields,
            )
        )
    return jobs


def run_scenario(job: ScenarioJob) -> dict:
    """The workflow on one scenario; never raises: a failure is reported with its cause."""
    from threadpoolctl import threadpool_limits

    entry = {
        "index": job.index,
        "scenario_file": job.scenario_file,
        "speed_um_s": job.speed_um_s,
        "size_um": job.size_um,
        "rerun": job.rerun,
    }
    try:
        rig = load_rig(job.rig_file or None)
        if job.fields:
            del entry["rerun"]  # each goto run has its own
            with threadpool_limits(1):
                entry.update(obstacle_campaign.run_fields(job, rig))
            return entry
        settings = DemoSettings(
            out=Path(job.out),
            scenario=job.scenario_file,
            firmware=job.firmware,
            path=PathSpec(size_um=job.size_um, speed_um_s=job.speed_um_s),
            sweeps=1 if job.quick else 3,
            controllers=job.controllers,
            allow_infeasible=True,  # the distribution's speed, whatever the learned model says of it
        )
        with threadpool_limits(1):  # one core per worker: the workers are the parallelism
            summary = run_demo(rig, settings)
    except Exception as exc:  # one broken scenario must not lose the others
        entry["failure"] = {
            "cause": type(exc).__name__,
            "message": str(exc).splitlines()[0] if str(exc) else "",
            "traceback": traceback.format_exc(),
        }
        return entry
    entry.update(
        {
            k: summary[k]
            for k in (
                "tracking",
                "tracking_true_position",
                "improvement_vs_naive",
                "model_error",
                "model_error_vs_truth",
                "sigma_coverage",
            )
            if k in summary
        }
    )
    entry["context"] = summary["context"]
    return entry


def run_campaign(
    settings: CampaignSettings, rig: RigConfig, *, on_done: Callable[[int, int], None] | None = None
) -> dict:
    """Plan, run every scenario (local processes or the cluster), write campaign.json and report.md."""
    jobs = plan(settings, rig)
    entries = []
    for entry in _on_cluster(jobs, settings.cluster) if settings.cluster else _locally(jobs, settings.jobs):
        entries.append(entry)
        if on_done is not None:
            on_done(len(entries), len(jobs))
    entries.sort(key=lambda e: e["index"])
    campaign = summarize(entries, default_controller(rig), settings)
    settings.out.mkdir(parents=True, exist_ok=True)
    (settings.out / "campaign.json").write_text(json.dumps(campaign, indent=1) + "\n")
    write_report(campaign, settings.out)
    return campaign


def _locally(jobs: list[ScenarioJob], workers: int):
    if workers <= 1:
        yield from map(run_scenario, jobs)
        return
    with ProcessPoolExecutor(
        max_workers=workers,
        mp_context=get_context("spawn"),
        initializer=end_with_parent,
        initargs=(os.getpid(),),
    ) as pool:
        for future in as_completed([pool.submit(run_scenario, job) for job in jobs]):
            yield future.result()


def _on_cluster(jobs: list[ScenarioJob], address: str):
    try:
        from distributed import Client
        from distributed import as_completed as completed
    except ImportError:
        raise RuntimeError("--cluster needs dask.distributed: pip install 'cellbot[cluster]'") from None
    with Client(address) as client:
        for future in completed(client.map(run_scenario, jobs, pure=False)):
            yield future.result()


def summarize(entries: list[dict], default: str, settings: CampaignSettings) -> dict:
    """Per-controller statistics over the scenarios (a failed scenario counts as a loss for every controller)."""
    done = [e for e in entries if "failure" not in e]
    if settings.obstacle_fields:
        return {**_header(entries, default, settings), "goto": obstacle_campaign.summarize(done)}
    labels = list(dict.fromkeys(label for e in done for label in e["tracking"]))
    controllers = {}
    for label in labels:
        runs = [e for e in done if label in e["tracking"]]
        mean = [e["tracking"][label]["mean_error_um"] for e in runs]
        peak = [e["tracking"][label]["max_error_um"] for e in runs]
        stats = {"scenarios": len(runs), "mean_error_um": _spread(mean), "max_error_um": _spread(peak)}
        if label != "naive":
            change = [e["improvement_vs_naive"][label] for e in runs]
            mean_pct = [c["mean_error_pct"] for c in change]
            ran = [
                p for p, e in zip(mean_pct, runs) if "stopped" not in e["tracking"][label]
            ]  # a stop: a loss
            stats["mean_error_pct_vs_naive"] = _spread(mean_pct)
            stats["max_error_pct_vs_naive"] = _spread([c["max_error_pct"] for c in change])
            stats["win_rate_vs_naive"] = sum(p < 0 for p in ran) / len(entries)
            stats["within_5pct_of_naive_rate"] = sum(p <= WORSE_TOLERANCE_PCT for p in ran) / len(entries)
            stats["stopped_runs"] = len(runs) - len(ran)
        truth = _true_position_stats(runs, label)
        if truth:
            stats["true_position"] = truth
        controllers[label] = stats
    return {**_header(entries, default, settings), "controllers": controllers, "model": _model_stats(done)}


def _true_position_stats(runs: list[dict], label: str) -> dict:
    """The same errors at the simulator's true positions (no tracking noise in them), and their change
    against naive's: {} unless every run has them."""
    if not all(label in e.get("tracking_true_position", {}) for e in runs):
        return {}
    truth = [e["tracking_true_position"][label] for e in runs]
    stats = {key: _spread([t[key] for t in truth]) for key in ("mean_error_um", "max_error_um")}
    if label == "naive":
        return stats
    changes = [improvements_vs_naive(e["tracking_true_position"]) for e in runs]
    if all(label in c for c in changes):
        for key in ("mean_error_pct", "max_error_pct"):
            stats[f"{key}_vs_naive"] = _spread([c[label][key] for c in changes])
    return stats


def _run_cell(metrics: dict) -> str:
    cell = f"{metrics['mean_error_um']:.2f} / {metrics['max_error_um']:.2f}"
    return f"{cell} *stopped*" if "stopped" in metrics else cell


def _header(entries: list[dict], default: str, settings: CampaignSettings) -> dict:
    """What every campaign's JSON says: versions, draws, failed scenarios by cause, and each scenario."""
    causes: dict[str, list[int]] = {}
    for e in entries:
        if "failure" in e:
            causes.setdefault(f"{e['failure']['cause']}: {e['failure']['message']}", []).append(e["index"])
    return {
        "campaign_version": CAMPAIGN_VERSION,
        "software": {"cellbot": __version__, "python": platform.python_version(), "numpy": np.__version__},
        "mode": "obstacles" if settings.obstacle_fields else "tracking",
        "seed": settings.seed,
        "quick": settings.quick,
        "scenarios": len(entries),
        "distribution": settings.distribution or "sim/scenarios/distribution.toml",
        "default_controller": default,
        "failures": {"count": sum("failure" in e for e in entries), "by_cause": causes},
        "per_scenario": entries,
    }


def _model_stats(done: list[dict]) -> dict:
    scored = [e for e in done if "model_error" in e]
    if not scored:
        return {}
    stages = [k for k in scored[0]["model_error"] if k == "linear" or k.startswith("gp_")]
    mae = {
        s: _spread([np.mean([e["model_error"][s]["x"], e["model_error"][s]["y"]]) for e in scored])
        for s in stages
    }
    stats = {"velocity_unit": scored[0]["model_error"]["velocity_unit"], "mae": mae}
    truth = [e["model_error_vs_truth"] for e in scored if "model_error_vs_truth" in e]
    if len(truth) == len(scored):
        stats["mae_vs_truth"] = {s: _spread([np.mean([t[s]["x"], t[s]["y"]]) for t in truth]) for s in stages}
    if {"gp_circular", "gp_iterative"} <= set(stages):
        for key, errors in (("mae", [e["model_error"] for e in scored]), ("mae_vs_truth", truth)):
            if errors and key in stats:
                stats[f"iterative_over_circular_{key}"] = _spread(
                    [
                        np.mean([err["gp_iterative"][a] for a in "xy"])
                        / np.mean([err["gp_circular"][a] for a in "xy"])
                        for err in errors
                    ]
                )
    stats["sigma_coverage"] = {
        stage: {
            band: _spread([e["sigma_coverage"][stage][band] for e in scored])
            for band in ("within_1sigma", "within_2sigma")
        }
        for stage in scored[0]["sigma_coverage"]
    }
    stats["iterative_samples_added"] = _spread([e["context"]["iterative_samples_added"] for e in scored])
    return stats


def _spread(values: list[float]) -> dict:
    """Median, 90th percentile and worst (largest) of a figure over the scenarios."""
    v = np.asarray(values, dtype=float)
    return {
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "worst": float(v.max()),
        "best": float(v.min()),
    }


def write_report(campaign: dict, out: Path) -> None:
    """report.md with the tables and two figures (change against naive, and errors per scenario); an
    obstacle campaign's with its goto table."""
    if campaign["mode"] == "obstacles":
        (out / "report.md").write_text(_obstacle_markdown(campaign))
        return
    entries = [e for e in campaign["per_scenario"] if "failure" not in e]
    figures = []
    labels = [label for label in campaign["controllers"] if label != "naive"]
    if entries and labels:
        _plot_change(entries, labels, out / "change_vs_naive.png")
        figures.append(
            ("Change of mean and max error against the naive MPC, per scenario", "change_vs_naive.png")
        )
        _plot_errors(entries, list(campaign["controllers"]), out / "mean_error.png")
        figures.append(("Mean tracking error per scenario", "mean_error.png"))
    (out / "report.md").write_text(_markdown(campaign, figures))


def _plot_change(entries: list[dict], labels: list[str], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, key, title in zip(axes, ("mean_error_pct", "max_error_pct"), ("mean error", "max error")):
        data = [
            [e["improvement_vs_naive"][lab][key] for e in entries if lab in e["improvement_vs_naive"]]
            for lab in labels
        ]
        ax.boxplot(data, orientation="horizontal", tick_labels=labels)
        for row, values in enumerate(data, start=1):
            ax.scatter(values, np.full(len(values), row), s=12, color="tab:blue", alpha=0.6, zorder=3)
        ax.axvline(0, color="0.3", lw=1)
        ax.axvline(WORSE_TOLERANCE_PCT, color="tab:red", lw=0.8, ls="--")
        ax.set_xlabel(f"{title} vs naive (%), negative is better")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_errors(entries: list[dict], labels: list[str], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(11, 3.8))
    x = np.arange(len(entries))
    width = 0.8 / len(labels)
    for k, label in enumerate(labels):
        values = [e["tracking"].get(label, {}).get("mean_error_um", np.nan) for e in entries]
        ax.bar(x + (k - (len(labels) - 1) / 2) * width, values, width, label=label)
    ax.set_xticks(x, [str(e["index"]) for e in entries])
    ax.set_xlabel("scenario")
    ax.set_ylabel("mean |p - r| (um)")
    ax.legend(fontsize=8, ncol=len(labels))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _obstacle_markdown(c: dict) -> str:
    lines = [
        "# cellbot obstacle campaign",
        "",
        f"{c['scenarios']} scenarios drawn from {c['distribution']} with seed {c['seed']}"
        f"{' (quick: one heading sweep per frequency)' if c['quick'] else ''}; controller mode of the rig "
        f"file: **{c['default_controller']}**; {c['failures']['count']} scenarios failed.",
        "",
        *obstacle_campaign.markdown(c),
        *_failure_lines(c),
        "",
        "Rerun any goto run alone with the `rerun` command of its entry in campaign.json.",
        "",
    ]
    return "\n".join(lines)


def _failure_lines(c: dict) -> list[str]:
    if not c["failures"]["by_cause"]:
        return []
    return ["", "## Failures", "", "| cause | scenarios |", "|---|---|"] + [
        f"| {cause} | {', '.join(map(str, ids))} |" for cause, ids in c["failures"]["by_cause"].items()
    ]


def _markdown(c: dict, figures: list[tuple[str, str]]) -> str:
    lines = [
        "# cellbot scenario campaign",
        "",
        f"{c['scenarios']} scenarios drawn from {c['distribution']} with seed {c['seed']}"
        f"{' (quick: one heading sweep per frequency)' if c['quick'] else ''}; default controller: "
        f"**{c['default_controller']}**; {c['failures']['count']} failed.",
        "",
        "## Tracking (2-norm error, um; median / p90 / worst over the scenarios)",
        "",
        "| controller | mean error | max error | mean vs naive | max vs naive | beats naive | within 5 % of naive |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, s in c["controllers"].items():
        row = f"| {label} | {_three(s['mean_error_um'])} | {_three(s['max_error_um'])} |"
        if label == "naive":
            row += " | | | |"
        else:
            row += (
                f" {_three(s['mean_error_pct_vs_naive'], '%+.0f %%')} | {_three(s['max_error_pct_vs_naive'], '%+.0f %%')}"
                f" | {100 * s['win_rate_vs_naive']:.0f} % | {100 * s['within_5pct_of_naive_rate']:.0f} % |"
            )
        lines.append(row)
    at_truth = {label: s["true_position"] for label, s in c["controllers"].items() if "true_position" in s}
    if at_truth:
        lines += [
            "",
            "At the simulator's true positions (the same runs without the tracking noise):",
            "",
            "| controller | mean error | max error | mean vs naive | max vs naive |",
            "|---|---|---|---|---|",
        ]
        for label, t in at_truth.items():
            change = (
                f" {_three(t['mean_error_pct_vs_naive'], '%+.0f %%')} | {_three(t['max_error_pct_vs_naive'], '%+.0f %%')} |"
                if "mean_error_pct_vs_naive" in t
                else " | |"
            )
            lines.append(f"| {label} | {_three(t['mean_error_um'])} | {_three(t['max_error_um'])} |{change}")
    model = c["model"]
    if model:
        lines += [
            "",
            f"## Model (held-out velocity, {model['velocity_unit']}; median / p90 / worst)",
            "",
            "| model | MAE (mean of x, y) | MAE against the simulator's truth | within 1 sigma | within 2 sigma |",
            "|---|---|---|---|---|",
        ]
        for stage, spread in model["mae"].items():
            cov = model["sigma_coverage"].get(stage)
            cells = (
                f"{_three(cov['within_1sigma'], '%.2f')} | {_three(cov['within_2sigma'], '%.2f')}"
                if cov
                else " | "
            )
            truth = _three(model["mae_vs_truth"][stage]) if "mae_vs_truth" in model else ""
            lines.append(f"| {stage} | {_three(spread)} | {truth} | {cells} |")
        if "iterative_over_circular_mae" in model:
            against_truth = (
                f" (against the truth: {_three(model['iterative_over_circular_mae_vs_truth'])})"
                if "iterative_over_circular_mae_vs_truth" in model
                else ""
            )
            lines += [
                "",
                f"MAE after iterative training / after circular training: "
                f"{_three(model['iterative_over_circular_mae'])}{against_truth}; samples added: "
                f"{_three(model['iterative_samples_added'], '%.0f')}.",
                "",
                "A measured velocity over one period is mostly Brownian motion and tracking noise, which no "
                "model predicts; the error against the simulator's noise-free velocity at the same commands "
                "shows what a model learned.",
            ]
    lines += _failure_lines(c)
    lines += [
        "",
        "## Scenarios",
        "",
        "| scenario | path speed (um/s) | "
        + " | ".join(f"{label} mean / max" for label in c["controllers"])
        + " |",
        "|---|---|" + "---|" * len(c["controllers"]),
    ]
    for e in c["per_scenario"]:
        if "failure" in e:
            entries = [f"failed: {e['failure']['cause']}"] + [""] * (len(c["controllers"]) - 1)
        else:
            entries = [
                _run_cell(e["tracking"][label]) if label in e["tracking"] else ""
                for label in c["controllers"]
            ]
        lines.append(f"| {e['index']} | {e['speed_um_s']:.1f} | " + " | ".join(entries) + " |")
    lines += [
        "",
        "Rerun one scenario alone with the `rerun` command of its entry in campaign.json. *stopped*: a guard "
        "stopped the run (its figures cover it as far as it went; a loss against naive).",
        "",
    ]
    for caption, name in figures:
        lines += [f"## {caption}", "", f"![{caption}]({name})", ""]
    return "\n".join(lines)


def _three(spread: dict, fmt: str = "%.2f") -> str:
    return " / ".join(fmt % spread[k] for k in ("median", "p90", "worst"))
