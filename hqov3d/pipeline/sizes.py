"""Every class's size for a ``propose`` run: its prior as given (``sizes.mode = "fixed"``), or measured by the pass of
:mod:`hqov3d.pipeline.size_measurement` (``data``), kept in ``OUT/sizes.json`` with the run's fingerprint so that a
resumed run reads them back instead of measuring again (and proposes with the very same numbers)."""
from __future__ import annotations

import json
import logging
from pathlib import Path

from hqov3d.data.class_size import ClassSize
from hqov3d.files import write_atomic
from hqov3d.pipeline.size_measurement import measure_sizes

log = logging.getLogger(__name__)
SIZES = "sizes.json"


def read_sizes(out: Path, fingerprint: str) -> dict[str, ClassSize] | None:
    """The sizes a run of this fingerprint measured into ``out`` before (None: none, or another run's)."""
    try:
        data = json.loads((Path(out) / SIZES).read_text())
        if data.get("fingerprint") != fingerprint:
            return None
        return {c: ClassSize.from_json(v) for c, v in data["classes"].items()}
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return None


def write_sizes(out: Path, fingerprint: str, sizes: dict[str, ClassSize], info: dict) -> None:
    write_atomic(Path(out) / SIZES, json.dumps({"fingerprint": fingerprint, "classes": {
        c: s.to_json() for c, s in sizes.items()}, "measurement": info}, indent=1))


def class_starts(cfg, cmap) -> tuple[dict[str, tuple | None], dict[str, str | None]]:
    """Per class its prior (a start; None: none) and where it came from (``user``, ``table``), as the run's
    :class:`~hqov3d.pipeline.propose.ProposeConfig` gives them (``sizes.table`` False: built-in priors left out).

    Raises:
        UnknownClassError: a class without a prior in ``fixed`` mode (the message says how to give one).
    """
    from hqov3d.classes import find_prior

    starts, sources = {}, {}
    for c in cmap.classes:
        prior, source = find_prior(c, cfg.priors, cmap.members[c])
        if source == "table" and not cfg.sizes.table:
            prior, source = None, None
        if prior is None and cfg.sizes.mode == "fixed":
            cfg.prior(c, cmap.members[c])  # raises, saying how to give one
        starts[c], sources[c] = (None if prior is None else tuple(float(v) for v in prior)), source
    return starts, sources


def run_sizes(cfg, cmap, starts: dict, sources: dict, make_worker, frame_ids: list[str], out: Path, fingerprint: str,
              progress: bool = True) -> dict[str, ClassSize]:
    """Every class's size for a ``propose`` run: its prior as given (``sizes.mode = "fixed"``; a class without one
    is an error), or measured (``data``: this run's earlier measurement in ``out`` where it has one of this
    fingerprint, else :func:`measure_sizes` on the worker's dataset and seeker, written to ``out/sizes.json``).

    Args:
        cfg: the run's :class:`~hqov3d.pipeline.propose.ProposeConfig`; cmap: its classes resolved on the data;
        starts, sources: :func:`class_starts`;
        make_worker: gives a :class:`~hqov3d.pipeline.propose.ProposeWorker` of the run (its dataset, seeker,
            masks), called only where the sizes are measured.

    Raises:
        UnknownClassError: a class without a prior in ``fixed`` mode.
    """
    from hqov3d.errors import DataError
    from hqov3d.seeker import detections_for_frame

    if cfg.sizes.mode == "fixed":
        return {c: ClassSize(starts[c], sources[c], 0, starts[c]) for c in cmap.classes}
    known = read_sizes(out, fingerprint)
    if known is not None and set(known) == set(cmap.classes):
        return known
    worker = make_worker()

    def load(fid: str):
        try:
            return worker.dataset.load_frame(fid)
        except DataError as exc:
            log.info("measuring sizes without frame %s: %s", fid, exc)
            return None

    sizes, info = measure_sizes(load, lambda frame: detections_for_frame(worker.seeker, worker.masks, frame,
                                                                         worker.classes),
                                frame_ids, starts, sources, cfg, progress)
    for c, s in sizes.items():
        log.info("size of %s: %s m (%s%s)", c, ", ".join(f"{v:.2f}" for v in s.size), s.source,
                 f", {s.instances} instances" if s.instances else "")
    write_sizes(out, fingerprint, sizes, info)
    return sizes
