"""The small denoiser the training tests share, as a config object and as a ``--config`` file's text."""
from __future__ import annotations

import json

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
