"""``hqov3d review RUN --data DATA --out REVIEW_DIR``: a self-contained static review page of a run.

``REVIEW_DIR`` holds ``index.html`` (opens from disk, no server), ``index.js`` (the frame list: per frame its counts
and per proposal the filter fields, small even for 10,000 frames), ``assets/`` (the page's own script and style:
plain canvas 2D, no third-party code), ``frames/<key>.js`` and ``images/<key>/<camera>.jpg`` per frame
(:mod:`hqov3d.review.framedata`; loaded only when the frame is shown), ``summary.json`` and ``manifest.json``. The
page's decisions are saved by ``--serve``'s server as ``decisions.json`` or downloaded. They are never deleted:
a rebuild keeps a ``decisions.json`` that fits the run and moves one that does not (``--overwrite`` for another run,
or the run redone) to ``decisions.<time>.json`` (:mod:`hqov3d.review.store`). Building resumes: a frame whose data
file exists is not written again (frame files are written last and atomically). Nothing is written into the run or
the dataset.
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from hqov3d.config import Settings, fingerprint, setting
from hqov3d.data import DatasetSpec
from hqov3d.data.manifest import MANIFEST, RunFolder
from hqov3d.data.records import read_records
from hqov3d.data.run_summary import read_run_summary
from hqov3d.errors import DataError
from hqov3d.review.decisions import VERSION, run_identity
from hqov3d.review.framedata import frame_key, frame_payload, index_entry, install_page, write_frame_script, write_index
from hqov3d.review.store import set_aside_unfit

log = logging.getLogger(__name__)
#: What ``review`` writes in its folder (the only files ``--overwrite`` deletes there; decisions*.json stay).
REVIEW_FILES = ("index.html", "index.js", "assets/*", "frames/*.js", "images/*/*.jpg", "summary.json", MANIFEST)


@dataclass
class ReviewConfig(Settings):
    """What ``review`` writes (its ``[review]`` table).

    Attributes:
        bev_range: points within this many metres (x and y) go into the bird's-eye view.
        max_points: at most this many points per frame (an even subsample beyond it).
        image_width: camera images are downscaled to this width in pixels (JPEG).
        jpeg_quality: JPEG quality of the images (1-95).
        limit: only the first N frames of the run (None: all).
    """

    bev_range: float = setting(80.0, gt=0.0, le=327.0)  # the page stores points as int16 centimetres
    max_points: int = setting(60000, ge=1)
    image_width: int = setting(800, ge=16, le=8192)
    jpeg_quality: int = setting(80, ge=1, le=95)
    limit: int | None = setting(None, ge=1)


def build_review(run: str | Path, spec: DatasetSpec, out: str | Path, cfg: ReviewConfig | None = None,
                 overwrite: bool = False, progress: bool = True) -> ReviewSummary:
    """Write the review page of run folder ``run`` on dataset ``spec`` into ``out``; returns its summary."""
    cfg = cfg or ReviewConfig()
    run, out = Path(run), Path(out)
    folder = RunFolder(out, "review", {"RUN": run, "DATA": spec.path, "data root": spec.data_root}, REVIEW_FILES)
    summary = read_run_summary(run)
    records = read_records(run)
    if not records:
        raise DataError("the run holds no frame records (frames/*.json) to review", run)
    dataset = spec.open()
    known = set(dataset.frame_ids())
    order = [f for f in dataset.frame_ids() if f in records]
    unknown = sorted(set(records) - known)
    if unknown:
        raise DataError(f"{len(unknown)} frames of the run are not in {dataset.root} (e.g. {unknown[:3]}); pass the "
                        "dataset and split the run used", run)
    order = order[: cfg.limit] if cfg.limit else order
    classes = list(summary.classes) or sorted({p.name for r in records.values() for p in r.proposals})
    # the records themselves too: a run redone with the same config must not resume onto the old frame files
    fp = fingerprint([summary.fingerprint, str(run.resolve()), dataclasses.asdict(spec), dataclasses.asdict(cfg),
                      VERSION, [records[f].to_json() for f in sorted(records)]])
    resumed = folder.claim(fp, order, overwrite)
    run_fp, run_classes = run_identity(run)
    kept = set_aside_unfit(out, records, run_classes, run_fp)  # saved decisions are never lost
    install_page(out)
    entries, written, failed, names = [], 0, {}, set(classes)
    for fid in tqdm(order, desc="review page", unit="frame", disable=not progress):
        rec = records[fid]
        ann = dataset.annotations(fid)
        names |= set(ann.names) | {p.name for p in rec.proposals}
        entries.append(index_entry(fid, rec, len(ann.boxes), classes))
        if not rec.ok or (resumed and (out / "frames" / f"{frame_key(fid)}.js").is_file()):
            continue
        try:
            frame = dataset.load_frame(fid)
        except DataError as exc:
            log.warning("frame %s has no page data: %s", fid, exc)
            failed[fid] = str(exc)
            entries[-1].update(ok=False, error=str(exc))
            continue
        write_frame_script(out, frame_payload(frame, rec, out, cfg.bev_range, cfg.max_points, cfg.image_width,
                                              cfg.jpeg_quality))
        written += 1
    write_index(out, str(run.resolve()), summary.fingerprint, summary.method, str(dataset.root), dataset.kind,
                classes, sorted(names), entries)
    result = ReviewSummary(str(run), str(out), len(order), written, resumed, failed, classes,
                           dataclasses.asdict(cfg), kept and str(kept))
    folder.write_summary(result)
    return result


@dataclass
class ReviewSummary:
    """What ``review`` wrote (``REVIEW_DIR/summary.json``): the frames of the page, how many frame files were
    written now, whether it resumed, frames without page data (frame id -> reason), the classes, the config, and
    where a ``decisions.json`` that did not fit this run was kept (None: none was moved)."""

    run: str
    out: str
    frames: int
    written: int
    resumed: bool
    failed: dict[str, str]
    classes: list[str]
    config: dict
    decisions_kept_as: str | None = None

    def to_json(self) -> dict:
        return dataclasses.asdict(self)
