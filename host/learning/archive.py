"""The file container shared by datasets and models: .npz of arrays + a JSON header.

Plain numeric arrays and one JSON string, read with `allow_pickle=False`: any
numpy (or any zip + npy reader) opens it, and loading runs no code from the file.
The header's `format` and `version` are checked before anything else is read.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError


def write_archive(
    path: str | Path, fmt: str, version: int, header: dict[str, Any], arrays: dict[str, np.ndarray]
) -> None:
    """Write `arrays` and `header` (plus format and version) to `path` exactly as named."""
    text = json.dumps({"format": fmt, "version": version, **header})
    Path(path).parent.mkdir(parents=True, exist_ok=True)  # models/ on a lab's first day
    named: dict[str, Any] = {"header": np.array(text), **arrays}
    with open(path, "wb") as out:
        np.savez(out, **named)


def read_archive(
    path: str | Path, fmt: str, version: int, fix: str
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, arrays) of a file written by `write_archive`; `fix` tells the user what to do on a mismatch."""
    what = fmt.removeprefix("cellbot-")
    try:
        loaded = np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise DataError(
                f"{path}: is a bare numpy array, not a cellbot {what} file (a legacy recording? "
                "import it with `cellbot data import-legacy`)"
            )
        with loaded as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a folder, not a cellbot {what} file") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise DataError(f"{path}: not a cellbot {what} file ({_reason(path, exc)}); {fix}") from None
    try:
        header = json.loads(str(arrays.pop("header")))
        found = header.get("format")
    except (KeyError, ValueError, AttributeError):
        raise DataError(f"{path}: not a cellbot {what} file (no JSON header); {fix}") from None
    if found != fmt:
        raise DataError(f"{path}: is a {found!r} file, expected a {fmt!r} file")
    if header.get("version") != version:
        raise DataError(
            f"{path}: {what} format version {header.get('version')!r}, but this cellbot reads "
            f"version {version}; {fix}"
        )
    return header, arrays


def _reason(path: str | Path, exc: Exception) -> str:
    """Why numpy could not read the file, in words that never advise loading it unsafely."""
    if isinstance(exc, zipfile.BadZipFile):
        return f"damaged: {exc}, e.g. a truncated copy"
    try:
        with open(path, "rb") as f:
            magic = f.read(6)
    except OSError:
        return str(exc)
    if magic[:2] != b"PK" and magic != b"\x93NUMPY":
        return "not a numpy .npz file at all"
    if "pickle" in str(exc):  # numpy's text suggests allow_pickle=True: never repeat that advice
        return "it holds pickled objects, which cellbot never loads"
    return str(exc)
