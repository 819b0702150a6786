"""The experiment report: the paper's figures and tables from run logs and models.

`write_report` writes into one folder:
- `summary.json`: every figure of the tables under stable keys (README, "summary.json");
- `report.md`: the tables and the figures, readable on any Git forge;
- `trajectories.png` (the paper's Fig. 5), `tracking_error.png`, `velocity_circular.png` and
  `velocity_iterative.png` (Figs. 3 and 4: predictions with 1- and 2-sigma bands
  against measured velocity).
"""

from __future__ import annotations

import json
import platform
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .. import __version__  # noqa: E402
from ..learning.dataset import Dataset  # noqa: E402
from ..learning.evaluation import evaluate  # noqa: E402
from ..learning.lag import align_commands  # noqa: E402
from ..learning.model import CellbotModel  # noqa: E402
from .runlog import RunLog  # noqa: E402
from .steps import metrics_of  # noqa: E402

SUMMARY_VERSION = 1


@dataclass
class ExperimentRecord:
    """What a report is made of: tracking runs by controller label, models by training stage."""

    runs: dict[str, RunLog] = field(default_factory=dict)  # label -> tracking run
    models: dict[str, CellbotModel] = field(default_factory=dict)  # "circular", "iterative"
    evaluation: Dataset | None = None  # held-out data every model is scored on
    context: dict = field(default_factory=dict)  # scenario, firmware, seed, timings
    # simulated rigs: the noise-free steady velocity (n, 2) at commands u (n, 2) (the simulator's physics)
    true_velocity: Callable[[np.ndarray], np.ndarray] | None = None


def summarize(record: ExperimentRecord) -> dict:
    tracking = {label: _tracking(log) for label, log in record.runs.items()}
    truth = {
        label: metrics_of(log, truth=True).to_dict()
        for label, log in record.runs.items()
        if np.isfinite(log.array("true_position_um")).all()
    }
    summary = {
        "summary_version": SUMMARY_VERSION,
        "software": {
            "cellbot": __version__,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "matplotlib": matplotlib.__version__,
        },
        "context": record.context,
        "tracking": tracking,
        "tracking_true_position": truth,
        "improvement_vs_naive": improvements_vs_naive(tracking),
    }
    if record.evaluation is not None and record.models:
        scores = {stage: evaluate(model, record.evaluation) for stage, model in record.models.items()}
        first = next(iter(scores.values()))
        summary["model_error"] = {
            "velocity_unit": first["velocity_unit"],
            "n": first["n"],
            "linear": first["linear_mae"],
            **{f"gp_{stage}": s["mae"] for stage, s in scores.items()},
        }
        summary["sigma_coverage"] = {
            f"gp_{stage}": {"within_1sigma": s["within_1sigma"], "within_2sigma": s["within_2sigma"]}
            for stage, s in scores.items()
        }
        if record.true_velocity is not None:
            summary["model_error_vs_truth"] = _error_vs_truth(record)
    return summary


def _error_vs_truth(record: ExperimentRecord) -> dict:
    """MAE per axis of each model's mean against the simulator's noise-free velocity at the held-out commands
    (each model pairs them with its own lag). A measured velocity over one period is mostly Brownian motion
    and tracking noise, which no model predicts; against the truth, what a model learned shows."""
    assert record.evaluation is not None and record.true_velocity is not None
    first = next(iter(record.models))
    errors: dict = {"velocity_unit": record.models[first].velocity_unit}
    for stage, model in record.models.items():
        aligned = align_commands(record.evaluation, model.lag_s)
        truth = record.true_velocity(aligned.command)
        if stage == first:
            linear = model.linear_only().predict_velocity(aligned.command)[0]
            errors["linear"] = _axis_mae(linear - truth)
        errors[f"gp_{stage}"] = _axis_mae(model.predict_velocity(aligned.command)[0] - truth)
    return errors


def _axis_mae(error: np.ndarray) -> dict[str, float]:
    return {"x": float(np.abs(error[:, 0]).mean()), "y": float(np.abs(error[:, 1]).mean())}


def _tracking(log: RunLog) -> dict:
    """A run's metrics; a run a guard stopped says why (`stopped`): its figures cover it only that far."""
    metrics = metrics_of(log).to_dict()
    if log.metadata.get("stopped"):
        metrics["stopped"] = log.metadata["stopped"]
    return metrics


def improvements_vs_naive(tracking: dict) -> dict:
    """Percent change of mean and max error of each controller against the naive MPC."""
    if "naive" not in tracking:
        return {}
    base = tracking["naive"]
    return {
        label: {
            "mean_error_pct": 100.0 * (m["mean_error_um"] / base["mean_error_um"] - 1.0),
            "max_error_pct": 100.0 * (m["max_error_um"] / base["max_error_um"] - 1.0),
        }
        for label, m in tracking.items()
        if label != "naive"
    }


def write_report(record: ExperimentRecord, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(record)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    figures = []
    if record.runs:
        _plot_trajectories(record.runs, out / "trajectories.png")
        figures.append(("Desired and actual trajectories (the paper's Fig. 5)", "trajectories.png"))
        _plot_errors(record.runs, out / "tracking_error.png")
        figures.append(("Tracking error over time", "tracking_error.png"))
    if record.evaluation is not None:
        for stage, model in record.models.items():
            name = f"velocity_{stage}.png"
            _plot_velocity(model, record.evaluation, stage, out / name)
            figures.append((f"Model after {stage} training against measured velocity (Figs. 3/4)", name))
    (out / "report.md").write_text(_markdown(summary, figures))
    return summary


def _plot_trajectories(runs: dict[str, RunLog], path: Path) -> None:
    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 4.2), squeeze=False)
    for ax, (label, log) in zip(axes[0], runs.items()):
        ref, pos = log.array("reference_um"), log.array("position_um")
        ax.plot(ref[:, 0], ref[:, 1], color="0.6", lw=2.5, label="desired")
        ax.plot(pos[:, 0], pos[:, 1], color="tab:red", lw=1.0, label="actual")
        ax.set_title(label)
        ax.set_xlabel("x (um)")
        ax.set_ylabel("y (um)")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0][0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_errors(runs: dict[str, RunLog], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(10, 3.5))
    for label, log in runs.items():
        t = log.array("time_s")
        error = np.hypot(*(log.array("position_um") - log.array("reference_um")).T)
        ax.plot(t - t[0], error, lw=0.9, label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|p - r| (um)")
    ax.legend(fontsize=8, ncol=len(runs))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_velocity(model: CellbotModel, dataset: Dataset, stage: str, path: Path) -> None:
    aligned = align_commands(dataset, model.lag_s)
    mean, std = model.predict_velocity(aligned.command)
    linear, _ = model.linear_only().predict_velocity(aligned.command)
    t = aligned.time_s - aligned.time_s[0]
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    for i, (ax, axis) in enumerate(zip(axes, "xy")):
        ax.fill_between(
            t, mean[:, i] - 2 * std[:, i], mean[:, i] + 2 * std[:, i], color="0.85", label="2 sigma"
        )
        ax.fill_between(t, mean[:, i] - std[:, i], mean[:, i] + std[:, i], color="0.65", label="1 sigma")
        ax.plot(t, aligned.velocity[:, i], color="tab:green", lw=0.8, label="measured")
        ax.plot(t, linear[:, i], color="tab:red", lw=0.8, label="linear model")
        ax.plot(t, mean[:, i], color="tab:blue", lw=0.8, label="linear + GP")
        ax.set_ylabel(f"v_{axis} ({model.velocity_unit})")
    axes[0].set_title(f"model after {stage} training, on a held-out tracking run")
    axes[0].legend(loc="upper right", fontsize=7, ncol=5)
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(summary: dict, figures: list[tuple[str, str]]) -> str:
    lines = ["# cellbot experiment report", ""]
    ctx = summary["context"]
    if ctx:
        lines += ["| setting | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in ctx.items()] + [""]
    if "model_error" in summary:
        err = summary["model_error"]
        stages = [k for k in err if k.startswith("gp_")]
        lines += [
            f"## Model error (mean absolute error, {err['velocity_unit']}, n = {err['n']} held-out samples)",
            "",
            "| axis | linear | " + " | ".join(s.replace("gp_", "GP after ") for s in stages) + " |",
            "|---|---|" + "---|" * len(stages),
        ]
        for axis in ("x", "y"):
            cells = [
                f"{err[s][axis]:.2f} ({100 * (1 - err[s][axis] / err['linear'][axis]):.0f} %)" for s in stages
            ]
            lines.append(f"| {axis} | {err['linear'][axis]:.2f} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "Percentages: improvement over the linear model.",
            "",
            "## Sigma coverage",
            "",
            "| model | within 1 sigma | within 2 sigma |",
            "|---|---|---|",
        ]
        for stage, cov in summary["sigma_coverage"].items():
            lines.append(
                f"| {stage} | {100 * cov['within_1sigma']:.0f} % | {100 * cov['within_2sigma']:.0f} % |"
            )
        lines.append("")
    lines += [
        "## Tracking (2-norm error, um)",
        "",
        "| controller | mean | RMS | max | within tolerance | effort (Hz^2 s) |",
        "|---|---|---|---|---|---|",
    ]
    for label, m in summary["tracking"].items():
        lines.append(
            f"| {label} | {m['mean_error_um']:.2f} | {m['rms_error_um']:.2f} | {m['max_error_um']:.2f} | "
            f"{100 * m['fraction_within_tolerance']:.0f} % | {m['control_effort_hz2_s']:.1f} |"
        )
    if summary["improvement_vs_naive"]:
        lines += ["", "| controller | mean error vs naive | max error vs naive |", "|---|---|---|"]
        for label, imp in summary["improvement_vs_naive"].items():
            lines.append(f"| {label} | {imp['mean_error_pct']:+.0f} % | {imp['max_error_pct']:+.0f} % |")
    lines.append("")
    for caption, name in figures:
        lines += [f"## {caption}", "", f"![{caption}]({name})", ""]
    sw = summary["software"]
    lines += ["---", f"cellbot {sw['cellbot']}, Python {sw['python']}, numpy {sw['numpy']}", ""]
    return "\n".join(lines)
