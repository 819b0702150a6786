"""Typed settings from TOML tables, with errors that name the file, the field and the fix.

A settings section is a dataclass whose fields have defaults (the documented
defaults of the rig or scenario file). `from_table` builds one from a TOML
table, refusing unknown keys and wrong types, so a typo in a rig file is an
error, not a silently ignored setting.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path


class SettingsError(ValueError):
    """A settings file that cannot be used; the message says where and how to fix it."""


def read_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SettingsError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise SettingsError(f"{path}: not a text file") from None


def from_table(cls: type, table: dict, where: str):
    """Build dataclass `cls` from `table`; nested dataclass fields take sub-tables.

    `where` names the place for error messages: "file.toml:" at the top.
    """
    if not isinstance(table, dict):
        raise SettingsError(f"{where}: expected a table, got {type(table).__name__}")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(known))
    problems = [f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(known)}"] if unknown else []
    sep = " " if where.endswith(":") else "."
    kwargs = {}
    for name, value in table.items():
        if name in known:
            try:
                kwargs[name] = _coerce(hints[name], value, f"{where}{sep}{name}")
            except SettingsError as exc:  # every problem of the file at once, one line each
                problems.append(str(exc))
    if problems:
        raise SettingsError("\n".join(problems))
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"{where}: {exc}") from None
    check = getattr(obj, "check", None)
    if check is not None:
        try:
            check()
        except ValueError as exc:
            raise SettingsError(f"{where}: {exc}") from None
    return obj


def _coerce(hint, value, where: str):
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return from_table(hint, value, where)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SettingsError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is bool or hint is int or hint is str:
        if type(value) is not hint:
            raise SettingsError(f"{where}: expected {hint.__name__}, got {value!r}")
        return value
    if origin is list:
        (item,) = typing.get_args(hint)
        if not isinstance(value, list):
            raise SettingsError(f"{where}: expected a list, got {value!r}")
        return [_coerce(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is typing.Literal:
        choices = typing.get_args(hint)
        if value not in choices:
            raise SettingsError(f"{where}: {value!r} is not one of {', '.join(map(repr, choices))}")
        return value
    return value


def to_table(obj) -> dict:
    """The dataclass as a TOML-ready dict (for writing the settings a run used)."""
    return dataclasses.asdict(obj)
