"""The protocol installs and works alone (protocol/pyproject.toml, distribution cellbot-protocol).

Another lab's host or test rig needs only the codec: the test builds the distribution from a copy of
protocol/, installs it with `pip install --target` into a temporary folder together with the
dependencies it declares (linked from this environment, nothing else), and in a subprocess that sees
only that folder and the standard library decodes every golden vector, regenerates the vector file and
runs `python -m cellbot.protocol decode`.
"""

from __future__ import annotations

import email.parser
import importlib.metadata
import json
import shutil
import subprocess
import sys
from pathlib import Path

from packaging.requirements import Requirement

PROTOCOL = Path(__file__).resolve().parents[2] / "protocol"
HOST_ONLY = ["zenoh", "cv2", "piqp", "scipy", "sklearn", "serial", "cellbot.nodes", "cellbot.sim"]

# Runs with `python -I -S`: no site-packages, only sys.argv[1] (the install folder) and the stdlib.
CHECK = """
import importlib.util, json, sys
sys.path.insert(0, sys.argv[1])
from importlib.resources import files
import cellbot.protocol as p
from cellbot.protocol import make_vectors
host_only = [name for name in json.loads(sys.argv[2]) if importlib.util.find_spec(name) is not None]
vectors = json.loads(files("cellbot.protocol").joinpath("vectors/vectors.json").read_text())
decoded = []
for vector in vectors["vectors"]:
    (out,) = p.StreamDecoder().feed(bytes.fromhex(vector["frame_hex"]))
    if isinstance(out, p.Packet):
        fields = {f.name: getattr(out.message, f.name) for f in out.message.DEF.fields}
        got = {"ok": True, "message": out.message.DEF.name, "seq": out.seq,
               "fields": {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()}}
    else:
        got = {"ok": False, "error": type(out).__name__, "nack": None if out.error is None else int(out.error)}
    decoded.append(got == vector["expect"])
import contextlib, io
from cellbot.protocol.__main__ import main
printed = io.StringIO()
with contextlib.redirect_stdout(printed):
    main(["decode", *"00 04 01 10 07 01 01 03 20 40 01 03 40 3F 01 01 04 3F CD 5E 00".split()])
print(json.dumps({"protocol_from": p.__file__, "host_only": host_only, "decoded": decoded,
                  "vectors_fresh": make_vectors.main(["--check"]) == 0, "decode_command": printed.getvalue()}))
"""


def _link_dependencies(site: Path) -> list[str]:
    """Link the installed copies of the distribution's declared dependencies into site; their names."""
    (metadata,) = site.glob("cellbot_protocol-*.dist-info/METADATA")
    requirements = email.parser.Parser().parsestr(metadata.read_text()).get_all("Requires-Dist") or []
    names = []
    for line in requirements:
        dist = importlib.metadata.distribution(Requirement(line).name)
        top_level = {f.parts[0] for f in dist.files or () if f.parts[0] != ".."}
        for name in top_level:
            (site / name).symlink_to(dist.locate_file(name))
        names.append(dist.metadata["Name"])
    return names


def test_the_protocol_alone_decodes_the_golden_vectors(tmp_path):
    source = tmp_path / "src"
    shutil.copytree(PROTOCOL, source, ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    build = [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist"), str(source)]
    subprocess.run(build, check=True, capture_output=True, timeout=300)
    (wheel,) = (tmp_path / "dist").glob("cellbot_protocol-*.whl")
    site = tmp_path / "site"
    install = [*pip, "install", "--no-deps", "--no-index", "--target", str(site), str(wheel)]
    subprocess.run(install, check=True, capture_output=True, timeout=300)
    assert sorted(_link_dependencies(site)) == ["cobs", "numpy"]

    result = subprocess.run(
        [sys.executable, "-I", "-S", "-c", CHECK, str(site), json.dumps(HOST_ONLY)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["protocol_from"].startswith(str(site)), report["protocol_from"]
    assert report["host_only"] == [], "the subprocess must not see the host's dependencies"
    assert len(report["decoded"]) > 20 and all(report["decoded"])
    assert report["vectors_fresh"]
    assert "SetRolling(frequency_hz=2.5" in report["decode_command"]
