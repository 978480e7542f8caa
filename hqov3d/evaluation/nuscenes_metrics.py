"""nuScenes detection metrics through nuscenes-devkit, for any dataset.

Where DATA is a devkit dataset (a nuScenes release or ``hqov3d synth`` output) and a split is given, the devkit's own
``DetectionEval`` runs on the results JSON. Otherwise (mmdet3d infos, KITTI, a devkit dataset without a split) the
devkit's ``accumulate`` / ``calc_ap`` / ``calc_tp`` run on ``EvalBoxes`` built from the loader's ground truth, with
the config's class ranges and the "no LiDAR point" filter applied as ``filter_eval_boxes`` does. Classes are the
ones the user asked for, resolved against the dataset's names (:func:`hqov3d.classes.resolve_classes`), scored under
those names in a devkit slot each (:func:`hqov3d.evaluation.groundtruth.devkit_slots`), with the class range of
their nuScenes name (50 m where they have none). Outside DetectionEval the ground truth has
no velocities or attributes to score, so NDS is computed over the three geometric TP errors (ATE, ASE, AOE), and
the report says which was used.
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from hqov3d.classes import ClassMap
from hqov3d.data.dataset import Dataset
from hqov3d.data.io import read_json
from hqov3d.data.label_files import detection_boxes
from hqov3d.data.records import FrameRecord, Proposal
from hqov3d.evaluation.groundtruth import devkit_slots, frame_ground_truth

TP_GEOMETRIC = ("trans_err", "scale_err", "orient_err")


def _config():
    from nuscenes.eval.detection.config import config_factory

    return config_factory("detection_cvpr_2019")


def proposal_key(p: Proposal) -> tuple:
    """A stable order of a frame's proposals that does not depend on how a file lists them: score first (the devkit
    breaks equal scores by position), then class and box."""
    return (-float(p.score), str(p.name), *(round(float(v), 4) for v in p.box))


def canonical_results(path: Path, folder: Path) -> Path:
    """A copy of a nuScenes results file with samples sorted by token and each sample's boxes by score, class and
    position, so DetectionEval's tie-breaking by position cannot depend on the file's order."""
    data = read_json(path, "nuScenes results file")

    def key(b: dict) -> tuple:
        return (-float(b["detection_score"]), b["detection_name"], *(round(float(v), 4) for v in b["translation"]),
                *(round(float(v), 4) for v in b["size"]), *(round(float(v), 5) for v in b["rotation"]))

    data["results"] = {t: sorted(data["results"][t], key=key) for t in sorted(data.get("results", {}))}
    out = folder / "results_canonical.json"
    out.write_text(json.dumps(data))
    return out


def _filter(boxes, cfg, is_gt: bool):
    """The devkit's class-range and no-point filters (``filter_eval_boxes``, without the bike-rack rule)."""
    from nuscenes.eval.common.data_classes import EvalBoxes

    out = EvalBoxes()
    for token in boxes.sample_tokens:
        kept = [b for b in boxes[token] if b.ego_dist < cfg.class_range[b.detection_name]
                and (not is_gt or b.num_pts != 0)]
        out.add_boxes(token, kept)
    return out


def _metrics(gt, pred, cfg, geometric_only: bool, kind_of: dict[str, str | None]):
    """Per-slot metrics; ``kind_of``: slot -> the nuScenes class whose TP-error exemptions apply."""
    from nuscenes.eval.detection.algo import accumulate, calc_ap, calc_tp
    from nuscenes.eval.detection.constants import TP_METRICS
    from nuscenes.eval.detection.data_classes import DetectionMetricDataList, DetectionMetrics

    mdl = DetectionMetricDataList()
    for cls in cfg.class_names:
        for th in cfg.dist_ths:
            mdl.set(cls, th, accumulate(gt, pred, cls, cfg.dist_fcn_callable, th))
    metrics = DetectionMetrics(cfg)
    for cls in cfg.class_names:
        for th in cfg.dist_ths:
            metrics.add_label_ap(cls, th, calc_ap(mdl[(cls, th)], cfg.min_recall, cfg.min_precision))
        for metric in TP_METRICS:
            md = mdl[(cls, cfg.dist_th_tp)]
            kind = kind_of.get(cls, cls)
            skip = (kind == "traffic_cone" and metric in ("attr_err", "vel_err", "orient_err")) or \
                (kind == "barrier" and metric in ("attr_err", "vel_err")) or \
                (geometric_only and metric not in TP_GEOMETRIC)
            metrics.add_label_tp(cls, metric, np.nan if skip else calc_tp(md, cfg.min_recall, metric))
    return metrics, mdl


def detection_metrics(dataset: Dataset, records: dict[str, FrameRecord], cmap: ClassMap,
                      results_json: Path | None = None, split: str | None = None, min_points: int = 1,
                      ground_truth: dict | None = None,
                      use_devkit: bool = True) -> tuple[dict, object, dict[str, str]]:
    """Per-class AP and TP errors for proposals of a dataset.

    Args:
        dataset: the ground truth.
        records: frame id -> propose/refine record (LiDAR-frame boxes, ``lidar2global``).
        cmap: the classes to score (user names) and the native names each covers.
        results_json: the run's nuScenes results file (used with the devkit's DetectionEval).
        split: the devkit split the run covered (DetectionEval needs it).
        min_points: ground truth with fewer LiDAR points is not scored (the devkit's rule is 1).
        ground_truth: frame id -> :func:`~hqov3d.evaluation.groundtruth.frame_ground_truth` of it, where the
            caller has it (else computed, camera view only).
        use_devkit: let the devkit's DetectionEval score with its own ground truth where it can (a devkit dataset,
            ``split``, the results file, classes that are its own names, ``min_points`` 1).

    Returns:
        per-class metrics ``{"classes": {cls: {"ap", "ap_by_distance", "trans_err", "scale_err", "orient_err",
        "vel_err", "attr_err"}}, "evaluator", ...}`` by user class name, the devkit's DetectionMetricDataList (by
        slot, for curves) and the class -> slot map.
    """
    cfg = _config()
    slots = devkit_slots(cmap)
    kind_of = {slot: cmap.nuscenes_name(cls) for cls, slot in slots.items()}
    default_range = dict(cfg.class_range)
    for cls, slot in slots.items():  # a class in a borrowed slot keeps its own nuScenes class's range
        cfg.class_range[slot] = default_range.get(kind_of[slot], 50)
    devkit = getattr(dataset, "nusc", None)
    identity = all(cmap.members[c] == (slot,) for c, slot in slots.items())
    if devkit is not None and split is not None and results_json is not None and results_json.is_file() \
            and identity and min_points == 1 and use_devkit:
        from nuscenes.eval.detection.evaluate import DetectionEval

        with tempfile.TemporaryDirectory() as tmp:
            ev = DetectionEval(devkit, cfg, str(canonical_results(results_json, Path(tmp))), split, tmp,
                               verbose=False)
            metrics, mdl = ev.evaluate()
        geometric_only = False
        evaluator = "nuscenes-devkit DetectionEval"
    else:
        from nuscenes.eval.common.data_classes import EvalBoxes

        gt, pred = EvalBoxes(), EvalBoxes()
        for fid in sorted(records):
            rec = records[fid]
            pose = rec.lidar2global
            boxes, names, num = (ground_truth[fid] if ground_truth is not None
                                 else frame_ground_truth(dataset, fid, cmap, min_points))
            gt.add_boxes(fid, detection_boxes(fid, boxes, [slots[n] for n in names], None, pose, num))
            props = sorted(rec.proposals, key=proposal_key)
            pred.add_boxes(fid, detection_boxes(fid, np.array([p.box for p in props]).reshape(-1, 7),
                                                [slots.get(p.name) for p in props], np.array([p.score for p in props]),
                                                pose))
        geometric_only = True  # loader ground truth carries no velocities or attributes to score
        metrics, mdl = _metrics(_filter(gt, cfg, True), _filter(pred, cfg, False), cfg, geometric_only, kind_of)
        evaluator = "nuscenes-devkit accumulate/calc_ap/calc_tp (NDS over ATE, ASE, AOE)"
    per_class = {}
    for cls, slot in slots.items():
        per_class[cls] = {"ap": float(np.mean([metrics.get_label_ap(slot, th) for th in cfg.dist_ths])),
            "ap_by_distance": {str(th): float(metrics.get_label_ap(slot, th)) for th in cfg.dist_ths},
            **{m: _nan_to_none(metrics.get_label_tp(slot, m)) for m in
               ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")}}
    return {"classes": per_class, "evaluator": evaluator, "geometric_only": geometric_only,
            "mean_ap_weight": cfg.mean_ap_weight, "devkit_slots": slots}, mdl, slots


def _nan_to_none(v) -> float | None:
    v = float(v)
    return None if np.isnan(v) else v


def summarise(per_class: dict, classes: list[str], mean_ap_weight: float, geometric_only: bool) -> dict:
    """mAP, mean TP errors and NDS over a subset of classes (the devkit's formulas)."""
    names = [c for c in classes if c in per_class]
    if not names:
        return {"mAP": None, "NDS": None, "classes": []}
    m_ap = float(np.mean([per_class[c]["ap"] for c in names]))
    tp_names = TP_GEOMETRIC if geometric_only else ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
    errors = {}
    for m in tp_names:
        vals = [per_class[c][m] for c in names if per_class[c][m] is not None]
        errors[m] = float(np.mean(vals)) if vals else 1.0  # the devkit scores a missing error as 1
    nds = (mean_ap_weight * m_ap + sum(max(1.0 - e, 0.0) for e in errors.values())) / (mean_ap_weight + len(errors))
    return {"mAP": m_ap, "NDS": float(nds), **{f"m{k}": v for k, v in errors.items()}, "classes": names}
