"""A simulation scenario: every physical, camera and rig parameter of one simulated run.

One TOML file per scenario (sim/scenarios/*.toml). The dataclasses below are the
single source of every default and its documentation; `Scenario.to_toml()` writes
them out with their documentation as comments, so a run can record exactly the
scenario it used and `sim/scenarios/default.toml` is the documented reference.
A file may omit keys (they take the defaults) but not add unknown ones.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from cellbot.settings_file import SettingsError, from_table
from cellbot.settings_file import setting as _param

FORMAT_VERSION = 1
SCENARIO_DIR = Path(__file__).with_name("scenarios")
NOT_SCENARIOS = (
    "distribution",
)  # sim/scenarios/distribution.toml: the campaign's ranges (cellbot.sim.distribution)


class ScenarioError(SettingsError):
    """A scenario file that cannot be used; the message names the file, the field and the fix."""


@dataclass(frozen=True)
class PhysicsParams:
    """The cellbot's motion: p_dot = a0 f g(f) dir(heading) + disturbances (stage frame, um, s)."""

    rolling_um_per_cycle: float = _param(
        5.2,
        "a0: distance rolled per field turn (um/cycle); with the axis gains and 0.345 um/px it gives the lab "
        "data's 13-16 px/s per Hz",
        minimum=0.0,
    )
    chirality: int = _param(
        1,
        "+1: the bot rolls along unit(omega x z) for field rotation vector omega; -1: the opposite way",
        choices=(-1, 1),
    )
    coil_to_stage_rotation_rad: float = _param(
        math.radians(95.0),
        "rotation from the coil-frame rolling direction to the stage-frame motion (rad); "
        "calibration must learn it",
        minimum=-2 * math.pi,
        maximum=2 * math.pi,
    )
    coil_to_stage_handedness: int = _param(
        1,
        "+1: coil and stage frames have the same handedness; -1: mirrored (coil y flipped before the rotation)",
        choices=(-1, 1),
    )
    gain_x: float = _param(
        1.1, "relative speed gain along stage x (the lab data's axis gains differ ~25 %)", minimum=0.0
    )
    gain_y: float = _param(0.9, "relative speed gain along stage y", minimum=0.0)
    gain_slope_per_hz: float = _param(
        -0.05,
        "frequency-dependent gain g(f) = max(0, 1 + slope (f - reference)) (1/Hz)",
        minimum=-10.0,
        maximum=10.0,
    )
    gain_reference_hz: float = _param(3.0, "frequency at which g(f) = 1 (Hz)", minimum=0.0)
    stepout_hz_at_full_field: float = _param(
        8.0,
        "step-out cut-off at |B| = 1 (Hz), proportional to |B|; above it the bot slips and its mean rotation "
        "rate falls to f - sqrt(f^2 - f_cut^2)",
        above=0.0,
    )
    adhesion_below_hz: float = _param(
        0.2,
        "below this field rotation rate the bot sticks to the surface and does not roll (Hz)",
        minimum=0.0,
    )
    flow_x_um_s: float = _param(0.3, "constant drift (flow) along stage x (um/s)")
    flow_y_um_s: float = _param(-0.7, "constant drift (flow) along stage y (um/s)")
    heading_bias_um_per_cycle: float = _param(
        1.4,
        "heading-dependent bias: f_roll * b * [cos(n h + phase), sin(n h + phase)] with h the coil-frame "
        "heading (um/cycle)",
        minimum=0.0,
    )
    heading_bias_harmonic: int = _param(2, "n, the bias's harmonic of the heading", minimum=0, maximum=16)
    heading_bias_phase_rad: float = _param(0.6, "phase of the heading-dependent bias (rad)")
    diffusion_um2_s: float = _param(
        0.25, "Brownian translational diffusion coefficient D: variance 2 D t per axis (um^2/s)", minimum=0.0
    )
    latency_s: float = _param(
        0.05, "actuation latency between the field and the bot's response (s)", minimum=0.0, maximum=10.0
    )
    substep_s: float = _param(1e-3, "motion integration sub-step (s)", above=0.0, maximum=0.1)
    field_sample_s: float = _param(
        1e-4,
        "resolution at which the coil field is sampled to measure its rotation (s); <= substep_s",
        above=0.0,
        maximum=0.1,
    )
    start_x_um: float = _param(0.0, "initial stage x of the bot (um)")
    start_y_um: float = _param(0.0, "initial stage y of the bot (um)")

    def check(self) -> None:
        if self.field_sample_s > self.substep_s:
            raise ValueError(
                f"field_sample_s = {self.field_sample_s} exceeds substep_s = {self.substep_s}; "
                "make it <= substep_s"
            )


@dataclass(frozen=True)
class CameraParams:
    """The microscope camera: frame geometry, the image/stage frame, illumination, noise and the scene."""

    width_px: int = _param(2448, "frame width (px); the lab camera is 2448 x 2048", minimum=16)
    height_px: int = _param(2048, "frame height (px)", minimum=16)
    frame_rate_hz: float = _param(10.0, "frame rate (Hz); the lab ran its camera near 10 fps", above=0.0)
    um_per_px: float = _param(
        0.345,
        "pixel scale (um/px): 3.45 um pixels at 10x, matching the lab screenshot's 100 um scale bar",
        above=0.0,
    )
    stage_origin_x_px: float = _param(1224.0, "image x of the stage origin (px)")
    stage_origin_y_px: float = _param(1024.0, "image y of the stage origin (px)")
    stage_to_image_rotation_rad: float = _param(
        0.0,
        "camera rotation about the optical axis (rad); the image y axis always points down (stage y up)",
        minimum=-2 * math.pi,
        maximum=2 * math.pi,
    )
    background_level: float = _param(
        165.0, "mean bright-field level (grey levels of 255)", above=0.0, maximum=255.0
    )
    gradient_x: float = _param(
        0.06,
        "illumination change from the frame centre to its right edge (fraction)",
        minimum=-0.9,
        maximum=0.9,
    )
    gradient_y: float = _param(
        -0.04,
        "illumination change from the frame centre to its bottom edge (fraction)",
        minimum=-0.9,
        maximum=0.9,
    )
    vignetting: float = _param(
        0.08, "illumination loss in the frame corners (fraction)", minimum=0.0, maximum=0.9
    )
    blur_sigma_px: float = _param(1.2, "Gaussian defocus blur (px)", minimum=0.0, maximum=20.0)
    electrons_per_level: float = _param(
        12.0, "photo-electrons per grey level; shot noise std is sqrt(level / this) levels", above=0.0
    )
    shot_noise: bool = _param(
        True, "photon shot noise on (false and read_noise_levels = 0 give clean frames)"
    )
    read_noise_levels: float = _param(1.0, "read noise std (grey levels)", minimum=0.0)
    cell_diameter_um: float = _param(16.0, "diameter of the cell carrying the bot (um)", above=0.0)
    cell_interior_contrast: float = _param(
        -0.2, "relative brightness change inside the cell", minimum=-1.0, maximum=1.0
    )
    halo_contrast: float = _param(
        0.25, "relative brightness of the bright halo at the cell edge", minimum=-1.0, maximum=2.0
    )
    halo_width_um: float = _param(0.8, "width (std) of the halo ring (um)", above=0.0)
    robot_diameter_um: float = _param(3.5, "diameter of the dark robot (um)", above=0.0)
    robot_contrast: float = _param(
        -0.6, "relative brightness change of the robot (dark: negative)", minimum=-1.0, maximum=1.0
    )
    robot_offset_x_um: float = _param(1.5, "robot position relative to the cell centre, stage x (um)")
    robot_offset_y_um: float = _param(-1.0, "robot position relative to the cell centre, stage y (um)")
    debris_count: int = _param(60, "static dark debris specks in the full frame", minimum=0, maximum=100000)
    debris_diameter_um: float = _param(
        6.0, "largest debris diameter (um); each speck is 0.3..1 of it", above=0.0
    )
    debris_contrast: float = _param(
        -0.15, "strongest debris contrast; each speck is 0.3..1 of it", minimum=-1.0, maximum=1.0
    )
    distractor_cell_count: int = _param(
        3, "static empty cells (halo discs without a robot) in the full frame", minimum=0, maximum=10000
    )
    drop_probability: float = _param(
        0.0, "probability that a frame is dropped (render returns None)", minimum=0.0, maximum=1.0
    )


@dataclass(frozen=True)
class RigParams:
    """The simulated coil rig: how duties become field."""

    coil_wiring: list[float] = _param(
        [1.0, -1.0, 1.0, -1.0, 1.0, -1.0],
        "per-coil field per unit duty, coils +X -X +Y -Y +Z -Z: "
        "B_axis = 0.5 (w_plus duty_plus + w_minus duty_minus); a sign error here is a miswired coil",
    )
    coil_time_constant_s: float = _param(
        5e-4, "first-order lag of coil current behind duty, L/R (s); 0: none", minimum=0.0, maximum=1.0
    )
    field_update_hz: float = _param(
        8000.0,
        "rate of the emulated firmware's field synthesis (Hz); the real one's is 8 kHz",
        minimum=1000.0,
    )

    def check(self) -> None:
        if len(self.coil_wiring) != 6:
            raise ValueError(
                f"coil_wiring has {len(self.coil_wiring)} entries; give 6, for +X -X +Y -Y +Z -Z"
            )


@dataclass(frozen=True)
class ObstacleParams:
    """Obstacle cells (other cells, debris) in the stage frame: rendered by the camera, solid for the physics."""

    x_um: list[float] = _param([], "stage x of each obstacle's centre (um)")
    y_um: list[float] = _param([], "stage y of each obstacle's centre (um), one per x_um")
    radius_um: list[float] = _param(
        [],
        "radius of each obstacle (um), one per x_um; the cellbot's outline (the carrying cell) stops at it",
        above=0.0,
    )

    def check(self) -> None:
        if not len(self.x_um) == len(self.y_um) == len(self.radius_um):
            raise ValueError(
                f"x_um, y_um and radius_um have {len(self.x_um)}, {len(self.y_um)} and "
                f"{len(self.radius_um)} entries; give one of each per obstacle"
            )


SECTIONS = {"physics": PhysicsParams, "camera": CameraParams, "rig": RigParams, "obstacles": ObstacleParams}


@dataclass(frozen=True)
class Scenario:
    """One simulated run's world; `seed` makes every random draw in it reproducible."""

    name: str = "default"
    description: str = (
        "Resembles the lab's 10x data: 13-16 px/s per Hz, axis gains 20 % apart, motion 95 deg from "
        "the command, mirrored in the image (y down) as in the lab recording."
    )
    seed: int = 1
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    camera: CameraParams = field(default_factory=CameraParams)
    rig: RigParams = field(default_factory=RigParams)
    obstacles: ObstacleParams = field(default_factory=ObstacleParams)

    def to_toml(self) -> str:
        """The scenario as a complete, documented TOML text that `loads` reads back unchanged."""
        lines = [
            f"# cellbot simulation scenario (format version {FORMAT_VERSION}). Units are in the key names.",
            f"version = {FORMAT_VERSION}",
            f"name = {_toml_value(self.name)}",
            f"description = {_toml_value(self.description)}",
            "# seed of every random draw (Brownian motion, noise, debris, dropped frames)",
            f"seed = {self.seed}",
        ]
        for section_name in SECTIONS:
            section = getattr(self, section_name)
            lines += ["", f"[{section_name}]", f"# {type(section).__doc__}"]
            for f in dataclasses.fields(section):
                lines += [f"# {f.metadata['doc']}", f"{f.name} = {_toml_value(getattr(section, f.name))}"]
        return "\n".join(lines) + "\n"

    def dump(self, path: str | Path) -> None:
        Path(path).write_text(self.to_toml())


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def from_dict(table: dict, source: str = "<scenario>") -> Scenario:
    """A Scenario from a parsed TOML table; errors name `source`, the field and the fix."""
    top = {"version", "name", "description", "seed", *SECTIONS}
    unknown = sorted(set(table) - top)
    if unknown:
        raise ScenarioError(
            f"{source}: unknown key(s) {', '.join(unknown)}; the top level takes "
            f"{', '.join(sorted(top))} (see sim/scenarios/default.toml)"
        )
    version = table.get("version")
    if version != FORMAT_VERSION:
        raise ScenarioError(
            f"{source}: version = {version!r}; this simulator reads scenario format "
            f"version {FORMAT_VERSION}: set `version = {FORMAT_VERSION}` at the top"
        )
    kwargs = {}
    for key, kind in (("name", str), ("description", str), ("seed", int)):
        if key in table:
            if type(table[key]) is not kind or (kind is int and table[key] < 0):
                raise ScenarioError(
                    f"{source}: {key} = {table[key]!r}; give a "
                    f"{'non-negative integer' if kind is int else 'string'}"
                )
            kwargs[key] = table[key]
    try:
        for name, cls in SECTIONS.items():
            kwargs[name] = from_table(cls, table.get(name, {}), f"{source} [{name}]")
    except SettingsError as exc:
        raise ScenarioError(str(exc)) from None
    scenario = Scenario(**kwargs)
    _check_start_clear(scenario, source)
    return scenario


def with_obstacle_cells(scenario: Scenario, circles, source: str = "the obstacles given") -> Scenario:
    """The scenario with obstacle cells (x_um, y_um, radius_um) added to its own."""
    if not circles:
        return scenario
    o = scenario.obstacles
    x, y, r = (list(v) for v in zip(*circles))
    added = dataclasses.replace(scenario, obstacles=ObstacleParams(o.x_um + x, o.y_um + y, o.radius_um + r))
    try:
        added.obstacles.check()
    except ValueError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    _check_start_clear(added, source)
    return added


def _check_start_clear(scenario: Scenario, source: str) -> None:
    """The cellbot's outline (the carrying cell) must start outside every obstacle."""
    p, c, o = scenario.physics, scenario.camera, scenario.obstacles
    cell = (p.start_x_um - c.robot_offset_x_um, p.start_y_um - c.robot_offset_y_um)
    for i, (x, y, r) in enumerate(zip(o.x_um, o.y_um, o.radius_um)):
        gap = math.hypot(cell[0] - x, cell[1] - y) - r - c.cell_diameter_um / 2
        if gap < 0:
            raise ScenarioError(
                f"{source} [obstacles]: obstacle {i} at ({x:g}, {y:g}) um overlaps the cellbot's "
                f"start by {-gap:.1f} um; move it or the start ([physics] start_x_um, start_y_um)"
            )


def loads(text: str, source: str = "<scenario>") -> Scenario:
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML ({exc}); fix the syntax there") from None
    return from_dict(table, source)


def load(path: str | Path) -> Scenario:
    """Read a scenario file; a bare name such as "step_out" means sim/scenarios/step_out.toml."""
    path = Path(path)
    if not path.exists() and path.parent == Path(".") and (SCENARIO_DIR / f"{path.stem}.toml").exists():
        path = SCENARIO_DIR / f"{path.stem}.toml"
    if not path.is_file():
        raise ScenarioError(
            f"{path}: no such file; give a scenario file or one of the shipped scenarios: "
            f"{', '.join(shipped())}"
        )
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot be read as text ({exc}); give a TOML scenario file") from None
    return loads(text, str(path))


def load_default() -> Scenario:
    return load(SCENARIO_DIR / "default.toml")


def shipped() -> list[str]:
    """Names of the scenarios shipped in sim/scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml") if p.stem not in NOT_SCENARIOS)
