"""Typed configs: dataclasses with the paper's defaults, overridable from a TOML file and ``--set`` options, and
validated in one place.

A config class derives from :class:`Settings` and declares each field's constraints where the field is declared,
with :func:`setting` (choices, ranges, a length); :func:`validate` checks every field against its type and its
constraints when the object is built, and the class's :meth:`Settings.check` adds what relates fields to each other::

    @dataclass
    class RunOptions(Settings):
        workers: int = setting(1, ge=1)
        backend: str = setting("local", choices=("local", "ray"))

A config file holds one table per command (``[synth]``, ``[synth.lidar]``...). ``--set key=value`` takes TOML
values (``--set density=1.5``, ``--set lidar.dropout=0.1``, ``--set 'lidar.elevations_deg=[-10.0, 0.0]'``).
Unknown keys, wrong types, NaN and values outside a field's range are errors that name the key.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
import types
import typing
from dataclasses import MISSING
from pathlib import Path, PurePath
from typing import Any, TypeVar

from hqov3d.errors import ConfigError

T = TypeVar("T")
_CHECK = "hqov3d.check"


@dataclasses.dataclass(frozen=True)
class Check:
    """What a field's value must satisfy (numbers: each element of a tuple, each value of a dict)."""

    choices: tuple | None = None
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    length: int | None = None

    def problem(self, value: Any) -> str | None:
        """Why ``value`` breaks this check, or None."""
        if self.choices is not None and value not in self.choices:
            return f"must be one of {', '.join(map(str, self.choices))}"
        if self.length is not None and isinstance(value, (tuple, list)) and len(value) != self.length:
            return f"must hold {self.length} values"
        numbers = list(value.values()) if isinstance(value, dict) else \
            list(value) if isinstance(value, (tuple, list)) else [value]
        for v in numbers:
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                continue
            for bound, ok, text in ((self.ge, lambda a, b: a >= b, ">="), (self.gt, lambda a, b: a > b, ">"),
                                    (self.le, lambda a, b: a <= b, "<="), (self.lt, lambda a, b: a < b, "<")):
                if bound is not None and not ok(v, bound):
                    return f"must be {text} {bound:g}"
        return None


def setting(default: Any = MISSING, *, factory: Any = MISSING, choices: tuple | None = None, ge: float | None = None,
            gt: float | None = None, le: float | None = None, lt: float | None = None,
            length: int | None = None) -> Any:
    """A config field with its constraints (see :class:`Check`); ``factory`` for mutable defaults."""
    meta = {_CHECK: Check(None if choices is None else tuple(choices), ge, gt, le, lt, length)}
    if factory is not MISSING:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


class Settings:
    """Base of every config dataclass: on construction each field is coerced to its declared type (an int where a
    float is declared, a list where a tuple is) and checked (:func:`validate`), then :meth:`check` runs."""

    def __post_init__(self) -> None:
        validate(self)
        self.check()

    def check(self) -> None:
        """Constraints between fields, and derived normalisation; raise :class:`ConfigError` naming the key."""


def _hints(cls) -> dict[str, Any]:
    cache = cls.__dict__.get("_hqov3d_hints")
    if cache is None:
        cache = typing.get_type_hints(cls)
        setattr(cls, "_hqov3d_hints", cache)
    return cache


def _typed(value: Any, kind: Any, key: str) -> Any:
    """``value`` as ``kind`` (int -> float, list -> tuple), or :class:`ConfigError` naming ``key``."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if kind is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                return _typed(value, option, key)
            except ConfigError as exc:
                errors.append(exc)
        raise errors[0]
    if dataclasses.is_dataclass(kind):
        if not isinstance(value, kind):
            raise ConfigError(f"{key} must be a table of {kind.__name__} settings, got {value!r}")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        if math.isnan(value):
            raise ConfigError(f"{key} must be a number, got NaN")
        return float(value)
    if kind is str:
        if isinstance(value, PurePath):  # a path given where the config keeps a path's text
            return str(value)
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        inner = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else list(args)
        if len(inner) != len(value):
            raise ConfigError(f"{key} must hold {len(inner)} values, got {value!r}")
        return tuple(_typed(v, k, f"{key}[{i}]") for i, (v, k) in enumerate(zip(value, inner)))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table, got {value!r}")
        key_kind, value_kind = args or (Any, Any)
        return {_typed(k, key_kind, f"{key} key"): _typed(v, value_kind, f"{key}.{k}") for k, v in value.items()}
    if origin is list:
        if not isinstance(value, (tuple, list)):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        return [_typed(v, args[0] if args else Any, f"{key}[{i}]") for i, v in enumerate(value)]
    return value


def validate(obj: Any) -> None:
    """Coerce and check every field of config dataclass ``obj`` in place (frozen ones too).

    Raises:
        ConfigError: the first field of the wrong type or outside its constraints, naming it.
    """
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        value = _typed(getattr(obj, f.name), hints[f.name], f.name)
        check: Check | None = f.metadata.get(_CHECK)
        problem = None if check is None or value is None else check.problem(value)
        if problem:
            raise ConfigError(f"{f.name} {problem}, got {value!r}")
        object.__setattr__(obj, f.name, value)


def _coerce(value: Any, kind: Any, key: str, strict: bool) -> Any:
    """A value of a config file or ``--set`` for a field of type ``kind``: tables become their dataclass."""
    if dataclasses.is_dataclass(kind) and isinstance(value, dict):
        return build(kind, value, prefix=f"{key}.", strict=strict)
    return value


def build(cls: type[T], values: dict[str, Any], prefix: str = "", strict: bool = True) -> T:
    """Instantiate config ``cls`` from a (nested) dict, starting from its defaults.

    Args:
        prefix: the table's key path, named in errors (``selector.fit.``).
        strict: refuse unknown keys (False: leave them out; for configurations an earlier version recorded).

    Raises:
        ConfigError: an unknown key (listing the known ones), or a value of the wrong type or out of range (naming
            its full key).
    """
    types = _hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - names
    if unknown and strict:
        raise ConfigError(f"unknown config keys {sorted(prefix + k for k in unknown)}; "
                          f"known: {sorted(prefix + k for k in names)}")
    kwargs = {k: _coerce(v, types[k], prefix + k, strict) for k, v in values.items() if k in names}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        text = str(exc)
        raise ConfigError(text if not prefix or text.startswith(prefix) else prefix + text) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{prefix}{exc}" if prefix else str(exc)) from None


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["a.b=1", "c=[1, 2]"]`` -> nested dict with TOML-typed values (bare words become strings)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects key=value, got {item!r}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        node = out
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"--set {key}: {part} is a value, not a table")
        node[parts[-1]] = value
    return out


def merge(base: dict, extra: dict, prefix: str = "") -> dict:
    """``base`` with ``extra``'s values on top, tables merged key by key.

    Raises:
        ConfigError: a key that is a table on one side and a value on the other (``data = 5`` in a config file
            beside ``--split``), naming it: such a value would otherwise be dropped without a word.
    """
    out = dict(base)
    for k, v in extra.items():
        if k in out and isinstance(v, dict) != isinstance(out[k], dict):
            value = v if not isinstance(v, dict) else out[k]
            raise ConfigError(f"{prefix}{k} must be a table of settings, got {value!r}")
        out[k] = merge(out[k], v, f"{prefix}{k}.") if isinstance(v, dict) and k in out else v
    return out


def load_values(section: str, path: str | Path | None = None, overrides: list[str] | None = None) -> dict[str, Any]:
    """The ``section`` table of a TOML config file (none: empty) with ``--set`` overrides merged in.

    Raises:
        ConfigError: an unreadable file (not UTF-8, not TOML), a section that is not a table, a bad ``--set``.
    """
    values: dict[str, Any] = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_bytes().decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise ConfigError(f"config file {path}: not UTF-8 text (byte {exc.start})") from None
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"config file {path}: {exc}") from None
        values = data.get(section, {})
        if not isinstance(values, dict):
            raise ConfigError(f"config file {path}: [{section}] must be a table")
    try:
        return merge(values, parse_overrides(overrides or []))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def fingerprint(value: Any) -> str:
    """A stable hex digest of a config (a dataclass, or a dict / list of them and plain values): equal for equal
    values, whatever the key order; what a run stores to know whether a later run may resume it."""
    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return dataclasses.asdict(v)
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return hashlib.md5(json.dumps(plain(value), sort_keys=True, default=str).encode()).hexdigest()
