"""Writers at the edge: nuScenes detection results JSON and KITTI label files."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hqov3d.classes import to_nuscenes_name
from hqov3d.data.io import write_atomic
from hqov3d.geometry.boxes import boxes_to_kitti, boxes_to_nuscenes

#: Attribute written with each class when nothing better is known (mmdetection3d's defaults).
DEFAULT_ATTRIBUTES = {
    "car": "vehicle.parked", "pedestrian": "pedestrian.moving", "trailer": "vehicle.parked",
    "truck": "vehicle.parked", "bus": "vehicle.moving", "motorcycle": "cycle.without_rider",
    "construction_vehicle": "vehicle.parked", "bicycle": "cycle.without_rider", "barrier": "", "traffic_cone": "",
}


def nuscenes_result_boxes(sample_token: str, boxes: np.ndarray, names: list[str], scores: np.ndarray,
                          lidar2global: np.ndarray) -> list[dict]:
    """Entries of a nuScenes results file for one sample (LiDAR-frame boxes -> global, wlh, quaternion).

    Names without a nuScenes detection name are left out (the devkit would reject them).
    """
    keep = [i for i, n in enumerate(names) if to_nuscenes_name(n) is not None]
    if not keep:
        return []
    nusc = boxes_to_nuscenes(np.asarray(boxes)[keep], lidar2global)
    out = []
    for i, b in zip(keep, nusc):
        det_name = to_nuscenes_name(names[i])
        out.append({"sample_token": sample_token, "translation": [float(v) for v in b.center],
                    "size": [float(v) for v in b.wlh], "rotation": [float(v) for v in b.orientation.elements],
                    "velocity": [0.0, 0.0], "detection_name": det_name, "detection_score": float(scores[i]),
                    "attribute_name": DEFAULT_ATTRIBUTES[det_name]})
    return out


def write_nuscenes_results(path: str | Path, results: dict[str, list[dict]], meta: dict | None = None) -> None:
    """Write ``{"meta": ..., "results": {sample_token: [box, ...]}}``; every sample token should be present."""
    meta = {"use_camera": True, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False,
            **(meta or {})}
    write_atomic(path, json.dumps({"meta": meta, "results": results}))


def kitti_label_lines(boxes: np.ndarray, names: list[str], scores: np.ndarray, rect_from_lidar: np.ndarray,
                      boxes2d: np.ndarray) -> list[str]:
    """KITTI ``label_2`` lines with a 16th score column (truncation and occlusion unknown: 0)."""
    if len(boxes) == 0:
        return []
    kitti = boxes_to_kitti(boxes, rect_from_lidar)
    lines = []
    for name, k, b2, score in zip(names, kitti, boxes2d, scores):
        h, w, length, x, y, z, ry, alpha = k
        lines.append(f"{name} 0.00 0 {alpha:.2f} {b2[0]:.2f} {b2[1]:.2f} {b2[2]:.2f} {b2[3]:.2f} "
                     f"{h:.2f} {w:.2f} {length:.2f} {x:.2f} {y:.2f} {z:.2f} {ry:.2f} {score:.4f}")
    return lines
