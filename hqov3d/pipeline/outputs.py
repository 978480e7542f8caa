"""What a frame run writes besides its records: each frame's boxes in its dataset's own label layout, the nuScenes
results file and the counts / timings part of ``summary.json``.

Output layout (``OUT``)::

    frames/<frame id>.json   one record per frame (:mod:`hqov3d.data.records`)
    results_nusc.json        nuScenes detection results (global frame, wlh, quaternion) for nuScenes-like data,
                             with every frame's sample token present
    kitti/<frame id>.txt     KITTI label_2 files with a score column, for KITTI (object and tracking) data
    argoverse/<log>/per_sweep_annotations_amodal/tracked_object_labels_<ns>.json
                             Argoverse 1 label records with a score, for Argoverse data
    summary.json             what ran, with which settings, counts, mean stage timings, failed frames
                             (:class:`~hqov3d.data.run_summary.RunSummary`)
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from hqov3d.classes import to_nuscenes_name
from hqov3d.data.frame import Frame
from hqov3d.data.label_files import (
    argoverse_label_records,
    frame_kitti_lines,
    nuscenes_result_boxes,
    write_nuscenes_results,
)
from hqov3d.data.records import FrameRecord
from hqov3d.data.run_summary import RunSummary
from hqov3d.files import write_atomic

log = logging.getLogger(__name__)


def write_native_labels(out: Path, frame: Frame, record: FrameRecord) -> None:
    """A frame's boxes in its dataset's own label layout too, where it has one: KITTI (object, tracking) label
    files, Argoverse per-sweep records."""
    boxes, names, scores = record.boxes, list(record.names), record.scores
    if "rect_from_lidar" in frame.meta:
        lines = frame_kitti_lines(frame, boxes, names, scores)
        write_atomic(Path(out) / "kitti" / f"{frame.frame_id}.txt", "".join(line + "\n" for line in lines))
    if frame.dataset == "argoverse":
        recs = argoverse_label_records(boxes, names, scores, int(frame.frame_id), _track_uuids(record))
        folder = Path(out) / "argoverse" / str(frame.meta.get("log_id", "log")) / "per_sweep_annotations_amodal"
        write_atomic(folder / f"tracked_object_labels_{frame.frame_id}.json", json.dumps(recs))


def _track_uuids(record: FrameRecord) -> list[str] | None:
    """Argoverse ``track_label_uuid`` per box: one per ``track`` track (the same in every sweep of it), a fresh one
    for an untracked box; None where the run has no tracks."""
    import uuid

    ids = [p.track.track_id if p.track is not None else None for p in record.proposals]
    if all(i is None for i in ids):
        return None
    return [str(uuid.uuid5(uuid.NAMESPACE_OID, f"hqov3d-track/{tid}")) if tid is not None else
            str(uuid.uuid5(uuid.NAMESPACE_OID, f"hqov3d/{record.frame_id}/{i}")) for i, tid in enumerate(ids)]


def _velocities(record: FrameRecord) -> np.ndarray | None:
    """(N, 2) global velocities of a record's tracked boxes (NaN for the others), or None where no box has one."""
    vel = [p.track.velocity if p.track is not None else None for p in record.proposals]
    if all(v is None for v in vel):
        return None
    return np.array([v if v is not None else (np.nan, np.nan) for v in vel], dtype=np.float64).reshape(-1, 2)


def write_outputs(out: Path, frame_ids: list[str], records: dict[str, FrameRecord], summary: RunSummary
                  ) -> RunSummary:
    """The nuScenes results file (when every frame has a global pose) and ``summary``'s counts and mean stage
    timings of the ok frames; returns ``summary``."""
    ok = [records[f] for f in frame_ids if records[f].ok]
    failed = {f: records[f].error for f in frame_ids if not records[f].ok}
    if ok and all(r.lidar2global is not None for r in ok):
        results = {}
        for f in frame_ids:
            r = records[f]
            results[f] = (nuscenes_result_boxes(f, r.boxes, list(r.names), r.scores, r.lidar2global,
                                                _velocities(r)) if r.proposals else [])
        write_nuscenes_results(Path(out) / "results_nusc.json", results, {"hqov3d_method": summary.method})
        left_out = sorted({n for r in ok for n in r.names if to_nuscenes_name(n) is None})
        if left_out:  # the devkit's format names its ten classes only
            labelled = any(r.dataset in ("kitti", "kitti-tracking", "argoverse") for r in ok)
            own = " and its label files" if labelled else ""
            log.warning("results_nusc.json holds nuScenes' ten classes only: the boxes of %s are in the run's records "
                        "(%s)%s", ", ".join(left_out), Path(out) / "frames", own)
        summary.results_left_out = left_out
    kitti = [r for r in ok if r.dataset in ("kitti", "kitti-tracking")]
    summary.label_names = {n: "_".join(n.split()) for r in kitti for n in r.names if "_".join(n.split()) != n}
    if summary.label_names:
        log.info("KITTI label files name a type with one word: %s", ", ".join(
            f"{k!r} as {v!r}" for k, v in sorted(summary.label_names.items())))
    skipped: dict[str, int] = {}
    for r in ok:
        for s in r.skipped:
            skipped[s.reason] = skipped.get(s.reason, 0) + 1
    stages = sorted({k for r in ok for k in r.timings_ms})
    timing = {k: float(np.mean([r.timings_ms.get(k, 0.0) for r in ok])) for k in stages} if ok else {}
    if failed:
        log.warning("%d of %d frames failed (see %s): %s", len(failed), len(frame_ids), Path(out) / "summary.json",
                    next(iter(failed.values())))
    summary.frames, summary.failed, summary.skipped_detections, summary.mean_ms_per_frame = (
        len(frame_ids), failed, skipped, timing)
    summary.detections = int(sum(r.detections for r in ok))
    summary.proposals = int(sum(len(r.proposals) for r in ok))
    return summary
