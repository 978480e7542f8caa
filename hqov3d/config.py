"""Typed configs: dataclasses with the paper's defaults, overridable from a TOML file and ``--set`` options.

A config file holds one table per command (``[synth]``, ``[synth.lidar]``...). ``--set key=value`` takes TOML
values (``--set density=1.5``, ``--set lidar.dropout=0.1``, ``--set 'lidar.elevations_deg=[-10.0, 0.0]'``).
Unknown keys are errors that list the known ones.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from pathlib import Path
from typing import Any, TypeVar

import tomllib

from hqov3d.errors import ConfigError

T = TypeVar("T")


def _field_types(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _coerce(value: Any, kind: Any, key: str) -> Any:
    origin = typing.get_origin(kind)
    if dataclasses.is_dataclass(kind):
        if not isinstance(value, dict):
            raise ValueError(f"{key} must be a table, got {value!r}")
        return build(kind, value, prefix=f"{key}.")
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if origin is tuple and isinstance(value, list):
        args = typing.get_args(kind)
        inner = args[0] if args else Any
        return tuple(float(v) if inner is float else v for v in value)
    if kind in (int, float, str, bool) and not isinstance(value, kind):
        raise ValueError(f"{key} must be {kind.__name__}, got {value!r}")
    return value


def build(cls: type[T], values: dict[str, Any], prefix: str = "") -> T:
    """Instantiate dataclass ``cls`` from a (nested) dict, starting from its defaults."""
    types = _field_types(cls)
    unknown = set(values) - set(types)
    if unknown:
        raise ValueError(f"unknown config keys {sorted(prefix + k for k in unknown)}; "
                         f"known: {sorted(prefix + k for k in types)}")
    kwargs = {k: _coerce(v, types[k], prefix + k) for k, v in values.items()}
    return cls(**kwargs)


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
        node[parts[-1]] = value
    return out


def merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_values(section: str, path: str | Path | None = None, overrides: list[str] | None = None) -> dict[str, Any]:
    """The ``section`` table of a TOML config file (none: empty) with ``--set`` overrides merged in."""
    values: dict[str, Any] = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"config file {path}: {exc}") from exc
        values = data.get(section, {})
        if not isinstance(values, dict):
            raise ConfigError(f"config file {path}: [{section}] must be a table")
    try:
        return merge(values, parse_overrides(overrides or []))
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc


def load_config(cls: type[T], section: str, path: str | Path | None = None, overrides: list[str] | None = None,
                **explicit: Any) -> T:
    """Config ``cls`` from defaults <- file section <- ``--set`` overrides <- explicit (non-None) options."""
    values = load_values(section, path, overrides)
    try:
        values = merge(values, {k: v for k, v in explicit.items() if v is not None})
        return build(cls, values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(str(exc)) from exc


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
