"""`cellbot data ...` and `cellbot learn ...`: import recordings, fit, evaluate, refine models."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable

from ..output_paths import check_output
from ..settings_file import option
from .dataset import Dataset
from .evaluation import cross_validate, evaluate, sweep_cycles
from .gaussian_process import BinnedGaussianProcess
from .iterative import MIN_DISTANCE, refine
from .legacy import import_legacy
from .model import CellbotModel
from .velocity import SavitzkyGolayVelocity

POSITIVE = option(float, above=0.0)
NON_NEGATIVE = option(float, minimum=0.0)


def register(subparsers) -> None:
    data = subparsers.add_parser("data", help="datasets: import recordings").add_subparsers(
        dest="data_command", required=True, metavar="ACTION"
    )
    p = data.add_parser("import-legacy", help="import the lab's 7-column .npy circular-training recording")
    p.add_argument("file", help="legacy .npy file (frame_dt, px, py, vx, vy, alpha, freq)")
    p.add_argument("--out", required=True, help="dataset file to write (.npz)")
    _force_arg(p)
    p.add_argument("--um-per-px", type=POSITIVE, help="image scale; without it units stay px and px/s")
    p.add_argument("--rig", default="", help="rig name stored in the metadata")
    p.add_argument(
        "--recompute-velocity",
        action="store_true",
        help="estimate velocity from positions (Savitzky-Golay) instead of the file's columns",
    )
    p.add_argument(
        "--window-s", type=POSITIVE, default=1.0, help="Savitzky-Golay window for --recompute-velocity"
    )
    p.add_argument("--drop-nan", action="store_true", help="skip rows with NaN instead of refusing the file")
    p.set_defaults(func=_import_legacy)

    learn = subparsers.add_parser("learn", help="fit and evaluate velocity models").add_subparsers(
        dest="learn_command", required=True, metavar="ACTION"
    )
    p = learn.add_parser("fit", help="fit calibration + GP disturbance model")
    p.add_argument("datasets", nargs="+", help="dataset files (merged)")
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    p.add_argument(
        "--rig", help="rig file of a running `cellbot up`: its controller picks the model up at once"
    )
    _force_arg(p)
    _add_fit_options(p)
    p.set_defaults(func=_fit)

    p = learn.add_parser("eval", help="score a model on a dataset")
    p.add_argument("model")
    p.add_argument("dataset")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=_eval)

    p = learn.add_parser("cv", help="cross-validate, holding out whole sweep cycles")
    p.add_argument("datasets", nargs="+")
    p.add_argument("--json", action="store_true")
    _add_fit_options(p)
    p.set_defaults(func=_cv)

    p = learn.add_parser("refine", help="iterative training: add a run's new samples and refit")
    p.add_argument("model")
    p.add_argument("dataset", help="tracking run recorded with the model")
    p.add_argument("--out", required=True)
    _force_arg(p)
    p.add_argument(
        "--min-distance",
        type=NON_NEGATIVE,
        default=MIN_DISTANCE,
        help="add only samples farther than this from every training command, in GP input units "
        "(u / f_max_hz); default 0: every sample not at a training command",
    )
    p.set_defaults(func=_refine)


def _add_fit_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-gp", action="store_true", help="linear calibration only (the naive baseline)")
    p.add_argument(
        "--lag-s",
        type=option(float, minimum=0.0, maximum=10.0),
        help="command-to-motion lag; estimated when omitted",
    )
    p.add_argument(
        "--max-lag-s",
        type=option(float, above=0.0, maximum=10.0),
        default=2.0,
        help="largest lag the estimate considers",
    )
    p.add_argument(
        "--f-max-hz",
        type=option(float, above=0.0, maximum=100.0),
        help="frequency limit (default: the data's highest)",
    )
    p.add_argument("--seed", type=option(int, minimum=0), default=0, help="seed of the optimiser's subsample")


def _force_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true", help="replace --out if it exists")


def _import_legacy(args) -> int:
    check_output(args.out, inputs=[args.file], force=args.force)
    estimator = SavitzkyGolayVelocity(args.window_s) if args.recompute_velocity else None
    dataset = import_legacy(
        args.file,
        um_per_px=args.um_per_px,
        rig=args.rig,
        velocity_estimator=estimator,
        drop_nan=args.drop_nan,
    )
    dataset.save(args.out)
    print(f"wrote {args.out}: {len(dataset)} samples, velocity in {dataset.velocity_unit}")
    return 0


def _load_merged(paths: list[str]) -> Dataset:
    dataset = Dataset.load(paths[0])
    for path in paths[1:]:
        dataset = dataset.merge(Dataset.load(path))
    return dataset


def _fitter(args) -> Callable[[Dataset], CellbotModel]:
    gp = BinnedGaussianProcess(random_state=args.seed)
    return lambda dataset: CellbotModel.fit(
        dataset,
        gaussian_process=gp,
        with_gp=not args.no_gp,
        lag_s=args.lag_s,
        max_lag_s=args.max_lag_s,
        f_max_hz=args.f_max_hz,
    )


def _fit(args) -> int:
    check_output(args.out, inputs=args.datasets, force=args.force)
    rig = _load_rig(args.rig) if args.rig else None  # a bad rig file fails now, not after the fit
    model = _fitter(args)(_load_merged(args.datasets))
    model.save(args.out)
    c = model.calibration
    print(
        f"wrote {args.out}: lag {model.lag_s:.3f} s, rotation {c.summary()['rotation_deg']:.1f} deg, "
        f"handedness {c.handedness:+d}, axis gains {c.axis_gains[0]:.3g} / {c.axis_gains[1]:.3g}, "
        f"a0_hat {c.a0_hat:.3g} {model.velocity_unit} per Hz, GP {'on' if model.has_gp else 'off'}"
    )
    if rig is not None:
        _announce(rig, args.rig, args.out)
    return 0


def _load_rig(rig_file: str):
    from ..rig import load_rig

    return load_rig(rig_file)


def _announce(rig, rig_file: str, model_file: str) -> None:
    """Hand the model to the rig's running controller (the live stack's bus), and say what happened."""
    from pathlib import Path

    from ..workflow.bus_session import announce_model

    path = str(Path(model_file).absolute())
    print(f"model {announce_model(rig, path)}")
    if not rig.control.model or Path(rig.control.model).absolute() != Path(path):
        print(f'to keep it after a restart, set [control] model = "{model_file}" in {rig_file}')


def _print_metrics(metrics: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(metrics, indent=2))
        return
    unit = metrics["velocity_unit"]
    print(f"n = {metrics['n']}")
    print(f"MAE model  x {metrics['mae']['x']:.3f}  y {metrics['mae']['y']:.3f} {unit}")
    print(f"MAE linear x {metrics['linear_mae']['x']:.3f}  y {metrics['linear_mae']['y']:.3f} {unit}")
    print(f"within 1 sigma {metrics['within_1sigma']:.1%}, within 2 sigma {metrics['within_2sigma']:.1%}")


def _eval(args) -> int:
    metrics = evaluate(CellbotModel.load(args.model), Dataset.load(args.dataset))
    _print_metrics(metrics, args.json)
    return 0


def _cv(args) -> int:
    dataset = _load_merged(args.datasets)
    _print_metrics(cross_validate(dataset, sweep_cycles(dataset), _fitter(args)), args.json)
    return 0


def _refine(args) -> int:
    check_output(args.out, inputs=[args.model, args.dataset], force=args.force)
    old = CellbotModel.load(args.model)
    model, added = refine(old, Dataset.load(args.dataset), min_distance=args.min_distance)
    model.save(args.out)
    lag = "" if model.lag_s == old.lag_s else f"; lag {model.lag_s:.3f} s, the run's (was {old.lag_s:.3f} s)"
    print(f"wrote {args.out}: added {added} samples, {len(model.training_u)} in total{lag}")
    return 0
