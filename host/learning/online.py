"""Online learning: the GP disturbance model updated during a run, one velocity sample at a time.

`OnlineGaussianProcess` keeps a fitted `BinnedGaussianProcess` conditioned as
samples arrive, hyperparameters fixed. A sample falls into a cell of the
model's own binning grid; the posterior's cached inverse covariance is updated
in O(m^2) for m bins instead of refactored in O(m^3):

- a new cell (its input at the cell centre) extends the inverse by its Schur
  complement;
- a known cell with fewer than `max_count` samples takes the running mean of
  its targets and one more count: its noise term shrinks, a rank-one
  (Sherman-Morrison) change of the inverse;
- a cell at `max_count` forgets: its target moves by 1/max_count of the new
  sample's residual (an exponential moving average over about max_count
  visits), so a changed disturbance replaces the old one and the covariance
  stays as it was.

`OnlineLearner` turns a run's periods into lag-corrected samples (the displacement
over a period, paired with the command in effect lag_s before it, as
`RunLog.to_dataset` + `align_commands` do offline) and guards every update:

- a sample whose command differs from the one before or after it by more than
  `max_command_step_hz` is refused: a lag that is not a whole number of periods
  mixes the two commands' motion in it, and their time-weighted mean, exact for
  the linear map, is a poor cause for the GP when they are far apart (a
  chattering controller under 150 ms of latency: most of its misses were such
  samples);

- a frozen camera (a position repeated exactly while the field rolls the bot)
  and a velocity outlier (more than `outlier_sigma` predicted stds from the
  model's prediction shifted by the median miss of the recent samples: a lost or
  misdetected frame) are refused; a lasting shift moves that median, so a changed
  disturbance is learned, not refused;
- a full buffer (a new cell beyond `max_bins`) is refused;
- every `holdout_every`-th sample is held back; every `check_every` learned
  samples the model is scored on the newest held-back samples against the last
  checkpoint, and rolled back to it when its error rose by more than
  `tolerance`.

Each refusal and roll-back is counted and its reason kept (`report()`), for the run log.

The model a run leaves (`updated_model`) has its sigma scaled on the run's prequential
misses: each finite sample's error under the model as it was just before that sample,
refused ones included (but frozen frames) (the held-out data a model is judged on has the unsteady commands
too), so that 68.3 % of them fall within 1 sigma.
"""

from __future__ import annotations

import copy
import math
from collections import Counter, deque
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.linalg import blas

from .gaussian_process import BinnedGaussianProcess
from .model import CellbotModel

MAX_EVENTS = 200  # reasons kept in the report; the counts are always complete
MIN_RECENT = 3  # recent samples needed before their median miss counts
REFACTOR_EVERY = 500  # updates after which a check refactors the posterior afresh (~10 ms at 600 bins)
MIN_PERIOD_S = 0.01  # the shortest control period the command history is sized for
PREQUENTIAL_MEMORY = 2000  # the newest samples whose prequential miss scales the left model's sigma


class OnlineGaussianProcess:
    """Incremental conditioning of a fitted BinnedGaussianProcess (a private copy) on new samples.

    max_bins: the buffer; a sample that needs a new cell beyond it is refused.
    max_count: samples a cell remembers; past it a cell forgets old samples (moving average).
    """

    def __init__(self, gp: BinnedGaussianProcess, *, max_bins: int = 600, max_count: int = 30):
        self.gp = copy.deepcopy(gp)
        self.max_bins = max_bins
        self.max_count = max_count
        self.width = gp.bin_fraction * gp.length_scale_
        self._noise = gp.constant_ * gp.noise_level_
        self._buffers: list[np.ndarray] = []  # allocated on the first update
        self._adopt()

    @property
    def size(self) -> int:
        return len(self.gp.inputs_)

    def fits(self, x: np.ndarray) -> bool:
        """Whether a sample at x can be added: its cell is known or the buffer has room."""
        return self._cell(x) in self._cells or self.size < self.max_bins

    def add(self, x: np.ndarray, y: float) -> None:
        """Condition on one sample (x (d,), y); check `fits` first."""
        gp = self.gp
        cell = self._cell(x)
        i = self._cells.get(cell)
        self.updates += 1
        if i is None:
            if self.size >= self.max_bins:
                raise ValueError(f"buffer full ({self.max_bins} bins)")
            self._append((np.asarray(cell) + 0.5) * self.width, float(y))
            self._cells[cell] = self.size - 1
        elif gp.counts_[i] < self.max_count:
            n = gp.counts_[i]
            step = (y - gp.targets_[i]) / (n + 1)
            gp.targets_[i] += step
            self._shrink_noise(i, self._noise * (1.0 / (n + 1) - 1.0 / n), step)
            gp.counts_[i] = n + 1
        else:
            step = (y - gp.targets_[i]) / self.max_count
            gp.targets_[i] += step
            gp.alpha_ += gp.inverse_[:, i] * step

    def _cell(self, x: np.ndarray) -> tuple:
        return tuple(np.floor(np.asarray(x, dtype=float) / self.width).astype(np.int64).tolist())

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (inputs, targets, counts): what `restore` returns to."""
        return self.gp.inputs_.copy(), self.gp.targets_.copy(), self.gp.counts_.copy()

    def restore(self, state: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        """Back to a saved state, by one full factorisation (rare: a roll-back)."""
        self.gp.condition(*(a.copy() for a in state))
        self._adopt()

    def _adopt(self) -> None:
        """Index the bins' cells and move the inverse into the preallocated buffers."""
        gp = self.gp
        m = self.size
        capacity = max(self.max_bins, m)
        if not self._buffers or len(self._buffers[0]) < capacity * capacity:
            self._buffers = [np.empty(capacity * capacity), np.empty(capacity * capacity)]
        inverse = self._square(0, m)
        inverse[:] = gp.inverse_
        gp.inverse_ = inverse
        self._current = 0
        self.updates = 0  # since the last full factorisation
        cells = np.floor(gp.inputs_ / self.width).astype(np.int64)
        self._cells: dict[tuple, int] = {}
        for i, cell in enumerate(map(tuple, cells.tolist())):
            self._cells.setdefault(cell, i)

    def _square(self, buffer: int, m: int) -> np.ndarray:
        """An (m, m) Fortran-ordered view of a buffer: contiguous, so BLAS updates it in place."""
        return self._buffers[buffer][: m * m].reshape((m, m), order="F")

    def _append(self, x: np.ndarray, y: float) -> None:
        """One more bin: the inverse of [[K, k], [k', kappa]] from K^-1 and the Schur complement."""
        gp = self.gp
        k = gp._kernel(x[None], gp.inputs_)[0]
        b = gp.inverse_ @ k
        schur = gp.constant_ + self._noise - k @ b
        blas.dger(1.0 / schur, b, b, a=gp.inverse_, overwrite_a=True)
        correction = (b @ gp.targets_ - y) / schur
        m = self.size
        self._current = 1 - self._current  # the other buffer takes the grown matrix
        inverse = self._square(self._current, m + 1)
        inverse[:m, :m] = gp.inverse_
        inverse[:m, m] = inverse[m, :m] = -b / schur
        inverse[m, m] = 1.0 / schur
        gp.inverse_ = inverse
        gp.inputs_ = np.vstack([gp.inputs_, x[None]])
        gp.targets_ = np.append(gp.targets_, y)
        gp.counts_ = np.append(gp.counts_, 1.0)
        gp.alpha_ = np.append(gp.alpha_ + b * correction, -correction)

    def _shrink_noise(self, i: int, delta: float, step: float) -> None:
        """K_ii += delta (delta < 0: one more sample in bin i) while target i moved by `step`: Sherman-Morrison
        on the inverse, in place, and on alpha = K^-1 targets in O(m)."""
        gp = self.gp
        column = gp.inverse_[:, i].copy()
        scale = delta / (1.0 + delta * column[i])
        gp.alpha_ += column * (step - scale * (gp.alpha_[i] + step * column[i]))
        blas.dger(-scale, column, column, a=gp.inverse_, overwrite_a=True)


@dataclass(frozen=True)
class OnlineSettings:
    """The guard and the buffer of online learning (see the module docstring)."""

    outlier_sigma: float = 6.0
    outlier_memory: int = 5  # outliers are judged against the median miss of this many recent samples
    holdout_every: int = 5
    holdout_window: int = 30
    check_every: int = 10
    min_holdout: int = 10  # held-back samples needed before the first check
    tolerance: float = 0.02  # relative rise of the held-back error that rolls back
    max_bins: int = 600
    max_count: int = 30
    max_command_step_hz: float = (
        1.5  # a sample whose command changed more than this next to it mixes two commands
    )

    def __post_init__(self) -> None:
        for name in (
            "outlier_memory",
            "holdout_every",
            "holdout_window",
            "check_every",
            "min_holdout",
            "max_bins",
            "max_count",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"online learning: {name} = {getattr(self, name)!r}; it must be >= 1")
        if not self.outlier_sigma > 0 or not self.tolerance >= 0 or not self.max_command_step_hz > 0:
            raise ValueError(
                "online learning: outlier_sigma and max_command_step_hz must be > 0, tolerance >= 0"
            )
        if self.min_holdout > self.holdout_window:
            raise ValueError("online learning: min_holdout must not exceed holdout_window")


class OnlineLearner:
    """A model that learns from a run's periods while a controller uses it (`model`, updated in place)."""

    def __init__(self, model: CellbotModel, settings: OnlineSettings | None = None):
        if not model.has_gp:
            raise ValueError(
                "online learning needs a model with a GP (the naive MPC's linear model has none)"
            )
        self.settings = settings or OnlineSettings()
        s = self.settings
        self.online = tuple(
            OnlineGaussianProcess(gp, max_bins=s.max_bins, max_count=s.max_count)
            for gp in model.processes or ()
        )
        self.model = CellbotModel(
            model.calibration,
            model.velocity_unit,
            model.f_max_hz,
            lag_s=model.lag_s,
            processes=tuple(o.gp for o in self.online),
            training_u=model.training_u,
            training_velocity=model.training_velocity,
            metadata=dict(model.metadata),
        )
        self._history: deque = deque(
            maxlen=int(math.ceil(model.lag_s / MIN_PERIOD_S)) + 3
        )  # + the cause's neighbours
        self._residuals: deque = deque(maxlen=s.outlier_memory)  # the model's recent misses, refused ones too
        self._holdout: deque = deque(maxlen=s.holdout_window)
        self._prequential: deque = deque(maxlen=PREQUENTIAL_MEMORY)  # (u, miss before learning it)
        self._learned: list[tuple[np.ndarray, np.ndarray]] = []
        self._seen = self._passed = 0
        self._noise_std = np.array(
            [
                math.sqrt(gp.constant_ * gp.noise_level_) * getattr(gp, "std_scale_", 1.0)
                for gp in model.processes or ()
            ]
        )  # the least predictive std there is
        self._checkpoint = self._snapshot()
        self.counts: Counter = Counter()
        self.events: list[dict[str, Any]] = []
        self.holdout_mae: list[float] = []  # after each check: the kept model's held-back error

    # ---- the run's periods ---------------------------------------------------------

    def observe(self, t_s: float, position_um: np.ndarray | None, u_before: np.ndarray | None) -> str | None:
        """A period starts: its time, the measured position (None: not seen) and the control applied in the
        period before it (None at the first). Learns the sample that period completes; None, or why not."""
        if self._history and u_before is not None:
            t, p, _ = self._history[-1]
            self._history[-1] = (t, p, np.asarray(u_before, dtype=float))
        position = None if position_um is None else np.asarray(position_um, dtype=float)
        self._history.append((t_s, position, None))
        sample = self._sample()
        if sample is None:
            return "no sample: not seen, or no command lag_s before in this seen stretch"
        return self.learn(*sample)

    def _sample(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(the command that caused the finished period's motion lag_s later, that period's velocity, the
        largest change of the command into and out of its cause's period), or None: as `RunLog.to_dataset` +
        `align_commands` (the time-weighted mean of two held commands for a lag between periods), within one
        stretch of periods where the bot was seen."""
        history = list(self._history)
        if len(history) < 2 or history[-1][1] is None:
            return None
        (t0, p0, _), (t1, p1, _) = history[-2], history[-1]
        cause_t = t0 - self.model.lag_s + 1e-9
        for j in range(len(history) - 2, -1, -1):
            t, position, u = history[j]
            if position is None or u is None:
                return None
            if t <= cause_t:
                neighbours = [history[i][2] for i in (j - 1, j + 1) if 0 <= i < len(history)]
                step = max([float(np.hypot(*(u - n))) for n in neighbours if n is not None], default=0.0)
                if j + 1 < len(history) - 1:  # the window [t0, t1] moved lag_s back ends in the next command
                    t_next, _, u_next = history[j + 1]
                    share = min(max((t1 - self.model.lag_s - t_next - 1e-9) / (t1 - t0), 0.0), 1.0)
                    if share > 0 and u_next is not None:
                        u = (1 - share) * u + share * u_next
                return u, (p1 - p0) / (t1 - t0), step
        return None

    # ---- guarded learning --------------------------------------------------------------

    def learn(self, u: np.ndarray, velocity: np.ndarray, command_step_hz: float = 0.0) -> str | None:
        """One lag-corrected sample (command u (2,), measured velocity (2,), the largest change of the command
        next to it); None, or why it was not learned."""
        s = self.settings
        self._seen += 1
        u, velocity = np.asarray(u, dtype=float), np.asarray(velocity, dtype=float)
        if not (np.isfinite(u).all() and np.isfinite(velocity).all()):
            return self._refuse("not finite", f"non-finite sample u = {u.tolist()}, v = {velocity.tolist()}")
        if velocity[0] == 0.0 and velocity[1] == 0.0 and np.any(u != 0.0):
            return self._refuse(
                "frozen camera",
                f"the position repeated exactly under a {np.hypot(*u):.2f} Hz field (frozen camera?)",
            )
        residual = velocity - self._mean_velocity(u[None], self._bins())[0]
        self._prequential.append((u, residual))
        offset = _median(self._residuals) if len(self._residuals) >= MIN_RECENT else np.zeros(2)
        z = self._outlier_z(u, np.abs(residual - offset))
        if command_step_hz > s.max_command_step_hz and z is None:
            return self._refuse(
                "command not steady",
                f"the command changed by {command_step_hz:.2f} Hz around the "
                "sample's cause: its motion mixes two commands",
            )
        self._residuals.append(residual)
        if z is not None:  # reported as an outlier, the graver cause, even when the command also jumped
            return self._refuse(
                "outlier",
                f"velocity {z:.1f} sigma from the model and the recent samples (a lost or misdetected frame?)",
            )
        x = u / self.model.f_max_hz
        self._passed += 1
        if self._passed % s.holdout_every == 0:
            self._holdout.append((u, velocity))
            self.counts["held back"] += 1
            return "held back"
        if not all(online.fits(x) for online in self.online):
            return self._refuse(
                "buffer full",
                f"buffer full ({s.max_bins} bins) and u = {u.round(2).tolist()} "
                "is in a new cell: the model keeps what it has",
            )
        residual = velocity - self.model.calibration.gain_matrix_ @ u - self.model.calibration.drift_
        for online, target in zip(self.online, residual):
            online.add(x, float(target))
        self._learned.append((u, velocity))
        self.counts["learned"] += 1
        if len(self._learned) - self._checkpoint[0] >= s.check_every and len(self._holdout) >= s.min_holdout:
            return self._check()
        return None

    def _outlier_z(self, u: np.ndarray, miss: np.ndarray) -> float | None:
        """How many predicted stds the miss is, when that is more than outlier_sigma; else None. The cheap
        bound (the least std there is) comes first: the full predictive std costs a GP variance."""
        sigma = self.settings.outlier_sigma
        if np.max(miss / self._noise_std) <= sigma:
            return None
        z = float(np.max(miss / self.model.predict_velocity(u[None])[1][0]))
        return z if z > sigma else None

    def _check(self) -> str | None:
        """Score the model against the last checkpoint on the held-back samples; roll back if it got worse."""
        u = np.array([h[0] for h in self._holdout])
        velocity = np.array([h[1] for h in self._holdout])
        now = float(np.abs(self._mean_velocity(u, self._bins()) - velocity).mean())
        kept, states, alphas = self._checkpoint
        before = float(
            np.abs(self._mean_velocity(u, [(st[0], a) for st, a in zip(states, alphas)]) - velocity).mean()
        )
        if now > before * (1 + self.settings.tolerance):
            dropped = len(self._learned) - kept
            del self._learned[kept:]
            self.counts["learned"] -= dropped
            for online, state in zip(self.online, states):
                online.restore(state)
            self.model.revision += 1
            self.holdout_mae.append(before)
            return self._refuse(
                "rolled back",
                f"the last {dropped} samples raised the held-back error from "
                f"{before:.3g} to {now:.3g} {self.model.velocity_unit}",
            )
        for online in self.online:  # rounding errors of the updates never pile up: refactor now and then
            if online.updates >= REFACTOR_EVERY:
                online.restore(online.state())
        self._checkpoint = self._snapshot()
        self.model.revision += 1  # a controller that tabulates the model refreshes its table now
        self.holdout_mae.append(now)
        return None

    def _bins(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(o.gp.inputs_, o.gp.alpha_) for o in self.online]

    def _mean_velocity(self, u: np.ndarray, bins: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """The model's mean velocity at u (n, 2) with the GP posterior given per axis as (inputs, alpha)."""
        x = u / self.model.f_max_hz
        gp_mean = [
            gp._kernel(x, inputs) @ alpha for gp, (inputs, alpha) in zip(self.model.processes or (), bins)
        ]
        return self.model.calibration.predict(u) + np.column_stack(gp_mean)

    def _snapshot(self) -> tuple[int, tuple, tuple]:
        """(samples learned, per-axis (inputs, targets, counts), per-axis alpha): what a roll-back returns to."""
        return (
            len(getattr(self, "_learned", ())),
            tuple(o.state() for o in self.online),
            tuple(o.gp.alpha_.copy() for o in self.online),
        )

    def _refuse(self, kind: str, reason: str) -> str:
        self.counts[kind] += 1
        if len(self.events) < MAX_EVENTS:
            self.events.append({"sample": self._seen, "kind": kind, "reason": reason})
        return reason

    # ---- what the run leaves ------------------------------------------------------------

    def learned_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, velocity) of the samples the model holds from this run (rolled-back ones left out)."""
        return (
            np.array([u for u, _ in self._learned]).reshape(-1, 2),
            np.array([v for _, v in self._learned]).reshape(-1, 2),
        )

    def updated_model(self, source: str) -> CellbotModel:
        """The model as learned so far, for a file: its training samples gain the run's learned samples
        (so a later refit or `cellbot iterate` starts from them), its metadata names the run, and its
        sigma is scaled on the run's prequential misses (see the module docstring; as `refine` scales
        on its run), when there are enough of them."""
        u, velocity = self.learned_samples()
        m = self.model
        metadata = {
            **m.metadata,
            "sources": [*m.metadata.get("sources", []), source],
            "online": {"samples_learned": len(u), "counts": dict(self.counts)},
        }
        model = CellbotModel(
            m.calibration,
            m.velocity_unit,
            m.f_max_hz,
            lag_s=m.lag_s,
            processes=m.processes,
            training_u=np.concatenate([m.training_u, u]),
            training_velocity=np.concatenate([m.training_velocity, velocity]),
            metadata=metadata,
        )
        seen_u = np.array([u for u, _ in self._prequential]).reshape(-1, 2)
        misses = np.array([miss for _, miss in self._prequential]).reshape(-1, 2)
        # the velocities that miss the model left behind as the samples missed the model before them
        return model.sigma_scaled_on(seen_u, model.predict_velocity(seen_u)[0] + misses)

    def report(self) -> dict[str, Any]:
        """What online learning did, for the run log: counts per outcome, the reasons, the held-back error."""
        return {
            "settings": asdict(self.settings),
            "counts": dict(self.counts),
            "bins": [o.size for o in self.online],
            "holdout_mae": [round(e, 4) for e in self.holdout_mae],
            "events": self.events,
        }


def _median(vectors) -> np.ndarray:
    """Per-axis median of a few 2-vectors (sorting in Python: cheaper than numpy at this size)."""
    n = len(vectors)
    columns = (sorted(v[0] for v in vectors), sorted(v[1] for v in vectors))
    return np.array([(c[(n - 1) // 2] + c[n // 2]) / 2 for c in columns])
