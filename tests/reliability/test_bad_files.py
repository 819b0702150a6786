"""Every kind of file a user keeps, malformed, through the command that reads it: exit code 2 and
one line that names the file, the field and the fix. (Each reader's own error tests are in
tests/host/test_rig.py, tests/sim/test_scenario.py, tests/learning/test_dataset.py and
test_model.py, tests/host/test_recorder.py; this checks what the user sees.)"""

import numpy as np
import pytest

from cellbot.cli import main


def _dataset_without_fields(path):
    np.savez(path, format=np.array("cellbot-dataset"), version=np.array(1), t_s=np.zeros(3))


CASES = [
    (
        "rig.toml",
        'name = "x"\n[safety]\nvision_lost_frames = "five"\n',
        ["up", "--rig", "{f}"],
        ["safety.vision_lost_frames", "expected int"],
    ),
    (
        "rig.toml",
        'name = "x"\n[safety]\nnode_silent_ms = 5\n',
        ["up", "--rig", "{f}"],
        ["node_silent_ms = 5 is below 100", "use a value >= 100"],
    ),
    ("rig.toml", 'name = "x"\n[bus]\nrouter = 7447\n', ["up", "--rig", "{f}"], ["bus.router"]),
    (
        "scenario.toml",
        "nonsense = 1\n",
        ["sim", "--scenario", "{f}"],
        ["unknown key(s) nonsense", "default.toml"],
    ),
    (
        "dataset.npz",
        _dataset_without_fields,
        ["learn", "fit", "{f}", "--out", "{d}/m.json"],
        ["not a cellbot dataset", "re-import or re-record"],
    ),
    (
        "model.json",
        '{"format": "cellbot-model", "version": 99}',
        ["learn", "eval", "{f}", "{f}"],
        ["model", "refit it with `cellbot learn fit`"],
    ),
    ("run.mcap", "not a log\n", ["replay", "--list", "{f}"], ["not an MCAP log", "written by the recorder"]),
]


@pytest.mark.parametrize(
    "name, content, argv, words", CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)]
)
def test_a_bad_file_is_one_line_naming_the_file_the_field_and_the_fix(
    tmp_path, capsys, name, content, argv, words
):
    path = tmp_path / name
    content(path) if callable(content) else path.write_text(content)
    code = main([a.format(f=path, d=tmp_path) for a in argv])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert str(path) in err or name in err, err
    for word in words:
        assert word in err, err
