"""Scenario files: documented defaults, complete shipped files, round trips, errors that say what to fix."""

import dataclasses
import tomllib

import pytest

from cellbot.sim import scenario as sc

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
    scenario = dataclasses.replace(sc.Scenario(), seed=42, physics=dataclasses.replace(sc.Scenario().physics,
                                                                                       latency_s=0.25))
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
        ("version = 1\n[physics]\ndiffusion_um2_s = -0.1\n", ["[physics]", "diffusion_um2_s", "use a value >= 0"]),
        ("version = 1\n[physics]\nchirality = 0\n", ["chirality", "use one of -1, 1"]),
        ("version = 1\n[physics]\nsubstep_s = 1e-4\nfield_sample_s = 1e-3\n", ["field_sample_s", "<= substep_s"]),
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
