"""``hqov3d evaluate``: nuScenes metrics and pseudo-label quality of a run, as ``metrics.json``, ``report.md`` and
pictures (:mod:`hqov3d.evaluation.report`); ``hqov3d compare``: several evaluations side by side.

PRED is a ``propose`` / ``refine`` / ``track`` output folder, or a nuScenes results JSON for a dataset with poses
(its global boxes are brought back into each frame's LiDAR frame, :func:`hqov3d.data.records.load_predictions`).
"""
from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass
from pathlib import Path

from hqov3d.classes import BASE_CLASSES, NOVEL_CLASSES, resolve_classes
from hqov3d.config import Settings, fingerprint, setting
from hqov3d.data.dataset import Dataset
from hqov3d.data.manifest import MANIFEST, RunFolder
from hqov3d.data.records import load_predictions
from hqov3d.data.run_summary import read_run_summary
from hqov3d.errors import DataError
from hqov3d.evaluation.groundtruth import frame_ground_truth
from hqov3d.evaluation.nuscenes_metrics import detection_metrics, summarise
from hqov3d.evaluation.quality import accumulate
from hqov3d.evaluation.report import (
    class_subset,
    comparison_table,
    markdown,
    read_metrics,
    worst_frames,
    write_plots,
    write_worst_pictures,
)
from hqov3d.evaluation.review import review_comparison
from hqov3d.files import write_atomic
from hqov3d.review.decisions import load_run_decisions

log = logging.getLogger(__name__)
#: What ``evaluate`` writes in its folder (the only files ``--overwrite`` deletes there).
EVALUATION_FILES = ("metrics.json", "report.md", "pr_curves.png", "iou_histogram.png", "worst/*_bev.png", MANIFEST)
SUBSETS = ("all", "base", "novel")


@dataclass
class EvaluateConfig(Settings):
    """What ``evaluate`` scores (its ``[evaluate]`` table).

    Attributes:
        classes: classes to score (None: the run's).
        base, novel: the subsets reported apart (None: the paper's among ``classes``).
        min_points: ground truth with fewer LiDAR points is left out.
        all_gt: count ground truth no camera of its frame sees too (default: only what a camera sees).
        pictures: write the plots and the worst frames' pictures.
        decisions: a review decisions JSON of the run: quality before and after it, side by side
            (:mod:`hqov3d.evaluation.review`).
    """

    classes: tuple[str, ...] | None = None
    base: tuple[str, ...] | None = None
    novel: tuple[str, ...] | None = None
    min_points: int = setting(1, ge=0)
    all_gt: bool = False
    pictures: bool = True
    decisions: str | None = None


@dataclass
class CompareConfig(Settings):
    """``compare``: which subset's table (``all``, ``base`` or ``novel``)."""

    subset: str = setting("novel", choices=SUBSETS)


def run_classes(pred: Path) -> list[str]:
    """The classes a run was made for (its summary's), for ``evaluate`` without ``--classes``.

    Raises:
        DataError: PRED is no run folder, or one whose summary names no classes.
    """
    if not pred.is_dir():
        raise DataError("give --classes: a results file does not say which classes were asked for", pred)
    classes = read_run_summary(pred).classes
    if not classes:
        raise DataError("the run's summary names no classes; give --classes", pred)
    return list(classes)


def _run_sizes(pred: Path) -> dict[str, dict]:
    """Each class's size the run used and where it came from (its summary's ``class_sizes``; {} for a results JSON
    or a run made before sizes were recorded)."""
    if not pred.is_dir():
        return {}
    try:
        return {c: s.to_json() for c, s in read_run_summary(pred).class_sizes.items()}
    except DataError:
        return {}


def run_evaluate(dataset: Dataset, pred: str | Path, out: str | Path, cfg: EvaluateConfig | None = None,
                 split: str | None = None, config: dict | None = None, overwrite: bool = False) -> dict:
    """Evaluate a run (see the module docstring); returns what ``metrics.json`` holds.

    ``cfg.all_gt`` False: only ground truth some camera of its frame sees counts
    (:mod:`hqov3d.evaluation.groundtruth`). Where the dataset is a devkit release with ``split`` and the default
    filters, the devkit's DetectionEval scores the results JSON with its own ground truth. ``config``: the
    effective configuration, recorded in the report.
    """
    cfg = cfg or EvaluateConfig()
    pred, out = Path(pred), Path(out)
    folder = RunFolder(out, "evaluate", {"PRED": pred, "DATA": dataset.root, "decisions": cfg.decisions},
                       EVALUATION_FILES)
    classes = list(cfg.classes) if cfg.classes else run_classes(pred)
    camera_view = not cfg.all_gt
    review = load_run_decisions(cfg.decisions, pred)
    records = load_predictions(pred, dataset)
    results_json = pred / "results_nusc.json" if pred.is_dir() else pred
    if not records:
        raise DataError("no frame records to evaluate", pred)
    known = set(dataset.frame_ids())
    unknown = sorted(set(records) - known)
    if unknown:
        raise DataError(f"{len(unknown)} frames of the predictions are not in {dataset.root} (e.g. {unknown[:3]}); "
                        "pass the dataset and split the run used", pred)
    failed = {f: r.error for f, r in records.items() if not r.ok}
    if failed:  # not scored as frames without boxes: a failed frame says nothing about the method
        log.warning("%d of %d frames of %s failed and are left out of the evaluation (e.g. %s: %s)", len(failed),
                    len(records), pred, *next(iter(failed.items())))
        records = {f: r for f, r in records.items() if r.ok}
        if not records:
            raise DataError(f"every frame of the run failed ({len(failed)}); nothing to evaluate", pred)
    partial = set(records) != known
    if partial:
        log.warning("the run covers %d of the %d frames of %s: scoring those (with the loader's ground truth)",
                    len(records), len(known), dataset.root)
    where = f"{dataset.kind} data at {dataset.root}"
    cmap = resolve_classes(classes, dataset.vocabulary, where, open_vocabulary=True)
    unlabelled = [c for c in cmap.classes if not cmap.members[c]]
    if unlabelled:  # classes nobody annotated (free text): nothing to score them against
        if len(unlabelled) == len(cmap.classes):
            raise DataError(f"none of the classes {', '.join(unlabelled)} has annotations in {dataset.root} (its "
                            f"classes: {', '.join(dataset.vocabulary)}): nothing to score", pred)
        log.warning("classes %s have no annotations in %s: not scored", ", ".join(unlabelled), dataset.root)
        cmap = resolve_classes([c for c in cmap.classes if cmap.members[c]], dataset.vocabulary, where)
    classes = list(cmap.classes)
    if not pred.is_dir():  # a results JSON names nuScenes classes: back to the requested ones
        by_nus = {}
        for c in classes:
            by_nus.setdefault(cmap.nuscenes_name(c), c)
        for rec in records.values():
            rec.proposals = [dataclasses.replace(p, name=by_nus[p.name]) for p in rec.proposals if p.name in by_nus]
    base = class_subset(cmap, cfg.base, BASE_CLASSES, "--base")
    novel = class_subset(cmap, cfg.novel, NOVEL_CLASSES, "--novel")
    truth = {fid: frame_ground_truth(dataset, fid, cmap, cfg.min_points, camera_view) for fid in sorted(records)}
    acc = accumulate(records, truth)
    quality = acc.summary()
    subsets = {"all": classes, "base": base, "novel": novel}
    quality["subsets"] = {k: acc.summary_of(v) for k, v in subsets.items() if v}
    # DetectionEval scores with the devkit's own ground truth where it can; --all-gt scores the loader's as it is
    det, mdl, slots = detection_metrics(dataset, records, cmap, results_json, split, cfg.min_points, truth,
                                        use_devkit=camera_view and not partial)
    det["subsets"] = {k: summarise(det["classes"], v, det["mean_ap_weight"], det["geometric_only"])
                      for k, v in subsets.items() if v}
    report = {"pred": str(pred), "dataset": str(dataset.root), "config": config or {}, "frames": len(records),
              "failed_frames": failed, "frames_of_dataset": len(known), "classes": list(classes),
              "subsets": subsets, "detection": det, "quality": quality, "worst_frames": worst_frames(acc.frames)}
    sizes = _run_sizes(pred)
    if sizes:
        report["class_sizes"] = sizes
    if review is not None:
        report["review"] = review_comparison(dataset, records, review, cmap, subsets, truth, split, cfg.min_points)
    folder.claim(fingerprint([str(pred.resolve()), classes, base, novel, split, cfg.min_points, camera_view]
                             + ([review.to_json()] if review else [])), sorted(records), overwrite)
    try:
        write_atomic(out / "metrics.json", json.dumps(report, indent=1))
        write_atomic(out / "report.md", markdown(report))
        if cfg.pictures:
            write_plots(out, mdl, det, acc, list(classes), slots)
            write_worst_pictures(out, dataset, records, report["worst_frames"])
    finally:
        folder.release()  # evaluate writes no summary: its report is the last file
    return report


def compare_runs(runs: list[tuple[str, Path]], cfg: CompareConfig | None = None) -> str:
    """The markdown table of evaluation folders (name, folder) side by side over ``cfg.subset``.

    Raises:
        DataError: a folder without ``metrics.json``, or a run without that subset.
    """
    cfg = cfg or CompareConfig()
    return comparison_table([(name, read_metrics(folder)) for name, folder in runs], cfg.subset)
