"""The evaluation report (``metrics.json``) as markdown, side-by-side tables and pictures; ``hqov3d evaluate``
(:mod:`hqov3d.pipeline.evaluate`) computes it, ``hqov3d compare`` reads several back (:func:`read_metrics`).

Pictures in the evaluation folder: ``pr_curves.png`` (precision-recall per class at the devkit's 2 m centre-distance
threshold), ``iou_histogram.png`` (BEV IoU of matched boxes) and ``worst/<frame>_bev.png`` (GT vs prediction for the
frames with the most missed boxes).
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from hqov3d.classes import name_words
from hqov3d.data.dataset import Dataset
from hqov3d.data.io import read_json
from hqov3d.errors import DataError, UnknownClassError
from hqov3d.evaluation.quality import QualityAccumulator
from hqov3d.evaluation.review import review_markdown, review_table
from hqov3d.evaluation.tables import fmt
from hqov3d.files import safe_name

log = logging.getLogger(__name__)


def worst_frames(frames: list[dict], n: int = 3) -> list[dict]:
    """The ``n`` frames with the most missed ground truth (then the lowest mean BEV IoU)."""
    ranked = sorted((f for f in frames if f["gt"]), key=lambda f: (-f["missed"], f["mean_bev_iou"]))
    return ranked[:n]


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
        lines.append(f"| {cls} | {fmt(m['ap'])} | {fmt(m['trans_err'])} | {fmt(m['scale_err'])} | "
                     f"{fmt(m['orient_err'])} |")
    lines += ["", "| subset | classes | mAP | NDS |", "| --- | --- | --- | --- |"]
    for name, s in det["subsets"].items():
        lines.append(f"| {name} | {', '.join(s['classes'])} | {fmt(s['mAP'])} | {fmt(s['NDS'])} |")
    cols = ["gt", "pred", "mean_bev_iou", "mean_3d_iou", "recall_bev@0.25", "recall_bev@0.5", "recall_3d@0.5",
            "precision_bev@0.5", "centre_error_m", "size_error", "orientation_error_rad"]
    lines += ["", "## Pseudo-label quality", "", "| class | " + " | ".join(cols) + " |",
              "| --- " * (len(cols) + 1) + "|"]
    for cls, m in list(q["classes"].items()) + [(f"**{k}**", v) for k, v in q["subsets"].items()]:
        lines.append(f"| {cls} | " + " | ".join(fmt(m[c]) for c in cols) + " |")
    for key, title in (("by_range_m", "range (m)"), ("by_points", "LiDAR points")):
        lines += ["", f"Recall at BEV IoU 0.5 and mean matched BEV IoU by {title} (all classes)", "",
                  f"| {title} | GT | recall BEV@0.5 | mean matched BEV IoU |", "| --- | --- | --- | --- |"]
        for b in q["breakdown"][key]:
            lines.append(f"| {b['bin']} | {b['gt']} | {fmt(b['recall_bev@0.5'])} | "
                         f"{fmt(b['mean_matched_bev_iou'])} |")
    if report.get("class_sizes"):
        lines += ["", "## Class sizes the run used", "", "| class | l, w, h (m) | from | instances |",
                  "| --- | --- | --- | --- |"]
        for cls, size in report["class_sizes"].items():
            lines.append(f"| {cls} | {', '.join(f'{v:.2f}' for v in size['size'])} | {size['source']} | "
                         f"{size.get('instances', 0)} |")
    lines += ["", "Worst frames (most missed boxes): " + ", ".join(
        f"`{f['frame_id']}` ({f['missed']} of {f['gt']} missed)" for f in report["worst_frames"]), ""]
    if report.get("review"):
        lines += review_markdown(report["review"]) + [""]
    return "\n".join(lines)


def console_lines(report: dict, out: Path) -> list[str]:
    """What ``evaluate`` prints: per subset mAP, NDS and box quality, the review comparison, failed frames."""
    lines = []
    for name, s in report["detection"]["subsets"].items():
        q = report["quality"]["subsets"][name]
        lines.append(f"{name:<6} mAP {s['mAP']:.3f}  NDS {s['NDS']:.3f}  |  mean BEV IoU {q['mean_bev_iou']:.3f}  "
                     f"recall BEV@0.5 {q['recall_bev@0.5']:.3f}  recall 3D@0.5 {q['recall_3d@0.5']:.3f}  "
                     f"({q['gt']} GT, {q['pred']} pred)")
    if report.get("review"):
        lines += ["before / after review (" + report["review"]["evaluator"] + "):", *review_table(report["review"])]
    if report["failed_frames"]:
        lines.append(f"{len(report['failed_frames'])} frames failed in the run and are left out "
                     f"(e.g. {next(iter(report['failed_frames']))}); see {Path(out) / 'metrics.json'}")
    lines.append(f"report: {Path(out) / 'report.md'}")
    return lines


def read_metrics(folder: str | Path) -> dict:
    """The ``metrics.json`` of an evaluation folder.

    Raises:
        DataError: no (readable) metrics.json there: not a folder ``hqov3d evaluate`` wrote.
    """
    path = Path(folder) / "metrics.json"
    if not path.is_file():
        raise DataError("not an evaluation folder (no metrics.json; hqov3d evaluate writes one)", folder)
    report = read_json(path, "evaluation report")
    if not isinstance(report, dict) or "detection" not in report or "quality" not in report:
        raise DataError("not an evaluation report (no detection and quality sections)", path)
    return report


def comparison_table(runs: list[tuple[str, dict]], subset: str = "novel") -> str:
    """A markdown table of several ``metrics.json`` (name, report) over one subset of classes.

    Raises:
        DataError: a run without that subset (its classes hold none of it).
    """
    for name, rep in runs:
        if subset not in rep["detection"]["subsets"]:
            raise DataError(f"run {name!r} has no {subset!r} subset (its subsets: "
                            f"{', '.join(rep['detection']['subsets'])}); pass --subset all or evaluate it with "
                            f"--{subset}", rep.get("pred"))
    classes = runs[0][1]["detection"]["subsets"][subset]["classes"]
    head = "| method | " + " | ".join(classes) + " | mAP | NDS | mean BEV IoU | R BEV@0.5 | R 3D@0.5 |"
    lines = [head, "| --- " * (len(classes) + 6) + "|"]
    for name, rep in runs:
        det = rep["detection"]
        s, q = det["subsets"][subset], rep["quality"]["subsets"][subset]
        aps = " | ".join(fmt(det["classes"].get(c, {}).get("ap")) for c in classes)
        lines.append(f"| {name} | {aps} | {fmt(s['mAP'])} | {fmt(s['NDS'])} | {fmt(q['mean_bev_iou'])} | "
                     f"{fmt(q['recall_bev@0.5'])} | {fmt(q['recall_3d@0.5'])} |")
    return "\n".join(lines)


def class_subset(cmap, given, default, option: str) -> list[str]:
    """The requested classes in a subset: those named in ``given`` (each must be one of them), else those whose
    nuScenes name is in the paper's ``default`` split.

    Raises:
        UnknownClassError: a name in ``given`` that is not one of the evaluated classes.
    """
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


def write_plots(out: Path, mdl, det: dict, acc: QualityAccumulator, classes: list[str], slots: dict[str, str]) -> None:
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


def write_worst_pictures(out: Path, dataset: Dataset, records: dict, worst: list[dict]) -> None:
    from hqov3d.viz import render_bev

    for f in worst:
        try:
            frame = dataset.load_frame(f["frame_id"])
        except DataError as exc:
            log.warning("no picture of frame %s: %s", f["frame_id"], exc)
            continue
        rec = records[f["frame_id"]]
        render_bev(frame, out / "worst" / f"{safe_name(f['frame_id'])}_bev.png", rec.boxes, rec.names)
