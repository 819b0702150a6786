"""Scenario files: documented defaults, complete shipped files, round trips, errors that say what to fix."""

import dataclasses
import tomllib

import numpy as np
import pytest

from cellbot.sim import scenario as sc
from cellbot.sim.physics import COIL_AXIS, CellbotPhysics

SHIPPED = sc.shipped()


def all_keys(scenario: sc.Scenario) -> list[tuple[str, str]]:
    return [(name, f.name) for name in sc.SECTIONS for f in dataclasses.fields(getattr(scenario, name))]


def test_the_default_file_is_the_documented_dataclass_defaults():
    assert sc.load_default() == sc.Scenario()
    assert (sc.SCENARIO_DIR / "default.toml").read_text() == sc.Scenario().to_toml()


def test_every_field_has_documentation():
    for name, key in all_keys(sc.Scenario()):
        f = next(f for f in dataclasses.fields(sc.SECTIONS[name]) if f.name == key)
        assert len(f.metadata["doc"]) > 10, f"[{name}] {key} has no documentation"


def test_the_shipped_scenarios_include_harder_ones():
    assert "default" in SHIPPED and len(SHIPPED) >= 4


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_scenario_loads_lists_every_parameter_and_round_trips(name):
    path = sc.SCENARIO_DIR / f"{name}.toml"
    scenario = sc.load(path)
    table = tomllib.loads(path.read_text())
    missing = [f"[{s}] {k}" for s, k in all_keys(scenario) if k not in table[s]]
    assert not missing, f"{path} lacks {missing}"
    assert scenario.name == name
    assert sc.loads(scenario.to_toml()) == scenario
    assert sc.load(name) == scenario  # a bare name finds the shipped file


def test_dump_writes_what_load_reads(tmp_path):
    scenario = dataclasses.replace(
        sc.Scenario(), seed=42, physics=dataclasses.replace(sc.Scenario().physics, latency_s=0.25)
    )
    scenario.dump(tmp_path / "run.toml")
    assert sc.load(tmp_path / "run.toml") == scenario


def test_a_partial_file_takes_the_defaults_for_what_it_omits(tmp_path):
    path = tmp_path / "partial.toml"
    path.write_text('version = 1\nname = "x"\n[physics]\ndiffusion_um2_s = 2\n')
    scenario = sc.load(path)
    assert scenario.physics.diffusion_um2_s == 2.0 and isinstance(scenario.physics.diffusion_um2_s, float)
    assert scenario.camera == sc.CameraParams() and scenario.rig == sc.RigParams()


@pytest.mark.parametrize(
    "text, expected",
    [
        ("version = 1\n[physics]\ndifusion_um2_s = 1\n", ["[physics]", "difusion_um2_s", "diffusion_um2_s"]),
        ("version = 1\n[optics]\n", ["optics", "top level takes"]),
        ("version = 1\n[camera]\nwidth_px = 12.5\n", ["[camera]", "width_px", "expected int"]),
        ('version = 1\n[camera]\num_per_px = "0.3"\n', ["[camera]", "um_per_px", "expected a number"]),
        (
            "version = 1\n[physics]\ndiffusion_um2_s = -0.1\n",
            ["[physics]", "diffusion_um2_s", "use a value >= 0"],
        ),
        ("version = 1\n[physics]\nchirality = 0\n", ["chirality", "use one of -1, 1"]),
        (
            "version = 1\n[physics]\nsubstep_s = 1e-4\nfield_sample_s = 1e-3\n",
            ["field_sample_s", "<= substep_s"],
        ),
        ("version = 1\n[rig]\ncoil_wiring = [1, -1]\n", ["[rig]", "coil_wiring", "give 6"]),
        ("version = 1\n[camera]\ndrop_probability = 1.5\n", ["drop_probability", "<= 1.0"]),
        ("version = 1\nseed = -3\n", ["seed", "non-negative integer"]),
        ("version = 2\n", ["version = 2", "set `version = 1`"]),
        ("name = 'no version'\n", ["version = None", "set `version = 1`"]),
        ("version = 1\n[physics\n", ["not valid TOML", "fix the syntax"]),
    ],
)
def test_bad_files_get_an_error_naming_the_file_the_field_and_the_fix(tmp_path, text, expected):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(sc.ScenarioError) as error:
        sc.load(path)
    message = str(error.value)
    assert str(path) in message
    for part in expected:
        assert part in message, f"{part!r} not in {message!r}"


def test_a_missing_file_names_the_shipped_scenarios(tmp_path):
    with pytest.raises(sc.ScenarioError, match="no such file.*shipped scenarios: .*default"):
        sc.load(tmp_path / "nothing.toml")


def circular_training(scenario: sc.Scenario, frame_s: float = 0.1, amplitude: float = 0.8):
    """The paper's learning phase in simulation: f = 1..5 Hz, heading swept 0..2 pi, a position per frame."""
    physics = CellbotPhysics(scenario)
    rate_s, phase, t = 1e-4, 0.0, 0.0
    positions, commands = [], []
    for f in [1.0, 2.0, 3.0, 4.0, 5.0]:
        for heading in np.tile(np.linspace(0, 2 * np.pi, 160, endpoint=False), 3):
            local = rate_s * np.arange(round(frame_s / rate_s) + 1)
            angle = phase + 2 * np.pi * f * local
            field = amplitude * np.stack(
                [np.sin(angle) * np.cos(heading), np.sin(angle) * np.sin(heading), np.cos(angle)], axis=1
            )
            physics.advance(t + frame_s, t + local, field[:, COIL_AXIS] * [1, -1, 1, -1, 1, -1])
            phase, t = phase + 2 * np.pi * f * frame_s, t + frame_s
            positions.append(physics.position_um.copy())
            commands.append((heading, f))
    return np.array(positions), np.array(commands)


def test_the_default_scenario_resembles_the_lab_data():
    """Per-Hz speed 13-16 px/s, axis gains ~20 % apart, 95 deg, mirrored in the image, linear MAE near the paper's."""
    scenario = sc.Scenario()
    positions, commands = circular_training(scenario)
    pixels = positions / scenario.camera.um_per_px * [1, -1]  # image axes, y down
    velocity = np.gradient(pixels, 0.1, axis=0)
    heading, f = commands.T
    features = np.column_stack([f * np.cos(heading), f * np.sin(heading), np.ones_like(f)])
    fit = np.linalg.lstsq(features, velocity, rcond=None)[0]
    gains = np.linalg.norm(fit[:2], axis=1)  # px/s per Hz of u_x and of u_y
    assert np.all((12.0 < gains) & (gains < 17.0)) and 1.15 < gains.max() / gains.min() < 1.35
    motion_of_ux_deg = np.degrees(np.arctan2(-fit[0, 1], fit[0, 0]))  # back to stage axes
    assert motion_of_ux_deg == pytest.approx(95.0, abs=3.0)
    assert np.linalg.det(fit[:2]) < 0  # mirrored in the image (y down), as the lab recording is
    mae = np.abs(velocity - features @ fit).mean(axis=0)
    assert np.all((6.0 < mae) & (mae < 12.0))  # the paper: 9.64 / 10.18 px/s for its linear model
