"""``hqov3d export``: base-class ground truth + novel-class pseudo-labels as a training set for a downstream detector.

For every frame whose ``propose``/``refine`` record is complete, the labels are the dataset's base-class
annotations (``is_pseudo`` False, score 1) and the run's boxes scoring at least ``score_threshold`` (``is_pseudo``
True). Boxes the run made for a base class are left out: the annotation wins. Frames whose record is missing or
failed are left out of the export (a detector would learn their unlabelled novel objects as background) and
counted in the summary. Novel-class ground truth of the dataset is never written.

Formats (see :mod:`hqov3d.data.training_infos`): ``mmdet3d`` (a v2 info ``.pkl``; where the dataset is itself a v2 info
file its entries are kept and only ``instances`` / ``cam_instances`` change: base-class ground truth keeps its
velocity and the file's per-camera items, pseudo-labels get velocity 0 and per-camera items of their own; otherwise
sensor paths are written as mmdetection3d's converter writes them, file names that its nuScenes configs'
``data_prefix`` completes),
``openpcdet`` (nuScenes info ``.pkl``) for nuScenes-like data, ``kitti`` (:mod:`hqov3d.pipeline.export_kitti`;
``ImageSets/train.txt`` lists the exported frames) for KITTI object and tracking and Argoverse data, and ``mmdet3d``
for KITTI object and tracking data too (mmdetection3d's KITTI v2 infos, camera-frame boxes:
:func:`hqov3d.pipeline.export_infos.kitti_mmdet3d_entry`; a run's class outside KITTI's eight joins the label map
under its own name, spaces and all). Entries built from
frames (:mod:`hqov3d.pipeline.export_infos`) carry the real sensor records, previous LiDAR sweeps and per-camera
instances where the loader has them (:mod:`hqov3d.data.training_sensors`). Each frame's entry is built as soon as it
is loaded, so only the entries, not the frames, are held until the file is written. An info export refuses to replace
an existing file unless ``overwrite`` is set and the file is an earlier hqov3d export.
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hqov3d.classes import BASE_CLASSES, resolve_present, to_nuscenes_name
from hqov3d.config import Settings, fingerprint, setting
from hqov3d.data import DatasetSpec
from hqov3d.data.manifest import MANIFEST, RunFolder
from hqov3d.data.records import FrameRecord, read_record
from hqov3d.data.run_summary import read_run_summary
from hqov3d.data.training_infos import (
    EXPORT_FORMATS,
    EXPORT_VERSION,
    MMDET3D_NUSCENES_CLASSES,
    FrameLabels,
    mmdet3d_instances,
    write_mmdet3d_infos,
    write_openpcdet_infos,
)
from hqov3d.errors import DataError
from hqov3d.files import write_atomic
from hqov3d.geometry.boxes import count_points_in_boxes
from hqov3d.pipeline.export_infos import (
    MMDET3D_KITTI_CLASSES,
    check_info_target,
    gt_attributes,
    kitti_mmdet3d_entry,
    mmdet3d_frame_entry,
    openpcdet_frame_info,
    padded_openpcdet_frames,
    v2_source_entry,
)
from hqov3d.pipeline.export_kitti import write_kitti_frame
from hqov3d.pipeline.export_review import mark_entry
from hqov3d.review.decisions import apply_decisions, load_run_decisions

log = logging.getLogger(__name__)
#: What a KITTI export writes in its folder (the only files ``--overwrite`` deletes there).
KITTI_EXPORT_FILES = ("label_2/*.txt", "calib/*.txt", "velodyne/*.bin", "image_2/*", "ImageSets/train.txt",
                      "summary.json", MANIFEST)
KITTI_SOURCES = ("kitti", "kitti-tracking", "argoverse")


@dataclass
class ExportConfig(Settings):
    """What ``export`` writes (its ``[export]`` table).

    Attributes:
        to: ``mmdet3d`` (v2 infos), ``openpcdet`` (nuScenes infos) or ``kitti`` (a KITTI object folder).
        base_classes: annotated classes whose ground truth is kept (the paper's six by default).
        score_threshold: pseudo-labels scoring lower are left out (unless a reviewer accepted them).
        decisions: a review decisions JSON of the run (None: no review).
    """

    to: str = setting("mmdet3d", choices=EXPORT_FORMATS)
    base_classes: tuple[str, ...] = BASE_CLASSES
    score_threshold: float = setting(0.3, ge=0.0, le=1.0)
    decisions: str | None = None


@dataclass
class ExportSummary:
    """What ``export`` wrote (``<out>.summary.json``, or ``summary.json`` in a KITTI folder).

    Attributes:
        format, out: the export; frames: frames exported; frames_left_out (examples): frames without a complete
        record (or data); labels: base / pseudo (/ reviewed) labels written; not_written: what was left out, by
        reason; score_threshold, base_classes: the settings; dataset, predictions: the inputs; review: the
        decisions file and its counts; openpcdet_padded_frames: frames whose sweeps were padded.
    """

    format: str
    out: str
    frames: int
    frames_left_out: int
    left_out_examples: list[str]
    labels: dict[str, int]
    not_written: dict[str, int]
    score_threshold: float
    base_classes: list[str]
    dataset: dict
    predictions: str
    review: dict | None = None
    openpcdet_padded_frames: int | None = None

    def to_json(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


class BaseClasses:
    """Which names are base classes: the dataset's native names of ``--base-classes`` (resolved as
    :func:`hqov3d.classes.resolve_classes` does: on KITTI ``car`` is ``Car``, never ``Van``), and the run's classes
    that cover one of them."""

    def __init__(self, base_classes, dataset, run_classes) -> None:
        where = f"{dataset.kind} data at {dataset.root}"
        base_map, _ = resolve_present(list(base_classes), dataset.vocabulary, where)
        self.native = {n for ns in (base_map.members.values() if base_map else ()) for n in ns}
        run_map, _ = resolve_present(list(run_classes or ()), dataset.vocabulary, where)
        self.run = {c for c, ns in (run_map.members.items() if run_map else ()) if set(ns) & self.native}
        self.names = sorted(base_map.classes) if base_map else []

    def __call__(self, name: str) -> bool:
        return name in self.native or name in self.run


def frame_labels(frame, record: FrameRecord, is_base, score_threshold: float,
                 reviewed: list[bool] | None = None) -> tuple[FrameLabels, dict, np.ndarray]:
    """Base GT + pseudo-labels of one loaded frame and its run record; also counts of what was left out, and (N,)
    which labels a reviewer accepted (``reviewed``: per proposal of the record; those skip ``score_threshold``)."""
    gt_keep = np.array([is_base(n) for n in frame.gt_names], dtype=bool)
    props = record.proposals
    seen = list(reviewed) if reviewed is not None else [False] * len(props)
    passes = [p.score >= score_threshold or r for p, r in zip(props, seen)]
    kept = [p for p, ok in zip(props, passes) if ok and not is_base(p.name)]
    kept_reviewed = [r for p, ok, r in zip(props, passes, seen) if ok and not is_base(p.name)]
    dropped = {"below_threshold": sum(not ok for ok in passes),
               "base_class_predictions": sum(ok and is_base(p.name) for p, ok in zip(props, passes)),
               "novel_ground_truth_withheld": int((~gt_keep).sum())}
    boxes = np.concatenate([frame.gt_boxes[gt_keep], np.array([p.box for p in kept]).reshape(-1, 7)])
    names = tuple(np.array(frame.gt_names, dtype=object)[gt_keep]) + tuple(p.name for p in kept)
    pseudo = np.r_[np.zeros(gt_keep.sum(), bool), np.ones(len(kept), bool)]
    scores = np.r_[np.ones(gt_keep.sum()), [float(p.score) for p in kept]]
    num = count_points_in_boxes(frame.xyz, boxes) if len(boxes) else np.zeros(0, np.int64)
    if frame.gt_num_points is not None:
        num[: gt_keep.sum()] = frame.gt_num_points[gt_keep]  # the dataset's own counts for its annotations
    return FrameLabels(boxes, names, scores, pseudo, num), dropped, np.r_[np.zeros(gt_keep.sum(), bool),
                                                                          np.array(kept_reviewed, bool)]


def _categories(given: dict[str, int] | None) -> dict[str, int]:
    """A v2 source keeps its file's label map; new entries use mmdetection3d's nuScenes class order."""
    return dict(given) if given else {n: i for i, n in enumerate(MMDET3D_NUSCENES_CLASSES)}


def _labelled(labels: FrameLabels, cats: dict[str, int]) -> FrameLabels:
    """Names as the label map knows them (``Car`` -> ``car``); names it lacks get label -1 (ignored; the run's own
    classes are added to the map before, so only other names are)."""
    names = tuple(n if n in cats else (to_nuscenes_name(n) or n) for n in labels.names)
    return dataclasses.replace(labels, names=names)


def run_export(predictions: str | Path, spec: DatasetSpec, out: str | Path, cfg: ExportConfig | None = None,
               progress: bool = True, overwrite: bool = False) -> ExportSummary:
    """Write the export; returns its summary (also ``<out>.summary.json`` or ``<out>/summary.json``).

    ``cfg.decisions``: a review decisions file of this run (:mod:`hqov3d.pipeline.export_review`)."""
    from tqdm import tqdm

    from hqov3d.data.mmdet3d import Mmdet3dInfoDataset

    cfg = cfg or ExportConfig()
    fmt, base_classes, score_threshold, decisions = cfg.to, cfg.base_classes, cfg.score_threshold, cfg.decisions
    predictions, out = Path(predictions), Path(out)
    inputs = {"PRED": predictions, "DATA": spec.path, "data root": spec.data_root, "decisions": decisions}
    folder = RunFolder(out, "export", inputs, KITTI_EXPORT_FILES, folder=fmt == "kitti")
    run = read_run_summary(predictions)
    review = load_run_decisions(decisions, predictions)
    dataset = dataclasses.replace(spec, sweeps=1).open()  # counts and paths refer to the keyframe sweep
    kitti_source = dataset.kind in KITTI_SOURCES
    if (fmt == "kitti" and not kitti_source) or (fmt == "openpcdet" and kitti_source) or (
            fmt == "mmdet3d" and dataset.kind == "argoverse"):
        raise DataError(f"--format {fmt} does not fit {dataset.kind} data: KITTI (object, tracking) data exports as "
                        "'kitti' or 'mmdet3d' (mmdetection3d's KITTI infos), Argoverse data as 'kitti', nuScenes-like "
                        "data as 'mmdet3d' or 'openpcdet'", spec.path)
    base = BaseClasses(base_classes, dataset, run.classes)
    if fmt == "kitti":  # only once the inputs are known to be good
        folder.claim(fingerprint([fmt, list(base_classes), score_threshold, run.fingerprint]
                                 + ([review.to_json()] if review else [])), overwrite=overwrite)
    else:
        check_info_target(out, overwrite)
    v2_source = isinstance(dataset, Mmdet3dInfoDataset) and dataset.layout == "v2"
    roots = dataset.roots if isinstance(dataset, Mmdet3dInfoDataset) else [dataset.root]
    if kitti_source:  # mmdetection3d's KITTI label order; the dataset's own base names join it
        cats = {n: i for i, n in enumerate(MMDET3D_KITTI_CLASSES)}
        extra = sorted(base.native)
    else:
        cats = _categories({v: k for k, v in dataset.categories.items()} if v2_source else None)
        extra = []
    for name in extra + list(run.classes):  # a class the label map lacks joins it (a class nobody annotated)
        known = name if name in cats or kitti_source else (to_nuscenes_name(name) or name)
        if known not in cats:
            cats[known] = max(cats.values(), default=-1) + 1
            log.info("class %r joins the label map as %d", known, cats[known])
    data_list, infos, missing, counts = [], [], [], {"base": 0, "pseudo": 0, **({"reviewed": 0} if review else {})}
    unknown: set[str] = set()
    dropped_total: dict[str, int] = {}
    for index, fid in enumerate(tqdm(dataset.frame_ids(), desc=f"export ({fmt})", unit="frame",
                                     disable=not progress)):
        record = read_record(predictions, fid)
        if record is None or not record.ok:
            missing.append(fid)
            continue
        try:
            frame = dataset.load_frame(fid)
        except DataError as exc:
            log.warning("leaving frame %s out of the export: %s", fid, exc)
            missing.append(fid)
            continue
        record, seen = apply_decisions(record, review) if review else (record, None)
        labels, dropped, reviewed = frame_labels(frame, record, base, score_threshold, seen)
        if kitti_source and not frame.cameras:
            log.warning("leaving frame %s out of the export: it has no camera for KITTI's image frame", fid)
            missing.append(fid)
            continue
        for k, v in dropped.items():
            dropped_total[k] = dropped_total.get(k, 0) + int(v)
        counts["base"] += int((~labels.pseudo).sum())
        counts["pseudo"] += int(labels.pseudo.sum())
        if review:
            counts["reviewed"] += int(reviewed.sum())
        if fmt == "kitti":
            write_kitti_frame(out, dataset, frame, labels, base)
        elif fmt == "openpcdet":
            infos.append(openpcdet_frame_info(dataset.point_file(fid), roots, frame, labels))
            if review:
                infos[-1]["is_reviewed"] = reviewed.copy()
        elif kitti_source:  # mmdetection3d's KITTI infos
            data_list.append(kitti_mmdet3d_entry(dataset.point_file(fid), dataset.root, index, frame, labels, cats))
        else:  # built now: the frame (points, images) is not kept
            labels = _labelled(labels, cats)
            unknown.update(set(labels.names) - set(cats))
            entry = v2_source_entry(dataset, frame, labels, cats, base) if v2_source else mmdet3d_frame_entry(
                dataset.point_file(fid), roots, index, frame, mmdet3d_instances(labels, cats),
                gt_attributes(frame, base, labels))
            data_list.append(mark_entry(entry, reviewed, frame.cameras) if review else entry)
    if fmt == "mmdet3d":
        if unknown:
            log.warning("classes %s are not in the label map %s: written with label -1, which mmdetection3d "
                        "ignores", sorted(unknown), sorted(cats, key=cats.get))
        write_mmdet3d_infos(out, data_list, cats, {"version": EXPORT_VERSION, "pseudo_labels": {
            "method": run.method, "score_threshold": score_threshold, "base_classes": base.names,
            "source": str(predictions.resolve()),
            **({"decisions": str(Path(decisions).resolve()), "review": review.counts()} if review else {})}},
            "kitti" if kitti_source else "nuscenes")
    elif fmt == "openpcdet":
        write_openpcdet_infos(out, infos)
    else:  # the frame list KITTI tools train on (OpenPCDet reads ImageSets/train.txt)
        left_out = set(missing)
        exported = [f for f in dataset.frame_ids() if f not in left_out]
        write_atomic(out / "ImageSets" / "train.txt", "".join(f + "\n" for f in exported))
    summary = ExportSummary(fmt, str(out), len(dataset.frame_ids()) - len(missing), len(missing), missing[:5], counts,
                            dropped_total, score_threshold, base.names, dataclasses.asdict(spec),
                            str(predictions.resolve()),
                            {"decisions": str(Path(decisions).resolve()), **review.counts()} if review else None,
                            # OpenPCDet cannot draw more sweeps than a frame lists
                            padded_openpcdet_frames(infos, log) if fmt == "openpcdet" else None)
    if missing:
        log.warning("%d frames have no complete record in %s and are left out of the export (e.g. %s)",
                    len(missing), predictions, missing[:3])
    folder.write_summary(summary)
    return summary
