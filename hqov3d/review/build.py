"""``hqov3d review RUN --data DATA --out REVIEW_DIR``: a self-contained static review page of a run.

``REVIEW_DIR`` holds ``index.html`` (opens from disk, no server), ``index.js`` (the frame list: per frame its counts
and per proposal the filter fields, small even for 10,000 frames), ``assets/`` (the page's own script and style:
plain canvas 2D, no third-party code), ``frames/<key>.js`` and ``images/<key>/<camera>.jpg`` per frame
(:mod:`hqov3d.review.framedata`; loaded only when the frame is shown), ``summary.json`` and ``manifest.json``. The
page's decisions are saved by ``--serve``'s server as ``decisions.json`` (never deleted by ``--overwrite``) or
downloaded. Building resumes: a frame whose data file exists is not written again (frame files are written last and
atomically). Nothing is written into the run or the dataset.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

from hqov3d.config import fingerprint
from hqov3d.data import DatasetSpec
from hqov3d.data.manifest import MANIFEST, Manifest, check_apart, prepare_output
from hqov3d.data.records import read_records, read_run_summary
from hqov3d.errors import DataError
from hqov3d.files import write_atomic
from hqov3d.review.decisions import ACTIONS, SCHEMA, VERSION, YAW_OFFSETS
from hqov3d.review.framedata import frame_key, frame_payload, index_entry, write_frame_script

log = logging.getLogger(__name__)
STATIC = Path(__file__).parent / "static"
ASSETS = ("views.js", "review.js", "review.css")  # the page's own code: no third-party files to license
#: What ``review`` writes in its folder (the only files ``--overwrite`` deletes there; decisions.json stays).
REVIEW_FILES = ("index.html", "index.js", "assets/*", "frames/*.js", "images/*/*.jpg", "summary.json", MANIFEST)


@dataclass
class ReviewConfig:
    """What ``review`` writes (its ``[review]`` table).

    Attributes:
        bev_range: points within this many metres (x and y) go into the bird's-eye view.
        max_points: at most this many points per frame (an even subsample beyond it).
        image_width: camera images are downscaled to this width in pixels (JPEG).
        jpeg_quality: JPEG quality of the images (1-95).
        limit: only the first N frames of the run (None: all).
    """

    bev_range: float = 80.0
    max_points: int = 60000
    image_width: int = 800
    jpeg_quality: int = 80
    limit: int | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.jpeg_quality <= 95:
            raise ValueError(f"jpeg_quality must be within 1-95, got {self.jpeg_quality}")
        if self.bev_range <= 0 or self.max_points < 1 or self.image_width < 16:
            raise ValueError("bev_range must be > 0, max_points >= 1 and image_width >= 16")
        if self.limit is not None and self.limit < 1:
            raise ValueError(f"limit must be >= 1, got {self.limit}")


def _palette(names: list[str]) -> dict[str, str]:
    from hqov3d.viz import class_color

    return {n: "#%02x%02x%02x" % class_color(n) for n in names}


def build_review(run: str | Path, spec: DatasetSpec, out: str | Path, cfg: ReviewConfig | None = None,
                 overwrite: bool = False, progress: bool = True) -> dict:
    """Write the review page of run folder ``run`` on dataset ``spec`` into ``out``; returns its summary."""
    from tqdm import tqdm

    cfg = cfg or ReviewConfig()
    run, out = Path(run), Path(out)
    inputs = {"RUN": run, "DATA": spec.path, "data root": spec.data_root}
    check_apart(out, inputs, "review")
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
    classes = list(summary.get("config", {}).get("classes") or sorted({p.name for r in records.values()
                                                                       for p in r.proposals}))
    run_fp = summary.get("fingerprint")
    # the records themselves too: a run redone with the same config must not resume onto the old frame files
    fp = fingerprint([run_fp, str(run.resolve()), dataclasses.asdict(spec), dataclasses.asdict(cfg), VERSION,
                      [records[f].to_json() for f in sorted(records)]])
    resumed = prepare_output(out, Manifest("review", fp, {k: str(v) for k, v in inputs.items() if v}, order),
                             overwrite, REVIEW_FILES)
    (out / "assets").mkdir(exist_ok=True)
    for name in ASSETS:
        shutil.copyfile(STATIC / name, out / "assets" / name)
    shutil.copyfile(STATIC / "index.html", out / "index.html")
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
    index = {"schema": SCHEMA, "version": VERSION, "run": str(run.resolve()), "fingerprint": run_fp,
             "method": summary.get("method"), "dataset": str(dataset.root), "kind": dataset.kind,
             "classes": classes, "colors": _palette(sorted(names)), "actions": list(ACTIONS),
             "yaw_offsets": list(YAW_OFFSETS), "frames": entries}
    write_atomic(out / "index.js", "window.HQOV3D_REVIEW_INDEX = " + json.dumps(index, separators=(",", ":"))
                 + ";\n")
    result = {"run": str(run), "out": str(out), "frames": len(order), "written": written,
              "resumed": resumed, "failed": failed, "classes": classes, "config": dataclasses.asdict(cfg)}
    write_atomic(out / "summary.json", json.dumps(result, indent=1))
    return result
