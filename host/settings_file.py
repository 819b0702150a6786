"""Typed settings from TOML tables, with errors that name the file, the field and the fix.

A settings section is a dataclass whose fields have defaults (the documented
defaults of the rig or scenario file), declared with `setting(default, doc,
bounds)`: the one place a setting's default, documentation and range live.
`from_table` builds one from a TOML table, refusing unknown keys, wrong types,
non-finite numbers and values outside the bounds, so a typo in a rig file is an
error, not a silently ignored setting. `option` checks a command-line number
with the same rules. A core's own configuration takes a setting it shares with
the rig file from that one definition: `same_as` (a dataclass field with its
default, doc and bounds), `default_of` (a keyword default) and `check_as` (its
bounds), never a copy.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import numbers
import tomllib
import typing
from pathlib import Path

from .errors import SettingsError


def setting(default, doc: str, *, minimum=None, maximum=None, above=None, choices=None):
    """A documented dataclass field; its bounds are checked whenever the section is built from a table."""
    meta = {"doc": doc, "minimum": minimum, "maximum": maximum, "above": above, "choices": choices}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


BOUNDS = ("minimum", "maximum", "above", "choices")


def _field(section: type, name: str) -> dataclasses.Field:
    for f in dataclasses.fields(section):
        if f.name == name:
            return f
    raise KeyError(f"{section.__name__} defines no setting {name!r}")


def same_as(section: type, name: str):
    """The field `name` of settings dataclass `section` (default, doc and bounds) for another dataclass."""
    f = _field(section, name)
    if f.default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=f.default_factory, metadata=f.metadata)
    return dataclasses.field(default=f.default, metadata=f.metadata)


def default_of(section: type, name: str):
    """The default of setting `name` of `section`, for a keyword argument of a core's constructor."""
    f = _field(section, name)
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def check_as(section: type, **values) -> None:
    """ValueError unless each value is within the bounds `section` gives the setting of that name."""
    for name, value in values.items():
        f = _field(section, name)
        _check_type(f, value)
        check_value(name, value, **{k: f.metadata.get(k) for k in BOUNDS})


def _check_type(f: dataclasses.Field, value) -> None:
    """An integer setting (an int default) refuses anything but an integer, as the rig file does."""
    if isinstance(f.default, int) and not isinstance(f.default, bool):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ValueError(f"{f.name} = {value!r} is not an integer; give a whole number")


def check_value(name: str, value, *, minimum=None, maximum=None, above=None, choices=None) -> None:
    """ValueError naming `name` when the value (or a list's item) is not finite or out of bounds;
    None (a setting left unset) passes."""
    for v in value if isinstance(value, list) else [value]:
        if v is None:
            continue
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{name} = {value!r} is not finite; give a finite number")
        if choices is not None and v not in choices:
            raise ValueError(f"{name} = {value!r}; use one of {', '.join(map(str, choices))}")
        if minimum is not None and v < minimum:
            raise ValueError(f"{name} = {value!r} is below {minimum}; use a value >= {minimum}")
        if maximum is not None and v > maximum:
            raise ValueError(f"{name} = {value!r} is above {maximum}; use a value <= {maximum}")
        if above is not None and v <= above:
            raise ValueError(f"{name} = {value!r} is not above {above}; use a value > {above}")


def check_bounds(section) -> None:
    """Check every field of a settings dataclass: finite numbers, and the bounds `setting` gave it."""
    for f in dataclasses.fields(section):
        _check_type(f, getattr(section, f.name))
        check_value(f.name, getattr(section, f.name), **{k: f.metadata.get(k) for k in BOUNDS})


def validate(section) -> None:
    """The whole check of a settings section, however it was made (file, dashboard tuning, code):
    every field's bounds, then the section's own `check()` for rules across fields."""
    check_bounds(section)
    check = getattr(section, "check", None)
    if check is not None:
        check()


def option(kind: type = float, **bounds):
    """An argparse `type` for a number option: refuses non-finite values and values outside `bounds`
    (argparse names the option in its one-line error)."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'an integer' if kind is int else 'a number'}"
            ) from None
        try:
            check_value("value", value, **bounds)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("value = ")) from None
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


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
    try:
        validate(obj)
    except ValueError as exc:
        raise SettingsError(f"{where}: {exc}") from None
    return obj


def _coerce(hint, value, where: str):
    origin = typing.get_origin(hint)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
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
