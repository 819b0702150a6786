"""The package `cellbot` as Python sees it, assembled from the folders of pyproject's package-dir.

host/, protocol/ and sim/ are the packages cellbot, cellbot.protocol and cellbot.sim; tools that find
modules by folder (import-linter, mypy, editors) need them in that layout. `stage_package` copies the
sources into a temporary tree; `link_package` builds build/typecheck/cellbot from symlinks, so what an
editor opens there is the source file itself (`python -m tests.architecture.package_tree`, which
`make lint` runs before mypy).
"""

from __future__ import annotations

import shutil
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LINK_TREE = ROOT / "build" / "typecheck"


def folders() -> dict[str, Path]:
    """Package name -> its source folder, from pyproject.toml [tool.setuptools] package-dir."""
    package_dir = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    return {name: ROOT / folder for name, folder in package_dir.items()}


def _subpackages_inside(name: str, mapping: dict[str, Path]) -> set[str]:
    """The first folder level of subpackages that live elsewhere (cellbot.protocol -> "protocol")."""
    return {other.split(".")[len(name.split("."))] for other in mapping if other.startswith(name + ".")}


def stage_package(dest: Path) -> Path:
    """Copy the Python sources of cellbot into one package tree under dest (what `import cellbot` sees)."""
    mapping = folders()
    for name, folder in mapping.items():
        target = dest.joinpath(*name.split("."))
        skip = _subpackages_inside(name, mapping)
        for source in folder.rglob("*.py"):
            relative = source.relative_to(folder)
            if "__pycache__" in relative.parts or relative.parts[0] in skip:
                continue
            (target / relative).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target / relative)
    return dest


def link_package(dest: Path = LINK_TREE) -> Path:
    """Rebuild dest as symlinks: one per entry of each package's folder, subpackages linked whole."""
    shutil.rmtree(dest, ignore_errors=True)
    mapping = folders()
    for name in sorted(mapping, key=lambda n: n.count(".")):
        target = dest.joinpath(*name.split("."))
        if target.is_symlink():
            continue
        target.mkdir(parents=True, exist_ok=True)
        skip = _subpackages_inside(name, mapping)
        for entry in sorted(mapping[name].iterdir()):
            if entry.name == "__pycache__" or entry.name in skip:
                continue
            (target / entry.name).symlink_to(entry)
        for inner in skip:
            (target / inner).symlink_to(mapping[f"{name}.{inner}"])
    return dest


if __name__ == "__main__":
    print(link_package(Path(sys.argv[1]) if len(sys.argv) > 1 else LINK_TREE))
