"""Checkpoints: weights and optimizer state as safetensors, configuration and training state as JSON (no pickles).

Folder layout::

    model.safetensors       the network's state dict
    optimizer.safetensors   AdamW moments per parameter and the torch RNG state
    checkpoint.json         config, its fingerprint, epoch, loss history, classes trained on, the weights' SHA-256

A checkpoint is replaced in three moves, so that a process killed at any moment leaves a consistent one: the new
tensors go to ``*.safetensors.next``; ``checkpoint.json`` is replaced atomically (the commit point; it records the
new files' hashes); the ``.next`` files are renamed over the old ones. :func:`recover` (run before every read)
finishes the renames of a committed checkpoint and deletes the ``.next`` files of an uncommitted one. A write that
fails (a full disk) deletes what it wrote before the commit and stops with one line; the previous checkpoint stays.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import torch
from safetensors.torch import load_file
from safetensors.torch import save as serialize

from hqov3d.config import build, fingerprint
from hqov3d.data.io import read_json
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.errors import DataError
from hqov3d.files import remove_temporaries, write_atomic

#: Config sections that define the network or its inputs: a checkpoint only loads under the same values.
ARCHITECTURE = ("bev", "model")


TENSOR_FILES = ("model.safetensors", "optimizer.safetensors")
#: Every file a checkpoint write leaves or may leave in its folder.
CHECKPOINT_FILES = (*TENSOR_FILES, *(name + ".next" for name in TENSOR_FILES), "checkpoint.json")


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _save_next(tensors: dict[str, torch.Tensor], path: Path) -> str:
    """Write ``path.next`` (fsynced) and return its SHA-256. Serialised in memory and written here, so that a full
    disk is an ``OSError`` like any other write's (safetensors' own writer reports it as its own error type)."""
    import os

    nxt = path.with_name(path.name + ".next")
    payload = serialize({k: v.detach().cpu().contiguous() for k, v in tensors.items()})
    try:
        with open(nxt, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        nxt.unlink(missing_ok=True)
        raise
    return hashlib.sha256(payload).hexdigest()


def recover(folder: Path, writer: bool = False) -> None:
    """Finish a checkpoint write that a killed process left half done (see the module docstring).

    Any reader rolls a committed write forward; only the writer (``writer=True``, from :func:`save_checkpoint`)
    deletes the ``.next`` files of an uncommitted one, since a reader cannot tell them from a write in progress.
    Races with other readers (DDP ranks resuming together) are harmless: a file someone else moved is skipped.
    """
    folder = Path(folder)
    pending = [folder / (name + ".next") for name in TENSOR_FILES if (folder / (name + ".next")).is_file()]
    if writer:
        remove_temporaries(folder, recursive=False)  # an atomic write of checkpoint.json cut short
    if not pending:
        return
    try:
        hashes = json.loads((folder / "checkpoint.json").read_text()).get("sha256", {})
    except (OSError, ValueError, RecursionError, AttributeError):  # unreadable: nothing counts as committed
        hashes = {}
    for nxt in pending:
        target = nxt.with_name(nxt.name[: -len(".next")])
        try:
            if hashes.get(target.name) == sha256_of(nxt):
                nxt.replace(target)  # committed: roll forward
            elif writer:
                nxt.unlink()  # never committed: the old files stay valid
        except FileNotFoundError:
            continue  # another process finished it
        except PermissionError as exc:
            raise DataError(f"cannot finish an interrupted checkpoint write ({exc}); open the folder for writing "
                            "once", folder) from exc


def save_checkpoint(folder: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None, cfg: DenoiserConfig,
                    state: dict) -> None:
    """Write the checkpoint's files crash-safely (see the module docstring).

    Raises:
        DataError: a write failed (a full disk, lost permissions): nothing of this write is left before its commit
            and the previous checkpoint stays.
    """
    folder.mkdir(parents=True, exist_ok=True)
    recover(folder, writer=True)
    committed = False
    try:
        hashes = {"model.safetensors": _save_next(model.state_dict(), folder / "model.safetensors")}
        if optimizer is not None:
            opt = optimizer.state_dict()
            tensors = {f"state.{idx}.{name}": (v if torch.is_tensor(v) else torch.tensor(v))
                       for idx, st in opt["state"].items() for name, v in st.items()}
            tensors["rng.torch"] = torch.get_rng_state()
            hashes["optimizer.safetensors"] = _save_next(tensors, folder / "optimizer.safetensors")
            state = {**state, "param_groups": opt["param_groups"]}
        write_atomic(folder / "checkpoint.json", json.dumps(
            {"config": dataclasses.asdict(cfg), "fingerprint": fingerprint(cfg), **state, "sha256": hashes},
            indent=1, default=list))
        committed = True
        recover(folder, writer=True)
    except OSError as exc:
        if not committed:  # the old checkpoint.json still names the old tensors: the new ones are garbage
            for name in TENSOR_FILES:
                (folder / (name + ".next")).unlink(missing_ok=True)
        raise DataError(f"cannot write the checkpoint of epoch {state.get('epoch')} ({exc.strerror or exc}); the "
                        "run stops, the previous checkpoint stays, and the same command resumes from it once the "
                        "problem is fixed", folder) from exc


def read_checkpoint_json(folder: Path) -> dict:
    recover(Path(folder))
    path = Path(folder) / "checkpoint.json"
    if not path.is_file():
        raise DataError("not a denoiser checkpoint (no checkpoint.json)", folder)
    meta = read_json(path, "checkpoint.json")
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise DataError("corrupt checkpoint.json: not a denoiser checkpoint's (no config table)", path)
    return meta


def config_of(meta: dict) -> DenoiserConfig:
    return build(DenoiserConfig, meta["config"])


def architecture_differences(a: DenoiserConfig, b: DenoiserConfig) -> list[str]:
    """``section.key: a != b`` for every architecture setting that differs."""
    out = []
    for section in ARCHITECTURE:
        da, db = dataclasses.asdict(getattr(a, section)), dataclasses.asdict(getattr(b, section))
        out += [f"{section}.{k}: {da[k]!r} != {db[k]!r}" for k in da if da[k] != db[k]]
    return out


def load_model(folder: Path, device: str = "cpu", expect: DenoiserConfig | None = None):
    """Load a trained denoiser.

    Args:
        folder: checkpoint folder.
        device: torch device.
        expect: a config the caller means to use; its architecture must match the checkpoint's.

    Returns:
        (model in eval mode, the checkpoint's config, its JSON metadata)

    Raises:
        DataError: missing files, a config other than the checkpoint's architecture, or weights that do not fit it.
    """
    from hqov3d.denoiser.model import AcaDenoiser

    folder = Path(folder)
    meta = read_checkpoint_json(folder)
    cfg = config_of(meta)
    if expect is not None:
        diff = architecture_differences(expect, cfg)
        if diff:
            raise DataError("the checkpoint was trained with another architecture: " + "; ".join(diff), folder)
    weights = folder / "model.safetensors"
    if not weights.is_file():
        raise DataError("checkpoint has no model.safetensors", folder)
    model = AcaDenoiser(cfg)
    state = load_file(str(weights))
    missing = sorted(set(model.state_dict()) - set(state))
    unexpected = sorted(set(state) - set(model.state_dict()))
    wrong = sorted(k for k, v in model.state_dict().items() if k in state and state[k].shape != v.shape)
    if missing or unexpected or wrong:
        raise DataError(f"weights do not fit the checkpoint's config: missing {missing[:5]}, unexpected "
                        f"{unexpected[:5]}, shape mismatch {wrong[:5]}", weights)
    model.load_state_dict(state)
    return model.to(device).eval(), cfg, meta


def load_optimizer_state(folder: Path, optimizer: torch.optim.Optimizer, meta: dict) -> None:
    """Restore AdamW moments and the torch RNG state saved by :func:`save_checkpoint`."""
    tensors = load_file(str(Path(folder) / "optimizer.safetensors"))
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        if key == "rng.torch":
            torch.set_rng_state(value)
            continue
        _, idx, name = key.split(".", 2)
        state.setdefault(int(idx), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
