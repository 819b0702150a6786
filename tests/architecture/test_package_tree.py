"""The link tree that mypy and editors resolve `cellbot` through maps each module to its source file."""

from __future__ import annotations

import os
from pathlib import Path

from tests.architecture.package_tree import ROOT, link_package, stage_package


def test_link_tree_points_every_package_at_its_folder(tmp_path):
    tree = link_package(tmp_path / "typecheck") / "cellbot"
    assert (tree / "rigcheck.py").resolve() == ROOT / "host" / "rigcheck.py"
    assert (tree / "protocol" / "messages.py").resolve() == ROOT / "protocol" / "messages.py"
    assert (tree / "sim" / "emulator.py").resolve() == ROOT / "sim" / "emulator.py"
    assert (tree / "link" / "session.py").resolve() == ROOT / "host" / "link" / "session.py"


def test_staged_copy_has_the_same_modules_as_the_link_tree(tmp_path):
    def modules(tree):
        return {
            (Path(folder) / name).relative_to(tree).as_posix()
            for folder, _, names in os.walk(tree, followlinks=True)
            for name in names
            if name.endswith(".py") and "__pycache__" not in folder
        }

    assert modules(stage_package(tmp_path / "copy")) == modules(link_package(tmp_path / "links"))
