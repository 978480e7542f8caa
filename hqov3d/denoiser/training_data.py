"""What a denoiser checkpoint was trained on, so that a resumed run trains on the same data and no dataset counts twice.

* :func:`unique_specs`: the datasets given, each once. The same dataset named twice (another spelling of its path,
  a symlink, a hard link) is dropped with a warning naming it.
* :func:`data_fingerprint`: the data's identity (each dataset by resolved path, split and loader options): part of the
  run folder's fingerprint.
* :func:`data_state`: what changes when the data changes: per dataset its frame count and a digest of its frame list
  and every frame's annotations (boxes, names, point counts; read without the point clouds).
* :func:`check_resumable`: a checkpoint resumes only under the same configuration, data identity and data state.
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
from pathlib import Path

import numpy as np

from hqov3d.config import fingerprint
from hqov3d.data import DatasetSpec
from hqov3d.denoiser.checkpoint import architecture_differences, config_of
from hqov3d.denoiser.config import DenoiserConfig
from hqov3d.errors import DataError

log = logging.getLogger(__name__)


def resolved_spec(spec: DatasetSpec) -> DatasetSpec:
    """The spec with absolute, symlink-free paths."""
    return dataclasses.replace(spec, path=str(Path(spec.path).resolve()),
                               data_root=spec.data_root and str(Path(spec.data_root).resolve()))


def _identity(spec: DatasetSpec) -> tuple:
    """What makes two specs one dataset: the same file or folder (device and inode, so symlinks and hard links
    count; the resolved path where it does not exist) read with the same options."""
    path = Path(spec.path).resolve()
    try:
        st = os.stat(path)
        where: tuple = (st.st_dev, st.st_ino)
    except OSError:
        where = (str(path),)
    return where, fingerprint(dataclasses.replace(resolved_spec(spec), path=""))


def unique_specs(specs: list[DatasetSpec]) -> tuple[list[DatasetSpec], list[int]]:
    """The specs with every repeat of a dataset left out (a warning names each), and the kept ones' indices."""
    seen: dict[tuple, DatasetSpec] = {}
    kept: list[int] = []
    for k, spec in enumerate(specs):
        key = _identity(spec)
        if key in seen:
            first = seen[key]
            how = "the same path" if first.path == spec.path else f"the same dataset as {first.path}"
            log.warning("%s is given more than once (%s): it is trained on once", spec.path, how)
            continue
        seen[key] = spec
        kept.append(k)
    return [specs[k] for k in kept], kept


def data_fingerprint(specs: list[DatasetSpec]) -> str:
    """What a checkpoint was trained on (datasets by absolute path, split and loader options): resuming needs the
    same."""
    return fingerprint([dataclasses.asdict(resolved_spec(s)) for s in specs])


def data_state(specs: list[DatasetSpec], datasets: list | None = None) -> list[dict]:
    """Per dataset: ``path`` (resolved), ``split``, ``frames`` (count) and ``digest`` (SHA-256 of the frame ids and
    each frame's annotations; a frame whose annotations cannot be read counts by its error). ``datasets``: the
    specs already opened (else they are opened here)."""
    datasets = datasets if datasets is not None else [spec.open() for spec in specs]
    state = []
    for spec, dataset in zip(specs, datasets):
        digest = hashlib.sha256()
        ids = dataset.frame_ids()
        for frame_id in ids:
            digest.update(f"\0{frame_id}\0".encode())
            try:
                ann = dataset.annotations(frame_id)
            except DataError as exc:
                digest.update(f"error: {exc}".encode())
                continue
            digest.update("\0".join(ann.names).encode())
            digest.update(np.ascontiguousarray(ann.boxes, dtype=np.float64).tobytes())
            if ann.num_points is not None:
                digest.update(np.ascontiguousarray(ann.num_points, dtype=np.int64).tobytes())
        state.append({"path": str(Path(spec.path).resolve()), "split": spec.split, "frames": len(ids),
                      "digest": digest.hexdigest()})
    return state


def resume_key(cfg: DenoiserConfig) -> str:
    """What a resumed run must share with the checkpoint: everything but the epoch count (a run may go on for more
    epochs; there is no learning-rate schedule to stretch), the device and the loader's worker count."""
    return fingerprint(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, epochs=1, device="cpu",
                                                                          num_workers=0)))


def check_resumable(meta: dict, cfg: DenoiserConfig, data_fp: str, state: list[dict], out: Path) -> None:
    """Refuse to resume the checkpoint ``meta`` (its ``checkpoint.json``) under another configuration, other data
    or the same data changed since.

    Raises:
        DataError: one line saying which, naming ``out``.
    """
    if resume_key(config_of(meta)) != resume_key(cfg):
        diff = architecture_differences(cfg, config_of(meta)) or ["training settings differ"]
        raise DataError("holds a checkpoint of another configuration (" + "; ".join(diff) +
                        "); use another --out or --restart", out)
    trained_on = meta.get("trained_on", {})
    if trained_on.get("data_fingerprint", data_fp) != data_fp:
        was = ", ".join(f"{d.get('path')} (split {d.get('split')})" for d in trained_on.get("datasets", []))
        raise DataError(f"holds a checkpoint trained on other data ({was or 'unknown'}); resuming would mix "
                        "them: use another --out or --restart", out)
    old = trained_on.get("data_state")
    if old is None:  # a checkpoint of an earlier version: it did not record the data's state
        log.info("%s: the checkpoint does not record its data's state; resuming on the data as it is", out)
        return
    changed = [f"{new['path']} ({_change(was, new)})" for was, new in zip(old, state) if was != new]
    if changed:
        raise DataError("holds a checkpoint whose training data changed since it was written: " + "; ".join(changed)
                        + "; resuming would mix the two: use another --out or --restart", out)


def _change(was: dict, now: dict) -> str:
    if was.get("frames") != now["frames"]:
        return f"{now['frames']} frames now, {was.get('frames')} then"
    return "other frames or annotations, as many as then"
