"""``hqov3d evaluate``: nuScenes metrics and pseudo-label quality of a run, as JSON, markdown and pictures.

PRED is a ``propose`` / ``refine`` output folder, or a nuScenes results JSON for a dataset with poses (its global
boxes are brought back into each frame's LiDAR frame). Outputs in ``OUT``: ``metrics.json``, ``report.md``,
``pr_curves.png`` (precision-recall per class at the devkit's 2 m centre-distance threshold),
``iou_histogram.png`` (BEV IoU of matched boxes) and ``worst/<frame>_bev.png`` (GT vs prediction for the frames
with the most missed boxes).
"""
from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hqov3d.classes import BASE_CLASSES, NOVEL_CLASSES, name_words, resolve_classes
from hqov3d.config import fingerprint
from hqov3d.data.dataset import Dataset
from hqov3d.data.manifest import MANIFEST, Manifest, check_apart, prepare_output
from hqov3d.data.records import read_records, records_from_nuscenes_results
from hqov3d.errors import DataError, UnknownClassError
from hqov3d.evaluation.groundtruth import frame_ground_truth
from hqov3d.evaluation.nuscenes_metrics import detection_metrics, summarise
from hqov3d.evaluation.quality import QualityAccumulator, accumulate
from hqov3d.evaluation.review import review_comparison, review_markdown
from hqov3d.files import safe_name, write_atomic
from hqov3d.review.decisions import load_run_decisions

log = logging.getLogger(__name__)
#: What ``evaluate`` writes in its folder (the only files ``--overwrite`` deletes there).
EVALUATION_FILES = ("metrics.json", "report.md", "pr_curves.png", "iou_histogram.png", "worst/*_bev.png", MANIFEST)


@dataclass
class EvaluateConfig:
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
    min_points: int = 1
    all_gt: bool = False
    pictures: bool = True
    decisions: str | None = None


@dataclass
class CompareConfig:
    """``compare``: which subset's table (``all``, ``base`` or ``novel``)."""

    subset: str = "novel"


def evaluate(dataset: Dataset, pred: Path, classes: list[str], out: Path, base: list[str] | None = None,
             novel: list[str] | None = None, split: str | None = None, min_points: int = 1,
             pictures: bool = True, camera_view: bool = True, config: dict | None = None,
             overwrite: bool = False, decisions: str | Path | None = None) -> dict:
    """Evaluate a run (see the module docstring); returns what ``metrics.json`` holds.

    ``camera_view``: only ground truth some camera of its frame sees counts (:mod:`hqov3d.evaluation.groundtruth`).
    Where the dataset is a devkit release with ``split`` and the default filters, the devkit's DetectionEval scores
    the results JSON with its own ground truth.
    """
    pred, out = Path(pred), Path(out)
    check_apart(out, {"PRED": pred, "DATA": dataset.root, "decisions": decisions}, "evaluate")
    review = load_run_decisions(decisions, pred)
    if pred.is_dir():
        records = read_records(pred)
        results_json = pred / "results_nusc.json"
    else:
        records, results_json = records_from_nuscenes_results(pred, dataset), pred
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
    cmap = resolve_classes(classes, dataset.vocabulary, f"{dataset.kind} data at {dataset.root}")
    classes = list(cmap.classes)
    if not pred.is_dir():  # a results JSON names nuScenes classes: back to the requested ones
        by_nus = {}
        for c in classes:
            by_nus.setdefault(cmap.nuscenes_name(c), c)
        for rec in records.values():
            rec.proposals = [dataclasses.replace(p, name=by_nus[p.name]) for p in rec.proposals if p.name in by_nus]
    base = _subset(cmap, base, BASE_CLASSES, "--base")
    novel = _subset(cmap, novel, NOVEL_CLASSES, "--novel")
    truth = {fid: frame_ground_truth(dataset, fid, cmap, min_points, camera_view) for fid in sorted(records)}
    acc = accumulate(records, truth)
    quality = acc.summary()
    subsets = {"all": classes, "base": base, "novel": novel}
    quality["subsets"] = {k: acc.summary_of(v) for k, v in subsets.items() if v}
    # DetectionEval scores with the devkit's own ground truth where it can; --all-gt scores the loader's as it is
    det, mdl, slots = detection_metrics(dataset, records, cmap, results_json, split, min_points, truth,
                                        use_devkit=camera_view and not partial)
    det["subsets"] = {k: summarise(det["classes"], v, det["mean_ap_weight"], det["geometric_only"])
                      for k, v in subsets.items() if v}
    report = {"pred": str(pred), "dataset": str(dataset.root), "config": config or {}, "frames": len(records),
              "failed_frames": failed, "frames_of_dataset": len(known),
              "classes": list(classes),
              "subsets": subsets, "detection": det, "quality": quality, "worst_frames": _worst(acc.frames)}
    if review is not None:
        report["review"] = review_comparison(dataset, records, review, cmap, subsets, truth, split, min_points)
    prepare_output(out, Manifest("evaluate", fingerprint([str(pred.resolve()), classes, base, novel, split, min_points,
                                                          camera_view] + ([review.to_json()] if review else [])),
                                 {"PRED": str(pred), "DATA": str(dataset.root), "decisions": decisions},
                                 sorted(records)), overwrite, EVALUATION_FILES)
    write_atomic(out / "metrics.json", json.dumps(report, indent=1))
    write_atomic(out / "report.md", markdown(report))
    if pictures:
        _plots(out, mdl, det, acc, list(classes), slots)
        _worst_pictures(out, dataset, records, report["worst_frames"])
    return report


def _worst(frames: list[dict], n: int = 3) -> list[dict]:
    ranked = sorted((f for f in frames if f["gt"]), key=lambda f: (-f["missed"], f["mean_bev_iou"]))
    return ranked[:n]


def _fmt(v, digits: int = 3) -> str:
    return "-" if v is None else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))


def markdown(report: dict) -> str:
    det, q = report["detection"], report["quality"]
    failed = report.get("failed_frames") or {}
    lines = [f"# Evaluation of `{report['pred']}`", "", f"{report['frames']} frames of `{report['dataset']}` "
             f"(which has {report.get('frames_of_dataset', report['frames'])}); metrics by {det['evaluator']}."
             + (f" {len(failed)} frames failed in the run and are left out: "
                + ", ".join(f"`{f}`" for f in list(failed)[:10]) + (" ..." if len(failed) > 10 else "") + "."
                if failed else ""), "", "## nuScenes detection metrics", "",
             "| class | AP | ATE | ASE | AOE |", "| --- | --- | --- | --- | --- |"]
    for cls, m in det["classes"].items():
        lines.append(f"| {cls} | {_fmt(m['ap'])} | {_fmt(m['trans_err'])} | {_fmt(m['scale_err'])} | "
                     f"{_fmt(m['orient_err'])} |")
    lines += ["", "| subset | classes | mAP | NDS |", "| --- | --- | --- | --- |"]
    for name, s in det["subsets"].items():
        lines.append(f"| {name} | {', '.join(s['classes'])} | {_fmt(s['mAP'])} | {_fmt(s['NDS'])} |")
    cols = ["gt", "pred", "mean_bev_iou", "mean_3d_iou", "recall_bev@0.25", "recall_bev@0.5", "recall_3d@0.5",
            "precision_bev@0.5", "centre_error_m", "size_error", "orientation_error_rad"]
    lines += ["", "## Pseudo-label quality", "", "| class | " + " | ".join(cols) + " |",
              "| --- " * (len(cols) + 1) + "|"]
    for cls, m in list(q["classes"].items()) + [(f"**{k}**", v) for k, v in q["subsets"].items()]:
        lines.append(f"| {cls} | " + " | ".join(_fmt(m[c]) for c in cols) + " |")
    for key, title in (("by_range_m", "range (m)"), ("by_points", "LiDAR points")):
        lines += ["", f"Recall at BEV IoU 0.5 and mean matched BEV IoU by {title} (all classes)", "",
                  f"| {title} | GT | recall BEV@0.5 | mean matched BEV IoU |", "| --- | --- | --- | --- |"]
        for b in q["breakdown"][key]:
            lines.append(f"| {b['bin']} | {b['gt']} | {_fmt(b['recall_bev@0.5'])} | "
                         f"{_fmt(b['mean_matched_bev_iou'])} |")
    lines += ["", "Worst frames (most missed boxes): " + ", ".join(
        f"`{f['frame_id']}` ({f['missed']} of {f['gt']} missed)" for f in report["worst_frames"]), ""]
    if report.get("review"):
        lines += review_markdown(report["review"]) + [""]
    return "\n".join(lines)


def comparison_table(runs: list[tuple[str, dict]], subset: str = "novel") -> str:
    """A markdown table of several ``metrics.json`` (name, report) over one subset of classes."""
    first = runs[0][1]["detection"]["subsets"].get(subset) or runs[0][1]["detection"]["subsets"]["all"]
    classes = first["classes"]
    head = "| method | " + " | ".join(classes) + " | mAP | NDS | mean BEV IoU | R BEV@0.5 | R 3D@0.5 |"
    lines = [head, "| --- " * (len(classes) + 6) + "|"]
    for name, rep in runs:
        det = rep["detection"]
        s = det["subsets"].get(subset) or det["subsets"]["all"]
        q = rep["quality"]["subsets"].get(subset) or rep["quality"]["subsets"]["all"]
        aps = " | ".join(_fmt(det["classes"].get(c, {}).get("ap")) for c in classes)
        lines.append(f"| {name} | {aps} | {_fmt(s['mAP'])} | {_fmt(s['NDS'])} | {_fmt(q['mean_bev_iou'])} | "
                     f"{_fmt(q['recall_bev@0.5'])} | {_fmt(q['recall_3d@0.5'])} |")
    return "\n".join(lines)


def _subset(cmap, given, default, option: str) -> list[str]:
    """The requested classes in a subset: those named in ``given`` (each must be one of them), else those whose
    nuScenes name is in the paper's ``default`` split."""
    if given is None:
        return [c for c in cmap.classes if cmap.nuscenes_name(c) in default]
    chosen = []
    for name in given:
        match = [c for c in cmap.classes if c == name or name_words(c) == name_words(name)]
        if not match:
            raise UnknownClassError(f"{option} names {name!r}, which is not one of the evaluated classes "
                                    f"{', '.join(cmap.classes)}")
        chosen += match
    return [c for c in cmap.classes if c in chosen]


def _plots(out: Path, mdl, det: dict, acc: QualityAccumulator, classes: list[str], slots: dict[str, str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5), dpi=100)
    for cls in det["classes"]:
        md = mdl[(slots[cls], 2.0)]
        if md is not None and np.any(md.precision > 0):
            ax.plot(md.recall, md.precision, label=f"{cls} (AP@2m {det['classes'][cls]['ap_by_distance']['2.0']:.2f})")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.05)
    ax.set_title("precision-recall at 2 m centre distance")
    if ax.lines:
        ax.legend(fontsize=8)
    fig.savefig(out / "pr_curves.png", bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    ious = acc.matched_bev_ious(classes)
    ax.hist(ious, bins=np.linspace(0, 1, 21), color="tab:blue")
    ax.set_xlabel("BEV IoU of matched boxes")
    ax.set_ylabel("boxes")
    ax.set_title(f"{len(ious)} matched boxes, mean {ious.mean() if len(ious) else 0:.3f}")
    fig.savefig(out / "iou_histogram.png", bbox_inches="tight")
    plt.close(fig)


def _worst_pictures(out: Path, dataset: Dataset, records: dict, worst: list[dict]) -> None:
    from hqov3d.viz import render_bev

    for f in worst:
        try:
            frame = dataset.load_frame(f["frame_id"])
        except DataError as exc:
            log.warning("no picture of frame %s: %s", f["frame_id"], exc)
            continue
        rec = records[f["frame_id"]]
        render_bev(frame, out / "worst" / f"{safe_name(f['frame_id'])}_bev.png", rec.boxes, rec.names)
