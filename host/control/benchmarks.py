"""Benchmarks of the controller step, side by side in one run (collected by `cellbot bench`).

The step measured is what the control loop pays per period: model disturbance
(GP mean) + QP + first control + protocol encoding. The model is a stand-in with a
GP-like mean (RBF kernel row times weights over `gp_points` training points), so
its share is reported separately: substitute the real model's figure.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from typing import cast

import numpy as np
import osqp
import scipy.sparse as sp

from cellbot import protocol

from .config import MpcConfig
from .controller import MpcController
from .references import lemniscate
from .tracking_qp import CondensedTrackingQP, QpSolution

GAIN = np.array([[-1.2, -14.0], [-12.5, 0.8]])  # um/s per Hz, rotated and flipped like the lab data
OSQP_TOLERANCES = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)


class KernelMeanModel:
    """GP-like stand-in for the learned model: mean = k(u, X) @ weights with an RBF kernel."""

    def __init__(self, gp_points: int, rig: str = "bench", seed: int = 0):
        rng = np.random.default_rng(seed)
        self.gain_matrix, self.rig, self.velocity_unit, self.f_max_hz = GAIN, rig, "um/s", 5.0
        radius, angle = 5.0 * np.sqrt(rng.random(gp_points)), rng.uniform(0, 2 * np.pi, gp_points)
        self._inputs = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
        self._weights = rng.normal(scale=0.3, size=(gp_points, 2))

    def disturbance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sq = ((u[:, None, :] - self._inputs[None]) ** 2).sum(axis=-1)
        mean = np.exp(-0.5 * sq) @ self._weights
        return mean, np.zeros_like(mean)


class OsqpCondensedQP:
    """The same condensed problem solved by OSQP (warm-started ADMM, polished), for comparison."""

    def __init__(self, template: CondensedTrackingQP, eps: float, polishing: bool):
        self._template, self.disk = template, template.disk
        n = 2 * template.horizon
        faces = template.face_rows
        rows = sp.vstack([sp.identity(n), sp.csc_matrix(faces)]) if faces is not None else sp.identity(n)
        limit = np.full(rows.shape[0], template.disk.face_distance_hz)
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.csc_matrix(np.triu(template.hessian)),
            np.zeros(n),
            sp.csc_matrix(rows),
            -limit,
            limit,
            eps_abs=eps,
            eps_rel=eps,
            polishing=polishing,
            verbose=False,
            max_iter=100000,
        )

    def solve(self, p0_um, offsets_um, refs_um) -> QpSolution:
        self._solver.update(q=self._template.linear_term(p0_um, offsets_um, refs_um))
        result = self._solver.solve(raise_error=False)
        solved = result.info.status_val in (
            osqp.SolverStatus.OSQP_SOLVED,
            osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
        )
        controls = result.x
        return QpSolution(
            controls.reshape(-1, 2),
            self._template.predicted_path(p0_um, offsets_um, controls),
            bool(solved),
            result.info.status,
            result.info.iter,
        )


def _recorded_run(steps: int, gp_points: int) -> list[tuple[np.ndarray, float]]:
    """Positions and times of a closed-loop lemniscate run (N = 4, PIQP) on a noisy plant."""
    model = KernelMeanModel(gp_points)
    controller = MpcController(MpcConfig(rig="bench"), model)
    path, rng = lemniscate(150.0, 25.0), np.random.default_rng(1)
    p, run = path.position(0.0) + [10.0, -5.0], []
    for k in range(steps):
        run.append((p.copy(), 0.1 * k))
        u = controller.step(p, path.horizon(0.1 * k, 0.1, 4)).command.control
        p = p + 0.1 * (GAIN @ u + model.disturbance(u[None])[0][0]) + rng.normal(scale=0.5, size=2)
    return run


def _timed_steps(controller: MpcController, run, horizon: int) -> tuple[np.ndarray, int]:
    path = lemniscate(150.0, 25.0)
    times, failures = [], 0
    for seq, (p, t) in enumerate(run):
        refs = path.horizon(t, 0.1, horizon)
        start = time.perf_counter()
        result = controller.step(p, refs)
        protocol.encode(result.command.to_message(), seq & 0xFFFF)
        times.append(time.perf_counter() - start)
        failures += not result.ok
    return 1e6 * np.array(times), failures


def _figures(prefix: str, times_us: np.ndarray, failures: int) -> dict:
    return {
        f"{prefix}_median_us": float(np.median(times_us)),
        f"{prefix}_p99_us": float(np.percentile(times_us, 99)),
        f"{prefix}_failures": failures,
    }


def _accuracy(qp, problems, reference) -> float:
    """Largest |u - u_ref| (Hz) over the problems."""
    return max(
        float(np.abs(qp.solve(*problem).controls - ref).max()) for problem, ref in zip(problems, reference)
    )


def bench_controller_step(quick: bool) -> dict:
    """Step (GP + QP + encoding) for N = 4 and 50: PIQP condensed, PIQP sparse, OSQP at matched accuracy."""
    steps, gp_points = (150 if quick else 1000), 300
    run = _recorded_run(steps, gp_points)
    model = KernelMeanModel(gp_points)
    path = lemniscate(150.0, 25.0)
    out: dict = {"steps": steps, "gp_points": gp_points, "disk_sides": 16}
    u = np.array([[1.0, 2.0]])
    out["gp_mean_us"] = float(
        np.median(1e6 * np.array([_duration(model.disturbance, u) for _ in range(500)]))
    )
    command = protocol.SetRolling(frequency_hz=3.0, heading_rad=1.0, amplitude=1.0)
    out["encode_us"] = float(
        np.median(1e6 * np.array([_duration(protocol.encode, command, 1) for _ in range(500)]))
    )
    for horizon in (4, 50):
        tag = f"n{horizon}"
        config = MpcConfig(rig="bench", horizon=horizon)
        condensed = MpcController(config, model)
        # Accuracy on the run's QPs, against OSQP at 1e-12 with polishing (an exact active-set solve).
        problems = [
            (
                p,
                0.1 * np.repeat(model.disturbance(np.zeros((1, 2)))[0], horizon, axis=0),
                path.horizon(t, 0.1, horizon),
            )
            for p, t in run[:: max(1, len(run) // 40)]
        ]
        qp = cast(CondensedTrackingQP, condensed._qp)  # formulation "condensed"
        with _c_stdout_silenced():  # OSQP's polishing prints even when not verbose
            exact = OsqpCondensedQP(qp, 1e-12, polishing=True)
            reference = [exact.solve(*problem).controls for problem in problems]
        piqp_error = _accuracy(qp, problems, reference)
        out[f"{tag}_piqp_max_error_hz"] = piqp_error
        # The loosest OSQP tolerance (no polishing, so nothing printed while timed) as accurate as PIQP.
        errors = {
            eps: _accuracy(OsqpCondensedQP(qp, eps, polishing=False), problems, reference)
            for eps in OSQP_TOLERANCES
        }
        matched = next((eps for eps in OSQP_TOLERANCES if errors[eps] <= piqp_error), OSQP_TOLERANCES[-1])
        out[f"{tag}_osqp_eps"] = matched
        out[f"{tag}_osqp_max_error_hz"] = errors[matched]
        backends = {
            "piqp_condensed": condensed,
            "piqp_sparse": MpcController(
                MpcConfig(rig="bench", horizon=horizon, formulation="sparse"), model
            ),
            "osqp_condensed": MpcController(config, model),
        }
        # the same controller on OSQP: the benchmark swaps the QP object in
        backends["osqp_condensed"]._qp = OsqpCondensedQP(qp, matched, polishing=False)  # type: ignore[assignment]
        for name, controller in backends.items():
            out.update(_figures(f"{tag}_{name}", *_timed_steps(controller, run, horizon)))
        out[f"{tag}_osqp_over_piqp_median"] = (
            out[f"{tag}_osqp_condensed_median_us"] / out[f"{tag}_piqp_condensed_median_us"]
        )
        out[f"{tag}_sparse_over_condensed_median"] = (
            out[f"{tag}_piqp_sparse_median_us"] / out[f"{tag}_piqp_condensed_median_us"]
        )
    return out


def bench_constrained_and_contouring_step(quick: bool) -> dict:
    """Step cost (N = 4, the shipped mode: gp_tabulated) of the tracking MPC, the MPC with 10 keep-out circles and
    a workspace in view (chance-constrained at 95 %), and path following (contouring), on one recorded run."""
    from .constrained import ConstrainedController
    from .constraints import KeepOutCircle, Workspace
    from .contouring import ContouringController

    steps, gp_points = (150 if quick else 1000), 300
    run, model = _recorded_run(steps, gp_points), KernelMeanModel(gp_points)
    path, rng = lemniscate(150.0, 25.0), np.random.default_rng(2)
    # 10 obstacles beside the lemniscate (none on it, so every step has its full set of rows)
    angles = 2 * np.pi * np.arange(10) / 10
    circles = tuple(
        KeepOutCircle((float(260.0 * np.cos(a)), float(120.0 * np.sin(a))), float(rng.uniform(5, 15)))
        for a in angles
    )
    workspace = Workspace((-400.0, -300.0, 400.0, 300.0), circles, robot_radius_um=8.0)
    out: dict = {"steps": steps, "gp_points": gp_points, "obstacles": len(circles)}
    out.update(_figures("tracking", *_timed_steps(MpcController(MpcConfig(rig="bench"), model), run, 4)))
    out.update(
        _figures(
            "constrained",
            *_timed_steps(ConstrainedController(MpcConfig(rig="bench"), model, workspace), run, 4),
        )
    )
    contouring = ContouringController(MpcConfig(rig="bench"), model, path)
    times, failures = [], 0
    for seq, (p, _) in enumerate(run):
        start = time.perf_counter()
        result = contouring.step(p)
        protocol.encode(result.command.to_message(), seq & 0xFFFF)
        times.append(time.perf_counter() - start)
        failures += not result.ok
    out.update(_figures("contouring", 1e6 * np.array(times), failures))
    out["constrained_over_tracking_median"] = out["constrained_median_us"] / out["tracking_median_us"]
    out["contouring_over_tracking_median"] = out["contouring_median_us"] / out["tracking_median_us"]
    return out


@contextlib.contextmanager
def _c_stdout_silenced():
    """Send file descriptor 1 to /dev/null (C libraries print past sys.stdout)."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


def _duration(function, *args) -> float:
    start = time.perf_counter()
    function(*args)
    return time.perf_counter() - start
