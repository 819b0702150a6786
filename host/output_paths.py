"""Output paths checked before any work starts, so a run is never lost to its last step.

A collection or tracking run takes minutes of rig time; finding out at its end
that `--out` is a folder, sits in a read-only place or is the very dataset the
run was made from loses it. `check_output` refuses such a path up front: a
folder, a file that is also an input, an existing file without `--force`, or a
place where nothing can be written (tried, not guessed from permissions).
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import UserError


def check_output(path: str | Path, *, inputs=(), force: bool = False, option: str = "--out") -> Path:
    """`path` if a file can be written there; UserError naming `option` and the fix otherwise."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{option} {path}: is a folder; give a file name inside it, e.g. {path / 'out.npz'}")
    for source in inputs:
        if Path(source).exists() and path.exists() and path.samefile(source):
            raise UserError(
                f"{option} {path}: is also an input, which writing would destroy; write to another file"
            )
    if path.exists() and not force:
        raise UserError(f"{option} {path}: exists; pass --force to replace it, or choose another name")
    _check_writable(path.absolute().parent, f"{option} {path}")
    return path


def check_output_folder(path: str | Path, *, force: bool = False, option: str = "--out") -> Path:
    """A folder for several outputs: refused when it is a file, or holds files and `force` is off."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{option} {path}: is a file; give a folder")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise UserError(
            f"{option} {path}: holds an earlier run; pass --force to replace it, or choose another folder"
        )
    _check_writable(path.absolute(), f"{option} {path}")
    return path


def _check_writable(folder: Path, what: str) -> None:
    """Create and remove a probe file in the nearest existing folder (the rest is created on save)."""
    existing = folder
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise UserError(f"{what}: {existing} is a file, not a folder; choose another place")
    probe = existing / f".cellbot-write-probe-{os.getpid()}"
    try:
        probe.open("x").close()
        probe.unlink()
    except OSError as exc:
        raise UserError(
            f"{what}: cannot write in {existing} ({exc.strerror}); choose a writable place"
        ) from None
