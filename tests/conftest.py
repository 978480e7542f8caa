"""Shared fixtures: the real sample data in ../shared (or $HQOV3D_SHARED), a small synthetic world and the small
denoiser configuration the training tests share."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HQOV3D_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "data"
NUSCENES_DEMO_INFO = DATA / "nuscenes_demo" / "n015-2018-07-24-11-22-45+0800.pkl"
MINI_INFOS = DATA / "nuscenes_mini_infos"
KITTI_ROOT = DATA / "kitti"


def need(path: Path) -> Path:
    """``path`` of the shared real data, or skip the test saying where it was looked for."""
    if not path.exists():
        pytest.skip(f"real sample data not found at {path} (set HQOV3D_SHARED to the shared/ folder)")
    return path


@pytest.fixture(scope="session")
def nuscenes_demo_info() -> Path:
    return need(NUSCENES_DEMO_INFO)


@pytest.fixture(scope="session")
def mini_infos() -> Path:
    return need(MINI_INFOS)


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    return need(KITTI_ROOT / "training")


@pytest.fixture(scope="session")
def synth_world(tmp_path_factory) -> Path:
    """Three scenes of two keyframes with two sweeps each (two train scenes, one val scene)."""
    from hqov3d.pipeline.synth import SynthConfig, generate_world

    out = tmp_path_factory.mktemp("synth_world")
    generate_world(out, SynthConfig(scenes=3, samples_per_scene=2, sweeps_per_sample=2, seed=7), progress=False)
    return out


# The small denoiser the training tests share: a 40 m BEV at 0.5 m, a narrow model, two frames a step and two noisy
# copies per box, so that an epoch on the synthetic world takes well under a second.
SMALL_DENOISER = {
    "bev": {"extent": 40.0, "cell": 0.5},
    "model": {"channels": 16, "d_model": 32},
    "train": {"epochs": 2, "lr": 1e-3, "batch_frames": 2, "noisy_copies": 2},
}


def _small_denoiser_sections(overrides: dict) -> dict[str, dict]:
    """``SMALL_DENOISER`` with ``overrides`` (flat field names, each routed to the one config section that has it;
    the section ``""`` holds :class:`DenoiserConfig`'s own fields)."""
    import dataclasses

    from hqov3d.denoiser.config import BevConfig, DenoiserConfig, DiffusionConfig, ModelConfig, TrainConfig

    owners = {"": DenoiserConfig, "bev": BevConfig, "model": ModelConfig, "diffusion": DiffusionConfig,
              "train": TrainConfig}
    sections = {name: dict(SMALL_DENOISER.get(name, {})) for name in owners}
    for key, value in overrides.items():
        where = [name for name, cls in owners.items() if key in {f.name for f in dataclasses.fields(cls)}
                 and not (name == "" and key in owners)]
        if len(where) != 1:
            raise TypeError(f"small denoiser override {key!r} names "
                            + (f"a field of several sections: {where}" if where else "no config field"))
        sections[where[0]][key] = value
    return sections


def small_denoiser_config(**overrides):
    """The small :class:`~hqov3d.denoiser.config.DenoiserConfig` (``SMALL_DENOISER``) with ``overrides`` given by
    field name, e.g. ``small_denoiser_config(epochs=1, mode="direct", proposal_pairs=3)``."""
    from hqov3d.denoiser.config import BevConfig, DenoiserConfig, DiffusionConfig, ModelConfig, TrainConfig

    s = _small_denoiser_sections(overrides)
    return DenoiserConfig(**s[""], bev=BevConfig(**s["bev"]), model=ModelConfig(**s["model"]),
                          diffusion=DiffusionConfig(**s["diffusion"]), train=TrainConfig(**s["train"]))


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML for {value!r}")


def small_denoiser_toml(**overrides) -> str:
    """The same small denoiser as a ``--config`` file's text (``[denoiser.*]`` tables) for the command line."""
    lines = []
    for name, fields in _small_denoiser_sections(overrides).items():
        if fields:
            lines.append(f"[denoiser{'.' + name if name else ''}]")
            lines += [f"{key} = {_toml_value(value)}" for key, value in fields.items()]
    return "\n".join(lines) + "\n"
