"""The design's dependency rules, as import-linter contracts (.importlinter at the project root).

The installed package `cellbot` is assembled from three folders (host/, protocol/ and sim/, mapped by
pyproject's package-dir), which import-linter cannot follow; so the test copies the sources into one tree
in the layout Python sees (package_tree.py) and runs `lint-imports` there.
"""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys

from tests.architecture.package_tree import ROOT, stage_package

CONTRACTS = ROOT / ".importlinter"


def _contracts() -> configparser.ConfigParser:
    parser = configparser.ConfigParser(inline_comment_prefixes=("#",))
    parser.read(CONTRACTS)
    return parser


def _lines(value: str) -> list[str]:
    return [line.strip() for line in value.splitlines() if line.strip() and not line.strip().startswith("#")]


def test_every_dependency_contract_is_kept(tmp_path):
    staged = stage_package(tmp_path)
    shutil.copy2(CONTRACTS, staged / CONTRACTS.name)
    result = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())",
            "--no-cache",
        ],
        cwd=staged,
        env={"PYTHONPATH": str(staged), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_every_top_level_module_is_covered_by_the_protocol_contract():
    """A new module of cellbot must be named in the contracts, so nobody's code escapes them."""
    forbidden = set(_lines(_contracts()["importlinter:contract:protocol-standalone"]["forbidden_modules"]))
    top_level = {
        f"cellbot.{p.stem}"
        for p in (ROOT / "host").iterdir()
        if (p.suffix == ".py" and p.stem != "__init__") or (p.is_dir() and (p / "__init__.py").exists())
    }
    top_level |= {"cellbot.sim"}
    assert top_level - forbidden == set(), "name these modules in .importlinter's contracts"


def test_only_composition_roots_have_exceptions():
    """Every ignored import starts at a module listed as a composition root."""
    contracts = _contracts()
    roots = set(_lines(contracts["cellbot:composition-roots"]["modules"]))
    for section in contracts.sections():
        if section.startswith("importlinter:contract:") and "ignore_imports" in contracts[section]:
            for line in _lines(contracts[section]["ignore_imports"]):
                importer = line.split("->")[0].strip()
                assert importer in roots, f"{section}: {importer} is not a listed composition root"


def test_reading_a_rig_file_does_not_load_the_bus():
    """Lockstep commands read the rig file; they must not pay for (or depend on) zenoh."""
    code = "import sys, cellbot.rig; sys.exit('zenoh' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0
