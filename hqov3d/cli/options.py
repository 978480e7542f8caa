"""One way to configure every command: defaults (the config dataclasses) <- ``--config`` file (the command's
table) <- ``--set key=value`` <- flags, which are sugar for ``--set`` of one key.

A command's table holds its own config's keys, and two sub-tables where the command has them: ``data`` (how the
dataset opens: the fields of :class:`hqov3d.data.DatasetSpec` but its path) and ``run`` (workers, backend...). So
``hqov3d propose DATA --split mini_val`` is ``--set data.split=mini_val``, and a file can hold ``[propose.data]``.
"""
from __future__ import annotations

import dataclasses
import functools
import inspect
import typing
from pathlib import Path
from typing import Annotated, Any, Optional, TypeVar

import typer

from hqov3d.config import build, load_values, merge
from hqov3d.data import DatasetSpec
from hqov3d.errors import ConfigError

T = TypeVar("T")

ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="TOML config file: the command's table "
                                                                    "(see hqov3d/cli/options.py).")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Override a config key: key=value (TOML); "
                                                                   "data.* and run.* for the sub-tables.")]
DATA_HELP = "nuScenes dataroot, info .pkl, KITTI (object or tracking) root or Argoverse 1 log(s)."
BackendOpt = Annotated[Optional[str], typer.Option("--backend", help="local (worker processes) or ray (Ray tasks; "
                                                                     "pip install 'hqov3d[ray]'). Default local.")]
RayAddressOpt = Annotated[Optional[str], typer.Option("--address", help="Ray cluster address (default: start a "
                                                                        "local Ray instance of --workers CPUs).")]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite", help="Replace another run's files in --out (only files "
                                                                "hqov3d wrote there; never its inputs).")]
WorkersOpt = Annotated[Optional[int], typer.Option("--workers", min=1, help="Worker processes (default 1).")]

#: The dataset flags every command that reads data takes: (flag, DatasetSpec field, type, help).
DATA_FLAGS = (
    ("--format", "format", str, "auto (default), nuscenes, mmdet3d, kitti, kitti-tracking or argoverse."),
    ("--version", "version", str, "nuScenes table version (default: the only one)."),
    ("--split", "split", str, "nuScenes split (predefined or splits.json), KITTI split folder, KITTI tracking "
                              "sequences or Argoverse logs (comma-separated)."),
    ("--sweeps", "sweeps", int, "LiDAR sweeps merged per frame (default 1)."),
    ("--data-root", "data_root", str, "Where an info file's paths point."),
    ("--box-convention", "box_convention", str, "Legacy info boxes: auto (default), mmdet3d-v0, lwh."),
    ("--nonfinite", "nonfinite", str, "NaN/inf points: error (default) or drop."),
)


def with_data_options(command):
    """Give a command the dataset flags of :data:`DATA_FLAGS` (declared once, here); the command receives them as
    ``data_flags``: a dict of the ones given, for the ``data`` sub-table."""
    sig = inspect.signature(command)
    hints = typing.get_type_hints(command, include_extras=True)  # resolved in the command's own module
    extra = [inspect.Parameter(field, inspect.Parameter.KEYWORD_ONLY, default=None,
                               annotation=Annotated[Optional[kind], typer.Option(flag, help=text)])
             for flag, field, kind, text in DATA_FLAGS]
    params = [p.replace(annotation=hints.get(p.name, p.annotation)) for p in sig.parameters.values()
              if p.name != "data_flags"]

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        flags = {field: kwargs.pop(field) for _, field, _, _ in DATA_FLAGS}
        return command(*args, data_flags={k: v for k, v in flags.items() if v is not None}, **kwargs)

    wrapper.__signature__ = sig.replace(parameters=params + extra)
    wrapper.__annotations__ = {p.name: p.annotation for p in params + extra}
    del wrapper.__wrapped__  # typer must read the new signature, not the command's own
    return wrapper


def command_values(section: str, config: Path | None, sets: list[str] | None, **flags: Any) -> dict[str, Any]:
    """The command's effective table: ``--config`` section <- ``--set`` <- ``flags`` (None: not given; nested
    dicts for sub-tables)."""
    def given(d: dict) -> dict:
        return {k: (given(v) if isinstance(v, dict) else v) for k, v in d.items()
                if v is not None and not (isinstance(v, dict) and not given(v))}

    return merge(load_values(section, config, sets), given(flags))


def part(cls: type[T], values: dict[str, Any], key: str | None = None, **fixed: Any) -> T:
    """Config ``cls`` from ``values[key]`` (the whole table without the sub-tables when ``key`` is None)."""
    table = values.get(key, {}) if key else {k: v for k, v in values.items() if k not in ("data", "run")}
    if not isinstance(table, dict):
        raise ConfigError(f"{key} must be a table of settings, got {table!r}")
    try:
        return build(cls, {**table, **fixed}, prefix=f"{key}." if key else "")
    except (ValueError, TypeError) as exc:
        raise ConfigError(str(exc)) from exc


def dataset_spec(path: Path | str, values: dict[str, Any]) -> DatasetSpec:
    """The one way a command's DATA argument and its ``data`` sub-table become a :class:`DatasetSpec`."""
    data = values.get("data", {})
    if not isinstance(data, dict):
        raise ConfigError(f"data must be a table of settings, got {data!r}")
    data = dict(data)
    if "path" in data:
        raise ConfigError("data.path is the command's DATA argument, not a config key")
    if data.get("data_root") is not None:
        data["data_root"] = str(data["data_root"])
    return part(DatasetSpec, {"data": data}, "data", path=str(path))


def effective(**parts: Any) -> dict[str, Any]:
    """What a command writes beside its outputs: each built part as a dict (its defaults filled in)."""
    return {k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v) for k, v in parts.items()}
