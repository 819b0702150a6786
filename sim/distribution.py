"""A scenario distribution: ranges for the physics, rig and camera of the rigs a controller must cope with.

One TOML file (sim/scenarios/distribution.toml documents the format and the
ranges). `ScenarioDistribution.draw(seed, index)` gives one `Draw`: a valid
scenario plus the path speed and size it is tracked at, set from its own top
speed so that every draw is feasible. Draw i of seed S depends on (S, i) alone.
`obstacle_field(seed, index, run, ...)` gives a random field of obstacle cells
between the cellbot's start and a goal (the obstacle campaign's goto runs),
from its own stream (S, i, run).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from .physics.coil_field import settled_magnitude
from .physics.motion import RollingMotion
from .scenario import SCENARIO_DIR, SECTIONS, Scenario, ScenarioError, from_dict, load

FORMAT_VERSION = 1
DEFAULT_DISTRIBUTION = SCENARIO_DIR / "distribution.toml"
LEMNISCATE_LENGTH_PER_HALF_WIDTH = 5.244115  # perimeter of a lemniscate of Bernoulli / its half width
KINDS = ("uniform", "log_uniform", "integers", "choice")
RELATIVE = ("axis_gain_ratio", "heading_bias_fraction", "flow_fraction", "flow_direction_rad")
PATH_KEYS = ("speed_fraction", "lap_s", "min_speed_um_s")
FIELD_SPECS = ("count", "radius_um", "goal_distance_um")  # [obstacle_field] keys drawn by a spec
FIELD_NUMBERS = ("corridor_um", "free_um")  # [obstacle_field] keys that are plain positive numbers
FIELD_STREAM = 1_000_003  # marks the obstacle fields' random streams apart from the scenarios'
PLACEMENT_TRIES = 200  # tries to place one obstacle clear of the others, the start and the goal
MAX_ATTEMPTS = 100
HEADINGS = 120  # command headings, frequencies and travel directions the top speed is found on
FREQUENCIES = 11
DIRECTIONS = 72


@dataclass(frozen=True)
class Draw:
    """One drawn scenario and the lemniscate it is tracked on."""

    index: int
    scenario: Scenario
    path_speed_um_s: float
    path_size_um: float
    slowest_top_speed_um_s: float


@dataclass(frozen=True)
class ObstacleField:
    """Obstacle cells (x_um, y_um, radius_um) between a start and a goal (stage um): one goto run's world."""

    run: int
    circles: tuple[tuple[float, float, float], ...]
    goal_um: tuple[float, float]


class ScenarioDistribution:
    """Parameter ranges (section -> field -> spec) over a base scenario; see distribution.toml."""

    def __init__(
        self,
        base: Scenario,
        ranges: dict[str, dict[str, dict]],
        relative: dict[str, dict],
        *,
        speed_fraction: float,
        lap_s: float,
        min_speed_um_s: float,
        obstacle_field: dict | None = None,
        name: str = "distribution",
    ):
        self.base = base
        self.ranges = ranges
        self.relative = relative
        self.speed_fraction = speed_fraction
        self.lap_s = lap_s
        self.min_speed_um_s = min_speed_um_s
        self.obstacle_field_spec = obstacle_field or {}
        self.name = name

    @classmethod
    def load(cls, path: str | Path = DEFAULT_DISTRIBUTION) -> ScenarioDistribution:
        path = Path(path)
        try:
            table = tomllib.loads(path.read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ScenarioError(
                f"{path}: cannot be read as a TOML distribution ({exc}); start from {DEFAULT_DISTRIBUTION}"
            ) from None
        return cls.from_dict(table, str(path))

    @classmethod
    def from_dict(cls, table: dict, source: str = "<distribution>") -> ScenarioDistribution:
        if table.get("version") != FORMAT_VERSION:
            raise ScenarioError(
                f"{source}: version = {table.get('version')!r}; set `version = {FORMAT_VERSION}`"
            )
        unknown = sorted(
            set(table) - {"version", "name", "base", "relative", "path", "obstacle_field", *SECTIONS}
        )
        if unknown:
            raise ScenarioError(f"{source}: unknown key(s) {', '.join(unknown)}; see {DEFAULT_DISTRIBUTION}")
        ranges = {}
        for section, kind in SECTIONS.items():
            names = {f.name for f in dataclasses.fields(kind)}
            for key, spec in table.get(section, {}).items():
                if key not in names:
                    raise ScenarioError(
                        f"{source}: [{section}] {key} is not a scenario parameter; "
                        "use a name from sim/scenarios/default.toml"
                    )
                _check_spec(spec, f"{source}: [{section}] {key}")
            ranges[section] = dict(table.get(section, {}))
        relative = dict(table.get("relative", {}))
        for key, spec in relative.items():
            if key not in RELATIVE:
                raise ScenarioError(f"{source}: [relative] {key}; use one of {', '.join(RELATIVE)}")
            _check_spec(spec, f"{source}: [relative] {key}")
        path = table.get("path", {})
        missing = [k for k in PATH_KEYS if not isinstance(path.get(k), (int, float)) or path.get(k) <= 0]
        if missing or set(path) - set(PATH_KEYS):
            raise ScenarioError(f"{source}: [path] needs positive {', '.join(PATH_KEYS)} (and nothing else)")
        return cls(
            load(table.get("base", "default")),
            ranges,
            relative,
            obstacle_field=_checked_field(table.get("obstacle_field", {}), source),
            name=str(table.get("name", source)),
            **{k: float(path[k]) for k in PATH_KEYS},
        )

    def draw(self, seed: int, index: int, f_max_hz: float) -> Draw:
        """Draw `index` of `seed`: redrawn (next attempt's stream) while its path would be slower than allowed."""
        for attempt in range(MAX_ATTEMPTS):
            rng = np.random.default_rng([seed, index, attempt])
            scenario = self._scenario(rng, seed, index, f_max_hz)
            slowest = float(top_speeds(scenario, f_max_hz).min())
            speed = self.speed_fraction * slowest
            if speed >= self.min_speed_um_s:
                size = speed * self.lap_s / LEMNISCATE_LENGTH_PER_HALF_WIDTH
                return Draw(index, scenario, speed, size, slowest)
        raise ScenarioError(
            f"{MAX_ATTEMPTS} draws in a row were slower than min_speed_um_s = "
            f"{self.min_speed_um_s}; narrow the ranges or lower it"
        )

    def obstacle_field(
        self, seed: int, index: int, run: int, start_um, path_exists: Callable[[ObstacleField], bool]
    ) -> ObstacleField:
        """Field `run` of scenario `index` of `seed`: the goal in a random direction from `start_um`, and
        obstacle cells in the corridor between them, none overlapping another, each at least `free_um`
        from start and goal; drawn again (next stream) until `path_exists` says it can be crossed."""
        spec = self.obstacle_field_spec
        if not spec:
            raise ScenarioError(
                f"{self.name}: no [obstacle_field] section; add one (see {DEFAULT_DISTRIBUTION})"
            )
        start = np.asarray(start_um, dtype=float)
        for attempt in range(MAX_ATTEMPTS):
            rng = np.random.default_rng([seed, index, FIELD_STREAM, run, attempt])
            distance = _sample(spec["goal_distance_um"], rng)
            direction = rng.uniform(-math.pi, math.pi)
            along = np.array([math.cos(direction), math.sin(direction)])
            goal = start + distance * along
            circles = _placed(rng, _sample(spec["count"], rng), spec, start, goal, along)
            field = ObstacleField(run, circles, (float(goal[0]), float(goal[1])))
            if circles is not None and path_exists(field):
                return field
        raise ScenarioError(
            f"{self.name}: {MAX_ATTEMPTS} obstacle fields in a row could not be crossed or placed; "
            "lower [obstacle_field] count or radius_um, or widen corridor_um"
        )

    def _scenario(self, rng: np.random.Generator, seed: int, index: int, f_max_hz: float) -> Scenario:
        sections = {
            name: {key: _sample(spec, rng) for key, spec in self.ranges.get(name, {}).items()}
            for name in SECTIONS
        }
        relative = {key: _sample(spec, rng) for key, spec in self.relative.items()}
        physics = {**dataclasses.asdict(self.base.physics), **sections["physics"]}
        if "axis_gain_ratio" in relative:
            physics["gain_x"] = math.sqrt(relative["axis_gain_ratio"])
            physics["gain_y"] = 1.0 / physics["gain_x"]
        if "heading_bias_fraction" in relative:
            physics["heading_bias_um_per_cycle"] = (
                relative["heading_bias_fraction"] * physics["rolling_um_per_cycle"]
            )
        if "flow_fraction" in relative:
            top = physics["rolling_um_per_cycle"] * f_max_hz * min(physics["gain_x"], physics["gain_y"])
            direction = relative.get("flow_direction_rad", 0.0)
            flow = relative["flow_fraction"] * top
            physics["flow_x_um_s"], physics["flow_y_um_s"] = (
                flow * math.cos(direction),
                flow * math.sin(direction),
            )
        table = {
            "version": 1,
            "name": f"{self.name}-{seed}-{index:03d}",
            "description": f"draw {index} of seed {seed} from the {self.name} distribution",
            "seed": int(rng.integers(2**31)),
            "physics": physics,
            "camera": {**dataclasses.asdict(self.base.camera), **sections["camera"]},
            "rig": {**dataclasses.asdict(self.base.rig), **sections["rig"]},
        }
        return from_dict(table, f"draw {index} of seed {seed}")


def top_speeds(scenario: Scenario, f_max_hz: float, directions: int = DIRECTIONS) -> np.ndarray:
    """The top speed (um/s) along each of `directions` stage directions, mixing commands up to f_max_hz.

    The velocities of all commands (heading, frequency, the coil lag's field loss included) span a
    convex set (a controller can alternate commands); the top speed along d is how far the ray s d
    stays inside it. 0 where even the ray's start is outside (a flow the bot cannot overcome).
    """
    motion = RollingMotion(scenario.physics)
    heading, frequency = np.meshgrid(
        np.linspace(0, 2 * np.pi, HEADINGS, endpoint=False), np.linspace(0, f_max_hz, FREQUENCIES)
    )
    magnitude = settled_magnitude(frequency.ravel(), 1.0, scenario.rig.coil_time_constant_s)
    velocity = motion.velocity(heading.ravel(), frequency.ravel(), magnitude)
    hull = ConvexHull(velocity)
    normals, offsets = hull.equations[:, :2], hull.equations[:, 2]
    angle = np.linspace(0, 2 * np.pi, directions, endpoint=False)
    towards = np.column_stack([np.cos(angle), np.sin(angle)]) @ normals.T
    if np.any(offsets > 0):  # the origin is outside the set: some directions are unreachable
        return np.zeros(directions)
    with np.errstate(divide="ignore"):
        reach = np.where(towards > 1e-12, -offsets / towards, np.inf)
    return reach.min(axis=1)


def _placed(rng, count: int, spec: dict, start, goal, along):
    """`count` circles in the corridor from start to goal, clear of each other and of both ends; None when
    one does not fit."""
    across = np.array([-along[1], along[0]])
    length = float(np.hypot(*(goal - start)))
    circles: list[tuple[float, float, float]] = []
    for _ in range(count):
        for _ in range(PLACEMENT_TRIES):
            radius = _sample(spec["radius_um"], rng)
            center = (
                start
                + rng.uniform(0.1, 0.9) * length * along
                + rng.uniform(-1.0, 1.0) * spec["corridor_um"] * across
            )
            ends_clear = min(np.hypot(*(center - start)), np.hypot(*(center - goal))) - radius
            others_clear = all(np.hypot(center[0] - x, center[1] - y) > radius + r for x, y, r in circles)
            if ends_clear >= spec["free_um"] and others_clear:
                circles.append((float(center[0]), float(center[1]), float(radius)))
                break
        else:
            return None
    return tuple(circles)


def _checked_field(spec, source: str) -> dict:
    """The [obstacle_field] section, checked (empty when absent: no obstacle campaign from this file)."""
    if not spec:
        return {}
    where = f"{source}: [obstacle_field]"
    if set(spec) != set(FIELD_SPECS + FIELD_NUMBERS):
        raise ScenarioError(f"{where} needs exactly {', '.join(FIELD_SPECS + FIELD_NUMBERS)}")
    for key in FIELD_SPECS:
        _check_spec(spec[key], f"{where} {key}")
    if next(iter(spec["count"])) != "integers":
        raise ScenarioError(f"{where} count: give {{ integers = [low, high] }}")
    for key in FIELD_NUMBERS:
        if not isinstance(spec[key], (int, float)) or spec[key] <= 0:
            raise ScenarioError(f"{where} {key} = {spec[key]!r}; give a positive number (um)")
    return dict(spec)


def _check_spec(spec, where: str) -> None:
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in KINDS:
        raise ScenarioError(
            f"{where} = {spec!r}; give one of {{ {' | '.join(f'{k} = [...]' for k in KINDS)} }}"
        )
    kind, values = next(iter(spec.items()))
    if not isinstance(values, list) or not values or (kind != "choice" and len(values) != 2):
        raise ScenarioError(
            f"{where}: {kind} takes {'a list of values' if kind == 'choice' else '[low, high]'}"
        )
    if kind != "choice" and not values[0] <= values[1]:
        raise ScenarioError(f"{where}: {kind} = {values}; give [low, high] with low <= high")
    if kind == "log_uniform" and values[0] <= 0:
        raise ScenarioError(f"{where}: log_uniform needs low > 0")
    if kind == "integers" and not all(isinstance(v, int) for v in values):
        raise ScenarioError(f"{where}: integers takes two integers")


def _sample(spec: dict, rng: np.random.Generator):
    kind, values = next(iter(spec.items()))
    if kind == "uniform":
        return float(rng.uniform(*values))
    if kind == "log_uniform":
        return float(math.exp(rng.uniform(math.log(values[0]), math.log(values[1]))))
    if kind == "integers":
        return int(rng.integers(values[0], values[1] + 1))
    return values[int(rng.integers(len(values)))]
